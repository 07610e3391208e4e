"""Benchmark: the initialisation's synthetic acceptance, persons found, sized and posed from frames only.

Run: .venv/bin/python benchmarks/bench_initialisation.py PERSONS [--motion M] [--cameras 8]
     [--size 500] [--seeds 0-9] [--frames 100] [--tracked 20] [--count auto|given] [--plates]
     [--work DIR] [--json F]

For every seed: ``troupe synth --persons PERSONS --motion M --cameras C --width S --height S
--frames FRAMES --seed SEED`` under ``--work`` (cached by name), then a bare copy that holds
only the frames and the calibration (no masks, no templates, and no plates unless ``--plates``:
the foreground is then against the temporal background of all FRAMES; the ground truth stays
for the scoring only). ``initialise_bundle`` finds the persons of frame 0 (``--count auto``:
the count found too; ``given``: PERSONS), sizes a template for each and poses it, as
``troupe track --persons auto`` does; ``track_bundle`` then tracks TRACKED frames from there.
The found persons are paired with the true ones by position at frame 0 (``troupe eval --match
nearest``) and scored by the mean joint error, mm: at frame 0 (the initialisation) and at frame
TRACKED. A seed passes when the persons found are the persons present, every person's error is
at most 40 mm after the initialisation and at most 20 mm after the tracked frames; the
acceptance asks for at least 9 of 10 seeds. Prints one row per seed and the count; asserts
nothing.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from suite.runs import BundleSpec, ensure_bundle  # noqa: E402

from worker.capture.driver import track_bundle  # noqa: E402
from worker.vision.initialisation.auto import InitialisationError, initialise_bundle  # noqa: E402
from worker.vision.initialisation.find_persons import FindPersonsError  # noqa: E402
from worker.vision.tracking.evaluate import evaluate  # noqa: E402

#: The initialisation's acceptance: mean joint error per person after the initialisation and after the
#: tracked frames, mm.
INITIAL_LIMIT_MM = 40.0
TRACKED_LIMIT_MM = 20.0
#: What a bare bundle keeps of a synthetic one: the frames and the calibration, and the ground
#: truth, which only the scoring reads.
BARE_ENTRIES = ("cameras", "calibration.json", "ground_truth")
#: ... and, with ``--plates``, the background plates.
PLATES_ENTRY = "backgrounds"


def seeds_of(text: str) -> list[int]:
    """ "0-9" or "0,3,5" -> the seeds."""
    if "-" in text:
        first, last = (int(v) for v in text.split("-"))
        return list(range(first, last + 1))
    return [int(v) for v in text.split(",")]


def bare_bundle(bundle: Path, plates: bool) -> Path:
    """A folder beside ``bundle`` with links to its frames, calibration and ground truth only
    (and its plates when ``plates``)."""
    bare = bundle.with_name(bundle.name + ("_bare_plates" if plates else "_bare"))
    bare.mkdir(exist_ok=True)
    for entry in BARE_ENTRIES + ((PLATES_ENTRY,) if plates else ()):
        link = bare / entry
        if not link.exists():
            link.symlink_to(bundle / entry)
    return bare


def run_seed(spec: BundleSpec, work: Path, count: str, tracked: int, plates: bool) -> dict:
    """Initialise and track one seed's bare bundle; its row (errors in mm, seconds)."""
    bundle, _ = ensure_bundle(work, spec)
    bare = bare_bundle(bundle, plates)
    out = work / "out" / f"{bare.name}_{count}"
    # A finished initialisation in ``out`` would be reused (a resumed job's), so a run after a
    # code change would score the old one: every run starts afresh.
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    try:
        templates = initialise_bundle(
            bare,
            persons="auto" if count == "auto" else spec.persons,
            out_dir=out / "initialisation",
        )
    except (InitialisationError, FindPersonsError) as exc:
        return {"seed": spec.seed, "found": 0, "error": str(exc), "passed": False}
    init_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    track_bundle(bare, out, templates=templates, frames=tracked + 1)
    track_s = time.perf_counter() - t0
    report = evaluate(bare, out, plots=False, match="nearest")
    initial, after = {}, {}
    for pid, entry in report["persons"].items():
        per_frame = np.asarray(entry["per_frame_mm"], dtype=np.float64)
        initial[pid], after[pid] = float(per_frame[0]), float(per_frame[tracked])
    found = len(templates)
    passed = (
        found == spec.persons
        and max(initial.values()) <= INITIAL_LIMIT_MM
        and max(after.values()) <= TRACKED_LIMIT_MM
    )
    return {
        "seed": spec.seed,
        "found": found,
        "initial_mm": initial,
        "tracked_mm": after,
        "initialisation_s": init_s,
        "tracking_s": track_s,
        "passed": passed,
    }


def _mm(values: dict[str, float]) -> str:
    return " / ".join(f"{v:.1f}" for v in values.values())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("persons", type=int)
    ap.add_argument("--motion", default="walk")
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--size", type=int, default=500, help="image side, pixels")
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--frames", type=int, default=100, help="frames synthesised")
    ap.add_argument("--tracked", type=int, default=20, help="frames tracked after frame 0")
    ap.add_argument("--plates", action="store_true", help="keep the background plates")
    ap.add_argument("--count", choices=("auto", "given"), default="auto")
    ap.add_argument("--work", type=Path, default=Path("/tmp/troupe-bench-initialisation"))
    ap.add_argument("--json", type=Path, default=None, help="also write the rows here")
    args = ap.parse_args()

    rows = []
    print(
        "| seed | persons found | initial mm (per person) | after "
        f"{args.tracked} frames mm | initialisation s | tracking s | passed |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for seed in seeds_of(args.seeds):
        spec = BundleSpec(
            persons=args.persons, cameras=args.cameras, width=args.size, height=args.size,
            frames=max(args.frames, args.tracked + 1), motion=args.motion, seed=seed,
        )  # fmt: skip
        row = run_seed(spec, args.work, args.count, args.tracked, args.plates)
        rows.append(row)
        if "error" in row:
            print(f"| {seed} | 0 | {row['error']} | | | | no |", flush=True)
            continue
        print(
            f"| {seed} | {row['found']} of {args.persons} | {_mm(row['initial_mm'])} | "
            f"{_mm(row['tracked_mm'])} | {row['initialisation_s']:.0f} | "
            f"{row['tracking_s']:.0f} | {'yes' if row['passed'] else 'no'} |",
            flush=True,
        )
    passed = sum(r["passed"] for r in rows)
    print(f"\npassed {passed} of {len(rows)} seeds (the acceptance asks for at least 9 of 10)")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
