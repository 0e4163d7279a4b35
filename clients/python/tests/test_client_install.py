"""`pip install clients/python` in a fresh venv (no system site-packages) pulls neither torch nor MuJoCo, and works.

Skipped, with the reason, when pip cannot reach a package index within a few seconds (offline machines), or
when BFM_SKIP_INSTALL_TEST is set.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1]
PIP = [sys.executable, "-m", "pip"]
QUICK = ["--timeout", "5", "--retries", "0", "--disable-pip-version-check"]
HEAVY = {"torch", "mujoco", "dm-control", "bfm-service"}


def _index_reachable(tmp: Path) -> str | None:
    try:
        probe = subprocess.run(
            [*PIP, "download", "-q", "--no-deps", *QUICK, "-d", str(tmp), "msgpack"],
            capture_output=True,
            check=False,
            text=True,
            timeout=30,
        )
    except subprocess.TimeoutExpired:
        return "pip did not reach a package index within 30 s"
    return None if probe.returncode == 0 else f"pip cannot reach a package index: {probe.stderr.strip()[-300:]}"


@pytest.fixture(scope="module")
def fresh_venv(tmp_path_factory) -> Path:
    if os.environ.get("BFM_SKIP_INSTALL_TEST"):
        pytest.skip("BFM_SKIP_INSTALL_TEST is set")
    root = tmp_path_factory.mktemp("fresh")
    reason = _index_reachable(root / "probe")
    if reason:
        pytest.skip(reason)
    # --without-pip: the running pip installs into the new venv (--python), which saves seeding one there.
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(root / "venv")], check=True)
    python = root / "venv" / "bin" / "python"
    # From a copy: pip builds in the source tree (build/, *.egg-info), and others work in this checkout.
    source = root / "bfm-client"
    shutil.copytree(PACKAGE, source, ignore=shutil.ignore_patterns("tests", "build", "*.egg-info", "__pycache__"))
    install = subprocess.run(
        [*PIP, "--python", str(python), "install", "-q", *QUICK, str(source)],
        capture_output=True,
        check=False,
        text=True,
        timeout=300,
    )
    assert install.returncode == 0, install.stderr
    return root / "venv"


def test_the_install_pulls_no_torch_nor_mujoco(fresh_venv):
    listed = subprocess.run(
        [*PIP, "--python", str(fresh_venv / "bin" / "python"), "list", "--format=json"],
        capture_output=True,
        text=True,
        check=True,
    )
    names = {p["name"].lower().replace("_", "-") for p in json.loads(listed.stdout)}
    assert "bfm-client" in names and {"httpx", "numpy", "msgpack", "websockets"} <= names
    assert not names & HEAVY, names & HEAVY


def test_the_fresh_install_imports_talks_to_the_server_and_has_the_cli(fresh_venv, server, tmp_path):
    code = (
        "import sys, bfm_client; c = bfm_client.Client(sys.argv[1]); z = c.infer_goal('t_pose').z; heavy = "
        "('torch', 'mujoco', 'service', 'sim'); print(z.dtype, z.shape, [m for m in sys.modules if m in heavy])"
    )
    done = subprocess.run(
        [str(fresh_venv / "bin" / "python"), "-c", code, server.url],
        cwd=tmp_path,
        capture_output=True,
        check=False,
        text=True,
        env={"PATH": os.environ["PATH"]},
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "float32 (16,) []"
    serve = subprocess.run(
        [str(fresh_venv / "bin" / "bfm"), "serve"], cwd=tmp_path, capture_output=True, check=False, text=True
    )
    assert serve.returncode == 2 and "server is not installed" in serve.stderr
    info = subprocess.run(
        [str(fresh_venv / "bin" / "bfm"), "info", "--url", server.url],
        cwd=tmp_path,
        capture_output=True,
        check=False,
        text=True,
    )
    assert info.returncode == 0 and "t_pose" in info.stdout, info.stderr
