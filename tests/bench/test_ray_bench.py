"""`python -m bench.ray_bench --quick`: uvicorn and Ray Serve side by side end to end, files written, sane ratios.

Quick mode's counts are too small for figures worth quoting; this checks the plumbing, never a time.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("ray", reason="needs the ray extra: pip install -e '.[ray]'")
ROOT = Path(__file__).resolve().parents[2]


def test_quick_ray_bench_writes_finite_positive_ratios(tmp_path, tiny_checkpoint):
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "bench.ray_bench",
            "--quick",
            "--checkpoint",
            str(tiny_checkpoint),
            "--out",
            str(tmp_path),
        ],
        cwd=ROOT,
        check=False,
        capture_output=True,
        text=True,
        timeout=280,
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    results = json.loads((tmp_path / "ray_results.json").read_text())
    assert len(results["ratios"]) == 8
    assert all(math.isfinite(r["ratio"]) and r["ratio"] > 0 for r in results["ratios"])
    assert set(results["figures"]["act_requests_per_s"]) == {"uvicorn", "ray_1", "ray_2"}
    assert "| ray_2 |" in (tmp_path / "ray_results.md").read_text()
