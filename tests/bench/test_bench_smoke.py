"""`python -m bench --quick`: every measurement runs end to end and writes its three files with sane ratios.

Quick mode's counts are too small for figures worth quoting; this checks the plumbing, never a time.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

from bench.timing import Rounds

ROOT = Path(__file__).resolve().parents[2]
SECTIONS = {
    "act_latency",
    "wire_floor",
    "control_beside_bulk",
    "act_throughput",
    "rollout_modes",
    "rollout_concurrency",
    "reward_inference",
    "relabel",
    "codec",
    "model_s1",
}


def test_ratio_is_the_median_of_per_round_ratios():
    rounds = Rounds({"slow": [4.0, 9.0, 2.0], "fast": [2.0, 3.0, 2.0]})
    ratio = rounds.ratio("slow", "fast", "slow / fast")
    assert (ratio["ratio"], ratio["low"], ratio["high"], ratio["rounds"]) == (2.0, 1.0, 3.0, 3)
    assert rounds.median("slow") == 4.0


def _bench(*args: str) -> subprocess.CompletedProcess:
    """`python -m bench ARGS` from the repository root, its output captured."""
    command = [sys.executable, "-m", "bench", *args]
    return subprocess.run(command, cwd=ROOT, check=False, capture_output=True, text=True, timeout=240)


def test_quick_suite_writes_results_with_finite_positive_ratios(tmp_path):
    done = _bench("--quick", "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr[-3000:]
    results = json.loads((tmp_path / "results.json").read_text())
    assert set(results["sections"]) == SECTIONS
    assert results["quick"] is True and results["machine"]["cores"] >= 1
    ratios = [r for section in results["sections"].values() for r in section["ratios"]]
    assert len(ratios) >= 20
    for r in ratios:
        assert math.isfinite(r["ratio"]) and r["ratio"] > 0, r
        assert r["low"] <= r["ratio"] <= r["high"], r
    levels = [row["clients"] for row in results["sections"]["act_throughput"]["figures"]["by_clients"]]
    assert levels == [1, 4, 16, 64]
    for row in results["sections"]["act_throughput"]["figures"]["by_clients"]:
        assert row["unbatched_requests_per_pass"] == 1.0  # the unbatched server never shared a pass
        assert row["two_workers_requests_per_s"] > 0 and row["two_workers_requests_per_pass"] is None
    markdown = (tmp_path / "results.md").read_text()
    assert "| comparison | ratio |" in markdown and results["machine"]["cpu"] in markdown
    assert all(r["label"] in markdown for r in ratios)
    png = (tmp_path / "latency_vs_concurrency.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 10_000

    # --only measures one section again and keeps the others of the report already there.
    before = results["sections"]
    again = _bench("--quick", "--only", "codec", "--out", str(tmp_path))
    assert again.returncode == 0, again.stderr[-3000:]
    after = json.loads((tmp_path / "results.json").read_text())["sections"]
    assert set(after) == SECTIONS
    assert all(after[key] == before[key] for key in SECTIONS - {"codec"})
    assert after["codec"]["samples"] != before["codec"]["samples"]  # measured again
