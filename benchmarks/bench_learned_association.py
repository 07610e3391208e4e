"""Persons of one frame from the learned landmarks (worker/vision/initialisation/landmark_persons.py)
on Pose2Sim Demo_MultiPerson frames, each alone.

Rows per frame asked: the persons the detector finds per view (cam01-04); then per person
found by association, re-acquisition and triangulation: his views, the views where he was found
again, the views whose left/right labels were swapped (and limbs swapped on their own), the
ground position and stature, the median reprojection error over all his landmarks and per
view; and the seconds of the detector and of the rest.

With ``--init``: each frame as a one-frame bundle through ``initialise_persons`` (``persons:
auto``, no plate, the small first-pose budget of tests/test_pipeline_auto_pose2sim.py): the
persons, their heights and the seconds.

Run: .venv/bin/python benchmarks/bench_learned_association.py [--frames 0 50 99] [--init]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))
sys.path.insert(0, str(REPO_ROOT / "benchmarks"))

from bench_learned_foreground import DEMO, VIEWS, one_frame_bundle  # noqa: E402

from worker.vision.bundle import load_bundle  # noqa: E402
from worker.vision.calibration import read_calibration  # noqa: E402
from worker.vision.initialisation.landmark_persons import landmark_persons  # noqa: E402
from worker.vision.learned import LearnedEvidence  # noqa: E402

LEAN = {"headings": 4, "top_seeds": 1, "iterations": 4, "particles": 60, "rounds": 1}


def association_rows(frames: list[int]) -> None:
    calibration = read_calibration(DEMO / "calibration" / "Calib.qca.txt")
    cameras = [calibration.camera(cam) for cam in VIEWS]
    stage = LearnedEvidence()
    print(
        "| frame | detected per view | person | views | found again | labels swapped | "
        "x, y m | stature m | median error px (per view) | detector s | rest s |"
    )
    print("|" + " --- |" * 11)
    for index in frames:
        with tempfile.TemporaryDirectory() as folder:
            bundle = load_bundle(one_frame_bundle(Path(folder) / "b", index))
            images = {cam: bundle.image(cam, 0) for cam in VIEWS}
        start = time.perf_counter()
        evidence = stage.frame(("bench", index), images)
        detected = time.perf_counter()
        persons = landmark_persons(cameras, images, evidence, stage)
        done = time.perf_counter()
        counts = ", ".join(str(len(evidence.found(cam))) for cam in VIEWS)
        for k, p in enumerate(sorted(persons, key=lambda q: -q.height_m)):
            per_view = [
                f"{np.nanmedian(row):.1f}" if np.isfinite(row).any() else "-" for row in p.errors
            ]
            swapped = list(p.flipped) + [f"{c}: {'+'.join(sorted(s))}" for c, s in p.limbs.items()]
            print(
                f"| {index} | {counts} | {k + 1} | {len(p.views)} | "
                f"{', '.join(p.reacquired) or '-'} | {', '.join(swapped) or '-'} | "
                f"{p.centre_xy[0]:.2f}, {p.centre_xy[1]:.2f} | {p.height_m:.3f} | "
                f"{np.nanmedian(p.errors):.1f} ({', '.join(per_view)}) | "
                f"{detected - start:.1f} | {done - detected:.1f} |"
            )


def init_rows(frames: list[int]) -> None:
    from worker.vision.initialisation.auto import initialise_persons
    from worker.vision.initialisation.first_pose import FirstPoseSettings

    print("| frame | persons | heights m | centres m | warnings | seconds |")
    print("|" + " --- |" * 6)
    for index in frames:
        with tempfile.TemporaryDirectory() as folder:
            bundle = load_bundle(one_frame_bundle(Path(folder) / "b", index))
            start = time.perf_counter()
            found, warnings = initialise_persons(bundle, settings=FirstPoseSettings(**LEAN))
            seconds = time.perf_counter() - start
        heights = ", ".join(f"{p.height_m:.3f}" for p in found)
        centres = "; ".join(f"{p.centre_xy[0]:.2f}, {p.centre_xy[1]:.2f}" for p in found)
        print(
            f"| {index} | {len(found)} | {heights} | {centres} | {len(warnings)} | {seconds:.0f} |"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, nargs="+", default=[0, 50, 99])
    parser.add_argument("--init", action="store_true", help="also initialise_persons per frame")
    args = parser.parse_args()
    association_rows(args.frames)
    if args.init:
        init_rows(args.frames)


if __name__ == "__main__":
    main()
