"""Command line of the benchmark suite (``benchmarks/suite.py``, ``make bench``)."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

from . import config
from .machine import command_line, load_average, machine
from .report import write_report
from .scripts import REPO_ROOT
from .sections import SECTIONS, Context, run_section

#: Default folders: the report, and the work folder (bundles, tracks; reused between runs).
DEFAULT_DOCS = REPO_ROOT / "docs"
DEFAULT_WORK = Path("/tmp/troupe-bench-suite")
#: Name of the report under --docs and of the plots folder beside it.
REPORT_NAME = "BENCHMARKS.md"
PLOTS_DIR = "benchmarks"
#: The whole suite should fit this on a quiet 2-core machine, seconds.
BUDGET_S = 25 * 60


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        prog="benchmarks/suite.py",
        description="Run the fixed benchmark suite and write docs/BENCHMARKS.md + PNG plots.",
    )
    ap.add_argument("--quick", action="store_true", help="tiny sizes (a smoke test)")
    ap.add_argument(
        "--only",
        action="append",
        choices=list(SECTIONS),
        default=None,
        metavar="SECTION",
        help=f"run only this section (repeatable): {', '.join(SECTIONS)}",
    )
    ap.add_argument("--docs", type=Path, default=DEFAULT_DOCS, help="folder of the report")
    ap.add_argument("--work", type=Path, default=DEFAULT_WORK, help="bundles and tracks")
    return ap.parse_args(argv)


def _base_command(args: argparse.Namespace) -> str:
    """The command that reproduces the numbers (without --only; --docs and --work only say
    where files go)."""
    return shlex.join(["python", "benchmarks/suite.py", *(["--quick"] if args.quick else [])])


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    shown = command_line(["benchmarks/suite.py", *(sys.argv[1:] if argv is None else argv)])
    cfg = config.quick() if args.quick else config.full()
    docs = args.docs
    args.work.mkdir(parents=True, exist_ok=True)
    here = machine(REPO_ROOT)
    ctx = Context(
        config=cfg,
        work=args.work / ("quick" if args.quick else "full"),
        docs=docs,
        plots_dir=docs / PLOTS_DIR,
        machine=here,
        base_command=_base_command(args),
    )
    ctx.work.mkdir(parents=True, exist_ok=True)
    started = datetime.now(UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
    load = load_average()
    print(f"[suite] {shown}\n[suite] {here.describe()}; load {load}", flush=True)
    keys = args.only or list(SECTIONS)
    sections, budget = [], []
    cpu_total = 0.0
    t0 = time.perf_counter()

    def write(done: bool) -> Path:
        total = time.perf_counter() - t0
        rows = [*budget, ("total", f"{total:.0f}", f"{ctx.synth_s:.0f}", f"{cpu_total:.0f}")]
        notes = [
            f"Sections run: {', '.join(keys)}"
            + (" (quick sizes: the numbers only show that the suite runs)" if args.quick else ""),
            f"Budget: {BUDGET_S // 60} minutes for the whole suite on a quiet 2-core machine; "
            f"this run took {total / 60:.1f} minutes",
            f"Synthetic bundles (seed {config.SUITE_SEED}) are cached in {ctx.work}; a cached "
            "bundle is not synthesised again (the same options give the same bytes)",
        ]
        if not done:
            notes.append(
                "PARTIAL REPORT: the run is still going or was stopped; sections not yet done: "
                + ", ".join(k for k in keys if k not in {s.key for s in sections} | set(failed))
            )
        notes += [f"FAILED section {k}: {msg}" for k, msg in failed.items()]
        report = write_report(
            docs / REPORT_NAME,
            sections,
            machine=here,
            command=shown,
            started=started,
            load=load,
            budget_rows=rows,
            notes=notes,
        )
        (docs / PLOTS_DIR).mkdir(parents=True, exist_ok=True)
        (docs / PLOTS_DIR / "results.json").write_text(
            json.dumps({s.key: s.data for s in sections}, indent=2, default=float)
        )
        return report

    failed: dict[str, str] = {}
    for key in keys:
        print(f"[suite] section {key} ...", flush=True)
        try:
            sec, synth_s, cpu_s = run_section(ctx, key)
        except Exception as exc:  # a broken section must not lose the others' numbers
            message = f"{type(exc).__name__}: {exc}".splitlines()
            failed[key] = " ... ".join(dict.fromkeys([message[0], message[-1]]))
            print(f"[suite] section {key} FAILED:\n{exc}", flush=True)
            write(done=False)
            continue
        sections.append(sec)
        cpu_total += cpu_s
        budget.append((key, f"{sec.seconds:.0f}", f"{synth_s:.0f}", f"{cpu_s:.0f}"))
        print(
            f"[suite] section {key}: {sec.seconds:.0f} s (synthesis {synth_s:.0f} s, "
            f"CPU {cpu_s:.0f} s)",
            flush=True,
        )
        write(done=False)
    report = write(done=True)
    total = time.perf_counter() - t0
    print(f"[suite] total {total:.0f} s (CPU {cpu_total:.0f} s); wrote {report}", flush=True)
    return 1 if failed else 0
