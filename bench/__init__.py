"""Benchmarks: each module measures side by side in one run and reports ratios (timings here are noisy)."""
