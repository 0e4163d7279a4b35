"""Timing shared by every benchmark: variants take turns in rounds, and ratios are medians of per-round ratios.

On a shared machine (other processes, frequency changes) drift then hits every variant of a round alike,
instead of whichever happened to run at the wrong time; a ratio of two variants timed next to each other is
far steadier than either time, so ratios are what the reports claim.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def mean_seconds(fn: Callable[[], object], calls: int, warmup: int | None = None) -> float:
    """Mean wall time of `calls` calls of `fn`, after `warmup` untimed ones (default: up to 20)."""
    for _ in range(min(calls, 20) if warmup is None else warmup):
        fn()
    started = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - started) / calls


def median_call_seconds(fn: Callable[[], object], calls: int, warmup: int | None = None) -> float:
    """Median wall time of one call over `calls` calls: a call the scheduler preempted does not move it."""
    for _ in range(min(calls, 20) if warmup is None else warmup):
        fn()
    times = np.empty(calls)
    for i in range(calls):
        started = time.perf_counter()
        fn()
        times[i] = time.perf_counter() - started
    return float(np.median(times))


class Rounds:
    """Per-round measurements of named variants, taken in turns: `samples[name][round]`."""

    def __init__(self, samples: dict[str, list[float]]) -> None:
        self.samples = samples

    @classmethod
    def of(cls, measures: dict[str, Callable[[], float]], rounds: int) -> Rounds:
        """Each round calls every measure once, in order; a measure returns one number (seconds, a rate...)."""
        samples: dict[str, list[float]] = {name: [] for name in measures}
        for _ in range(rounds):
            for name, measure in measures.items():
                samples[name].append(float(measure()))
        return cls(samples)

    @classmethod
    def timed(
        cls,
        variants: dict[str, Callable[[], object]],
        calls: int,
        rounds: int,
        warmup: int | None = None,
        per_call: Callable[..., float] = mean_seconds,
    ) -> Rounds:
        """Seconds per call of each variant (`per_call`: mean or median over `calls` calls) in each round."""
        return cls.of({name: (lambda fn=fn: per_call(fn, calls, warmup)) for name, fn in variants.items()}, rounds)

    def median(self, name: str) -> float:
        return float(np.median(self.samples[name]))

    def ratio(self, numerator: str, denominator: str, label: str) -> dict:
        """numerator / denominator, round by round: the median and the range over rounds."""
        per_round = np.asarray(self.samples[numerator]) / np.asarray(self.samples[denominator])
        return {
            "label": label,
            "ratio": float(np.median(per_round)),
            "low": float(per_round.min()),
            "high": float(per_round.max()),
            "rounds": len(per_round),
        }
