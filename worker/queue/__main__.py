"""``python -m worker.queue [--burst]``: one queue worker (what ``troupe worker`` runs)."""

from __future__ import annotations

import argparse

from worker.jobs.settings import WorkerSettings
from worker.queue.worker_main import run_worker


def main() -> None:
    parser = argparse.ArgumentParser(description="Run one Troupe queue worker.")
    parser.add_argument("--burst", action="store_true", help="quit when the queue is empty")
    args = parser.parse_args()
    run_worker(WorkerSettings(), burst=args.burst)


if __name__ == "__main__":
    main()
