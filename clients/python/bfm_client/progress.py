"""A progress bar on stderr: tqdm when it is installed (the client does not depend on it), else a plain one."""

from __future__ import annotations

import sys
import time


class _Plain:
    def __init__(self, total: int | None, desc: str, unit: str) -> None:
        self.total, self.desc, self.unit, self.n = total, desc, unit, 0
        self.started = self._last = time.monotonic()
        self._tty = sys.stderr.isatty()

    def update(self, n: int = 1) -> None:
        self.n += n
        now = time.monotonic()
        if self._tty and now - self._last > 0.1:
            self._last = now
            self._draw("\r")

    def _draw(self, start: str, end: str = "") -> None:
        elapsed = time.monotonic() - self.started
        if self.total:
            filled = int(30 * min(self.n, self.total) / self.total)
            text = f"{self.desc} [{'#' * filled}{'.' * (30 - filled)}] {self.n}/{self.total} {self.unit}"
        else:
            text = f"{self.desc} {self.n} {self.unit}"
        sys.stderr.write(f"{start}{text} {elapsed:.1f}s{end}")
        sys.stderr.flush()

    def close(self) -> None:
        self._draw("\r" if self._tty else "", "\n")


def bar(total: int | None, desc: str, unit: str = "steps", disable: bool = False):
    """An object with `update(n)` and `close()`."""
    if disable:
        return _Off()
    try:
        from tqdm import tqdm
    except ImportError:
        return _Plain(total, desc, unit)
    return tqdm(total=total, desc=desc, unit=f" {unit}", file=sys.stderr, dynamic_ncols=True)


def wait(future, desc: str, disable: bool = False):
    """Show the time spent until `future` is done (work whose progress the server does not report); its result."""
    started, tty = time.monotonic(), sys.stderr.isatty()
    while not disable and tty and not future.done():
        sys.stderr.write(f"\r{desc} {time.monotonic() - started:.1f}s")
        sys.stderr.flush()
        time.sleep(0.1)
    result = future.result()
    if not disable:
        sys.stderr.write(f"{chr(13) if tty else ''}{desc} {time.monotonic() - started:.1f}s\n")
    return result


class _Off:
    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass
