"""The files a newcomer and CI rely on: the README's two commands, .ci/run, and the Dockerfile."""

import re
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def dockerfile_instructions() -> list[tuple[str, str]]:
    text = (ROOT / "Dockerfile").read_text().replace("\\\n", " ")
    lines = [line.strip() for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]
    return [(line.split(None, 1)[0].upper(), line.split(None, 1)[1] if " " in line else "") for line in lines]


def test_readme_opens_with_the_two_commands_ci_runs():
    readme = (ROOT / "README.md").read_text()
    first_block = re.search(r"```bash\n(.*?)```", readme, re.DOTALL).group(1)
    commands = [line.split("#")[0].strip() for line in first_block.splitlines() if line.strip()]
    assert commands == ["make serve", "make test"]
    ci = (ROOT / ".ci" / "run").read_text()
    assert "make test" in ci and "set -euo pipefail" in ci


def test_makefile_installs_cpu_torch_before_the_project():
    makefile = (ROOT / "Makefile").read_text()
    torch_line = makefile.index("pip install -q torch==2.13.0")
    project_line = makefile.index("-e ./clients/python -e '.[dev,ray]'")  # CI runs the Ray tests too
    assert torch_line < project_line
    assert '"torch>=2.3"' in (ROOT / "pyproject.toml").read_text()


def test_dockerfile_is_well_formed_and_safe():
    instructions = dockerfile_instructions()
    known = {"FROM", "RUN", "COPY", "WORKDIR", "USER", "ENV", "EXPOSE", "HEALTHCHECK", "CMD", "ARG", "LABEL"}
    assert all(name in known for name, _ in instructions), instructions
    names = [name for name, _ in instructions]
    assert names[0] == "FROM" and names[-1] == "CMD"
    users = [arg for name, arg in instructions if name == "USER"]
    assert users and users[-1] not in ("root", "0")
    assert names.index("USER") < max(i for i, n in enumerate(names) if n == "RUN")  # installs run as the user
    healthcheck = next(arg for name, arg in instructions if name == "HEALTHCHECK")
    assert "/healthz" in healthcheck
    runs = " ".join(arg for name, arg in instructions if name == "RUN")
    assert "make setup" in runs and "torch==2.13.0" in runs  # the README's install, not a second recipe
    env = " ".join(arg for name, arg in instructions if name == "ENV")
    assert "BFM_HOST=0.0.0.0" in env
    cmd = next(arg for name, arg in instructions if name == "CMD")
    assert shlex.split(cmd.strip("[]").replace(",", " ")) == ["python", "-m", "service"]
    ignored = (ROOT / ".dockerignore").read_text().split()
    assert ".venv" in ignored and ".git" in ignored and "runs" in ignored


def test_shipped_checkpoint_is_small_and_complete():
    folder = ROOT / "checkpoints" / "default"
    names = {p.name for p in folder.iterdir()}
    assert {"config.json", "model.safetensors", "bfm_metadata.json", "inference_buffer.safetensors"} <= names
    assert sum(p.stat().st_size for p in folder.iterdir()) < 30 * 2**20


def test_make_test_runs_ruff_before_the_tests():
    recipe = re.search(r"^test:.*\n((?:\t.*\n)+)", (ROOT / "Makefile").read_text(), re.MULTILINE).group(1)
    commands = [line.strip() for line in recipe.splitlines()]
    assert commands == ["$(VENV)/bin/ruff check .", "$(VENV)/bin/ruff format --check .", "$(PY) -m pytest -q"]
    assert re.search(r'dev = \[[^\]]*"ruff~=0\.\d+\.\d+"', (ROOT / "pyproject.toml").read_text())


def test_ruff_with_the_project_config_fails_on_a_finding(tmp_path):
    ruff = Path(sys.executable).parent / "ruff"
    config = ["--config", str(ROOT / "pyproject.toml")]
    (tmp_path / "unused.py").write_text("import os\n")
    (tmp_path / "unformatted.py").write_text("x = {'a':1}\n")
    lint = subprocess.run([ruff, "check", *config, tmp_path / "unused.py"], capture_output=True, text=True, check=False)
    assert lint.returncode == 1 and "F401" in lint.stdout, lint.stdout
    check = [ruff, "format", "--check", *config, tmp_path / "unformatted.py"]
    assert subprocess.run(check, capture_output=True, check=False).returncode == 1
