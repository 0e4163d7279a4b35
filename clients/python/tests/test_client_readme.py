"""The README runs as printed: its `bfm` commands (`bfm serve &` included) and its Python examples."""

from __future__ import annotations

import os
import re
import shlex
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
REPO = Path(__file__).resolve().parents[3]
BIN = Path(sys.executable).parent


def blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", README.read_text(), flags=re.DOTALL)


def bfm_lines() -> list[str]:
    return [line.strip() for block in blocks("bash") for line in block.splitlines() if line.strip().startswith("bfm ")]


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _env(**extra: str) -> dict[str, str]:
    # PYTHONPATH: `bfm serve` finds the repository's server even where it is not installed in site-packages.
    path = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
    return {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}", "PYTHONPATH": path, **extra}


def test_the_readme_has_what_the_issue_asks():
    lines = bfm_lines()
    assert lines[0] == "bfm serve &" and "bfm rollout --reward walk --steps 400 --rrd walk.rrd" in lines
    assert "rerun walk.rrd" in blocks("bash")[0]
    assert any(line.startswith("bfm infer goal --pose") for line in lines)
    assert len(blocks("python")) >= 4


def test_every_bfm_command_runs_as_printed(tiny_checkpoint, tmp_path):
    port = _free_port()
    env = _env(BFM_CHECKPOINT=str(tiny_checkpoint), BFM_PORT=str(port), BFM_URL=f"http://127.0.0.1:{port}")
    serve, *commands = bfm_lines()
    server = subprocess.Popen(
        shlex.split(serve.removesuffix("&")), cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    try:
        deadline = time.monotonic() + 60
        while True:
            assert server.poll() is None, server.stderr.read().decode()
            try:
                if httpx.get(f"http://127.0.0.1:{port}/readyz").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert time.monotonic() < deadline, "bfm serve did not become ready"
            time.sleep(0.2)
        (tmp_path / "tasks.json").write_text(blocks("json")[0])  # the README's tasks.json
        for command in commands:
            done = subprocess.run(
                ["bash", "-c", command], cwd=tmp_path, env=env, capture_output=True, check=False, text=True, timeout=120
            )
            assert done.returncode == 0, f"{command}\n{done.stdout}\n{done.stderr}"
        rrds = sorted(tmp_path.glob("*.rrd"))
        assert [p.name for p in rrds] == ["squat.rrd", "t_pose.rrd", "walk.rrd"]
        verify = subprocess.run(
            [sys.executable, "-m", "rerun", "rrd", "verify", *map(str, rrds)], capture_output=True, check=False
        )
        assert verify.returncode == 0, verify.stderr
        assert len((tmp_path / "frames.jsonl").read_text().splitlines()) == 201  # 200 frames, then the summary
    finally:
        server.terminate()
        server.wait(timeout=20)


@pytest.mark.parametrize("index", range(len(blocks("python"))))
def test_python_examples_run(server, tmp_path, index):
    done = subprocess.run(
        [sys.executable, "-c", blocks("python")[index]],
        cwd=tmp_path,
        env=_env(BFM_URL=server.url),
        capture_output=True,
        check=False,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
