"""`python -m service`: serves a good checkpoint; a bad one stops start-up with one clear line and no traceback."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from service.testing import free_port

ROOT = Path(__file__).resolve().parents[2]


def run_service(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "service", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout, check=False
    )


def broken_copies(tiny_checkpoint: Path, tmp: Path) -> dict[str, Path]:
    cases = {}
    cases["missing"] = tmp / "does-not-exist"
    corrupt = tmp / "corrupt"
    shutil.copytree(tiny_checkpoint, corrupt)
    (corrupt / "model.safetensors").write_bytes(b"not safetensors")
    cases["corrupt"] = corrupt
    mismatched = tmp / "mismatched"
    shutil.copytree(tiny_checkpoint, mismatched)
    metadata = json.loads((mismatched / "bfm_metadata.json").read_text())
    (mismatched / "bfm_metadata.json").write_text(json.dumps({**metadata, "backend": {"id": "no_such_backend"}}))
    cases["mismatched"] = mismatched
    bad_buffer = tmp / "bad_buffer"
    shutil.copytree(tiny_checkpoint, bad_buffer)
    import numpy as np

    import model

    model.save_inference_buffer(
        bad_buffer, {"qpos": np.zeros((3, 5), np.float32), "qvel": np.zeros((3, 27), np.float32)}
    )
    cases["bad_buffer"] = bad_buffer
    public = tmp / "public"  # the public layout: no metadata, so HumEnv (absent, or obs 358 against the model's 67)
    shutil.copytree(tiny_checkpoint, public)
    (public / "bfm_metadata.json").unlink()
    cases["public"] = public
    return cases


@pytest.mark.parametrize("case", ["missing", "corrupt", "mismatched", "bad_buffer", "public"])
def test_a_bad_checkpoint_stops_startup_with_one_line(tiny_checkpoint, tmp_path, case, capsys):
    from service.__main__ import main

    folder = broken_copies(tiny_checkpoint, tmp_path)[case]
    assert main(["--checkpoint", str(folder), "--port", str(free_port())]) == 1
    captured = capsys.readouterr()
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    assert lines[0].startswith("bfm-serve: ") and folder.name in lines[0], lines[0]


def test_the_real_command_prints_no_traceback(tmp_path):
    result = run_service("--checkpoint", str(tmp_path / "nope"), "--port", "99999")
    assert result.returncode == 2 and "port" in result.stderr and "Traceback" not in result.stderr
    result = run_service("--checkpoint", str(tmp_path / "nope"))
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert result.stderr.strip().count("\n") == 0 and "nope" in result.stderr, result.stderr


@pytest.mark.parametrize("access_log", [False, True])
def test_python_m_service_serves_on_loopback(tiny_checkpoint, access_log):
    port = free_port()
    env = {**os.environ, "BFM_MAX_STEPS": "7"}
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "service",
            "--checkpoint",
            str(tiny_checkpoint),
            "--port",
            str(port),
            "--access-log",
            str(access_log).lower(),
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120  # ready includes its rollout worker processes having loaded
        while True:
            try:
                if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert process.poll() is None, process.communicate()[1]
            assert time.monotonic() < deadline, "the server did not become ready"
            time.sleep(0.2)
        info = httpx.get(f"http://127.0.0.1:{port}/model").json()
        assert info["limits"]["max_steps"] == 7  # the environment variable reached the settings
    finally:
        process.terminate()
        output = "".join(process.communicate(timeout=30))  # uvicorn writes its access lines to stdout
    # At the default log level a line per request only where asked for (it costs the event loop).
    assert ('"GET /model HTTP/1.1" 200' in output) == access_log, output


def test_every_setting_is_a_flag_and_a_flag_wins_over_its_variable(monkeypatch):
    from service.__main__ import parse_settings
    from service.settings import Settings

    help_text = run_service("--help").stdout
    for name in Settings.model_fields:
        assert f"--{name.replace('_', '-')}" in help_text, name
    monkeypatch.setenv("BFM_MAX_STEPS", "7")
    monkeypatch.setenv("BFM_Z_CACHE_SIZE", "3")
    settings = parse_settings(["--max-steps", "9", "--api-key", "k", "--log-level", "warning"])
    assert (settings.max_steps, settings.z_cache_size, settings.log_level) == (9, 3, "warning")
    assert settings.api_key.get_secret_value() == "k"


def test_worker_processes_get_every_setting_through_the_environment(monkeypatch):
    from service.__main__ import export_to_environment, parse_settings
    from service.settings import Settings

    clean = {k: v for k, v in os.environ.items() if not k.startswith("BFM_")}
    monkeypatch.setattr(os, "environ", clean)  # this test's own environment, dropped after it
    given = parse_settings(["--torch-threads", "3", "--api-key", "secret", "--act-batch-window-ms", "0.5"])
    export_to_environment(given)
    assert Settings() == given  # what a uvicorn worker builds from the environment alone
