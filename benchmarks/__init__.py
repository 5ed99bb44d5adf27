"""Benchmark harness: perf figures, datasets, runs."""
