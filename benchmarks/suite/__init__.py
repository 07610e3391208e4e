"""Helpers of the benchmark suite ``benchmarks/suite.py`` (``make bench``): machine facts,
synthetic bundles named by seed, measured tracking runs, the service worker-count benchmark,
log-log fits, plots and the Markdown report. One concept per module."""
