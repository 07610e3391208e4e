"""The benchmark suite: ``make bench`` runs this.

Run: .venv/bin/python benchmarks/suite.py [--quick] [--only SECTION ...] [--docs DIR] [--work DIR]

Runs a fixed suite of synthetic bundles (named by their options and seed) and writes
docs/BENCHMARKS.md (tables, each with the machine and the command) and PNG plots under
docs/benchmarks/: optimisation schemes (paper Fig. 10/16, bench_ablation.py), shape-prior
samples (Fig. 13) and appearance vs shape prior (Fig. 14, bench_segmentation.py), tracking with
and without segmentation (Fig. 12), the default against the paper settings profile, seconds per
frame per stage, time per frame against cameras / persons / resolution with fitted log-log
exponents, and service throughput against 1, 2, 4 worker processes. Sections: see --help.
The helpers are the package benchmarks/suite/.
"""

from __future__ import annotations

import sys

from suite.cli import main

if __name__ == "__main__":
    sys.exit(main())
