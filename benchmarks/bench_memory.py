"""Memory benchmark: peak resident memory of a long, large tracking run (frames streamed).

A synthetic bundle (``troupe synth``: by default 2 persons hugging, 12 cameras, 1296 x 972, the
paper's footage size (its Table 1), 300 frames, seed 0; cached under --cache) is tracked end to
end by ``worker.capture.driver.track_bundle``, the code path of ``troupe track`` and of the
capture worker, with the default settings (one worker process per person, at most two per
core). A sampler thread reads, every --interval seconds, the memory of this process and of
every descendant (the person workers, the view pool and the forkserver; psutil): the
proportional set size (PSS: each shared page split between the processes sharing it, Linux
smaps), which sums to what the run holds, and the resident set size (RSS), whose sum counts
the pages the forkserver's children share (the imported libraries) once per process.

The issue's figure is the peak PSS of the run (target: at most 3 GB for 12 cameras x 1296 x
972 x 300 frames); the RSS sum and this process's own RSS are given beside it. Flatness is
read off the memory after each frame: the least-squares slope over the second half of the
run, MB per 100 frames, next to the total at the first tenth and at the end.

Writes ``--docs``/MEMORY.md (the table, the machine and the command),
``--docs``/benchmarks/memory.json and ``--docs``/benchmarks/memory_rss.png (memory against
frame), and prints the table; asserts
nothing.

Run: .venv/bin/python benchmarks/bench_memory.py [--frames 300] [--cameras 12]
     [--width 1296] [--height 972] [--persons 2] [--motion hug]
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# the suite's helpers (benchmarks/suite/), importable as ``suite`` from this folder
sys.path.insert(0, str(Path(__file__).resolve().parent))

from suite.machine import command_line, load_average  # noqa: E402
from suite.machine import machine as this_machine  # noqa: E402
from suite.runs import BundleSpec, ensure_bundle  # noqa: E402

DEFAULT_CACHE = Path("/tmp/troupe-bench-memory")
MB = 1e6
#: Issue target for 12 cameras x 1296 x 972 x 300 frames, bytes.
TARGET_PEAK_BYTES = 3e9


class TreeRssSampler:
    """Samples the summed PSS and RSS (bytes) of this process and its descendants in a thread."""

    def __init__(self, interval_s: float):
        import psutil

        self._me = psutil.Process()
        self.interval_s = interval_s
        # (time s, tree PSS, tree RSS, own RSS), bytes
        self.samples: list[tuple[float, float, float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def read(self) -> tuple[float, float, float]:
        """(tree PSS, tree RSS, own RSS) in bytes now."""
        import psutil

        own = self._me.memory_full_info()
        pss, rss = float(own.pss), float(own.rss)
        for child in self._me.children(recursive=True):
            try:
                info = child.memory_full_info()
            except psutil.Error:  # ended in between
                continue
            pss += info.pss
            rss += info.rss
        return pss, rss, float(own.rss)

    def _run(self) -> None:
        t0 = time.perf_counter()
        while not self._stop.is_set():
            self.samples.append((time.perf_counter() - t0, *self.read()))
            self._stop.wait(self.interval_s)

    def __enter__(self) -> TreeRssSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def peak(self, column: int) -> float:
        """Largest sample of column 1 (tree PSS), 2 (tree RSS) or 3 (own RSS), bytes."""
        return max((s[column] for s in self.samples), default=float("nan"))


def bundle_for(args) -> Path:
    """The bundle of the options, synthesised once into the cache (the suite's BundleSpec
    names and caches it)."""
    spec = BundleSpec(
        persons=args.persons,
        cameras=args.cameras,
        width=args.width,
        height=args.height,
        frames=args.frames,
        motion=args.motion,
        seed=args.seed,
    )
    print(f"bundle {spec.name} (synthesised unless cached) ...", flush=True)
    root, synth_s = ensure_bundle(Path(args.cache), spec)
    if synth_s:
        print(f"synthesised in {synth_s:.0f} s", flush=True)
    return root


def flatness(per_frame: np.ndarray) -> float:
    """Least-squares slope of per-frame memory (bytes) over the second half of the run, MB per
    100 frames."""
    n = len(per_frame)
    half = np.arange(n // 2, n)
    if len(half) < 2:
        return float("nan")
    return float(np.polyfit(half, per_frame[half], 1)[0] * 100 / MB)


def plot(path: Path, per_frame: np.ndarray, title: str) -> None:
    """per_frame: (F, 3) bytes after each frame: tree PSS, tree RSS, own RSS."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5))
    labels = (
        "PSS, this process + workers",
        "RSS, this process + workers (sum)",
        "RSS, this process",
    )
    for column, label in enumerate(labels):
        ax.plot(per_frame[:, column] / MB, label=label)
    ax.axhline(TARGET_PEAK_BYTES / MB, color="grey", ls="--", lw=1, label="3 GB target")
    ax.set_xlabel("frame")
    ax.set_ylabel("memory after the frame, MB")
    ax.set_ylim(bottom=0)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--cameras", type=int, default=12)
    parser.add_argument("--width", type=int, default=1296)
    parser.add_argument("--height", type=int, default=972)
    parser.add_argument("--persons", type=int, default=2)
    parser.add_argument("--motion", default="hug")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--interval", type=float, default=0.5, help="sampling period, s")
    parser.add_argument("--cache", default=str(DEFAULT_CACHE))
    parser.add_argument("--docs", default=str(ROOT / "docs"))
    args = parser.parse_args(argv)

    from worker.capture.driver import TrackProgress, track_bundle
    from worker.vision.tracking.evaluate import evaluate

    bundle = bundle_for(args)
    out = Path(args.cache) / (bundle.name + "_tracks")
    rows: list[tuple[float, float, float]] = []
    frame_s: list[float] = []
    with TreeRssSampler(args.interval) as sampler:

        def on_frame(p: TrackProgress) -> None:
            rows.append(sampler.read())
            frame_s.append(p.seconds)
            if p.frame % 10 == 0 or p.frame == p.n_frames - 1:
                pss, rss, own = rows[-1]
                print(
                    f"frame {p.frame + 1}/{p.n_frames}: {p.seconds:.1f} s, PSS {pss / MB:.0f} MB,"
                    f" RSS sum {rss / MB:.0f} MB, this process {own / MB:.0f} MB",
                    flush=True,
                )

        t0 = time.perf_counter()
        track_bundle(bundle, out, on_frame=on_frame)
        wall = time.perf_counter() - t0
    report = evaluate(bundle, out, plots=False)

    per_frame = np.array(rows)
    tenth = max(len(per_frame) // 10, 1) - 1
    result = {
        "bundle": bundle.name,
        "frames": len(per_frame),
        "wall_s": wall,
        "median_frame_s": float(np.median(frame_s[1:])) if len(frame_s) > 1 else float("nan"),
        "peak_tree_pss_mb": sampler.peak(1) / MB,
        "peak_tree_rss_mb": sampler.peak(2) / MB,
        "peak_own_rss_mb": sampler.peak(3) / MB,
        "pss_at_first_tenth_mb": float(per_frame[tenth, 0] / MB),
        "pss_at_end_mb": float(per_frame[-1, 0] / MB),
        "pss_slope_second_half_mb_per_100_frames": flatness(per_frame[:, 0]),
        "own_rss_slope_second_half_mb_per_100_frames": flatness(per_frame[:, 2]),
        "joint_error_mm": report["joint_error_mm"]["mean"],
        "lost_frames": len(report["lost_frames"]),
        "label_accuracy": (report.get("label_accuracy") or {}).get("overall"),
    }
    docs = Path(args.docs)
    (docs / "benchmarks").mkdir(parents=True, exist_ok=True)
    (docs / "benchmarks" / "memory.json").write_text(json.dumps(result, indent=2) + "\n")
    describe = (
        f"{args.motion}, {args.persons} persons, {args.cameras} cameras, "
        f"{args.width}x{args.height}, {len(per_frame)} frames, seed {args.seed}"
    )
    plot(docs / "benchmarks" / "memory_rss.png", per_frame, describe)
    command = command_line(None if argv is None else ["benchmarks/bench_memory.py", *argv])
    machine = f"{this_machine(ROOT).describe()}; load at the end {load_average()}"
    verdict = "yes" if sampler.peak(1) <= TARGET_PEAK_BYTES else "no"
    r = result
    lines = [
        "# Memory of a long tracking run",
        "",
        " ".join(__doc__.split("\n\n")[1].split()),
        "",
        f"Bundle `{bundle.name}` ({describe}).  ",
        f"Machine: {machine}  ",
        f"Command: `{command}`",
        "",
        "| quantity | value |",
        "| --- | --- |",
        f"| peak PSS, this process + workers | {r['peak_tree_pss_mb']:.0f} MB |",
        f"| peak PSS at most 3 GB | {verdict} |",
        f"| peak RSS, this process + workers (summed) | {r['peak_tree_rss_mb']:.0f} MB |",
        f"| peak RSS, this process | {r['peak_own_rss_mb']:.0f} MB |",
        f"| PSS after frame {tenth + 1} (first tenth) | {r['pss_at_first_tenth_mb']:.0f} MB |",
        f"| PSS after the last frame | {r['pss_at_end_mb']:.0f} MB |",
        "| PSS slope over the second half | "
        f"{r['pss_slope_second_half_mb_per_100_frames']:+.1f} MB per 100 frames |",
        "| this process's RSS slope over the second half | "
        f"{r['own_rss_slope_second_half_mb_per_100_frames']:+.1f} MB per 100 frames |",
        f"| wall time | {wall / 60:.1f} min ({r['median_frame_s']:.2f} s per frame, median) |",
        f"| mean joint error | {r['joint_error_mm']:.1f} mm, {r['lost_frames']} frames lost |",
    ]
    if r["label_accuracy"] is not None:
        lines.append(f"| labelling accuracy | {100 * r['label_accuracy']:.2f} % |")
    lines += ["", "![memory against frame](benchmarks/memory_rss.png)", ""]
    (docs / "MEMORY.md").write_text("\n".join(lines))
    print("\n".join(lines[8:]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
