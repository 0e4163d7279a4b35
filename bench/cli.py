"""The command-line options every benchmark entry point shares: the checkpoint, where results go, a smoke run."""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.server import ROOT


def parser(prog: str, description: str | None, quick_help: str) -> argparse.ArgumentParser:
    """A parser with --checkpoint, --out and --quick; an entry point adds its own options to it."""
    result = argparse.ArgumentParser(
        prog=prog, description=description, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    result.add_argument("--checkpoint", type=Path, default=ROOT / "checkpoints" / "default", help="checkpoint folder")
    result.add_argument("--out", type=Path, default=ROOT / "bench", help="folder of the results (default bench/)")
    result.add_argument("--quick", action="store_true", help=quick_help)
    return result
