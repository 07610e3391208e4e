"""Benchmark: a studio's own rig, tracked the way a studio would use Troupe.

Run: .venv/bin/python benchmarks/bench_rigs.py [--rig {bvh,xbot}] [--frames N] [--cameras C]
     [--size PX] [--work DIR] [--sift-min-inside X] [--sift-relative X] [--unfreeze]
     [--no-retry] [--alpha-first A] [--no-hinges] [--options JSON] [--unexplained] [--occlusion {labels,depth,render}] [--occlusion-margin M]
     [--json FILE]

Synthesises ``troupe synth --rig RIG --motion salsa --persons 2 --cameras C --width PX
--height PX --frames N --sensor-noise 2 --distortion-k1 -0.08`` (the CMU salsa pair,
hand-holding in the first frames, plates given; rig bvh: on the take's own 43-joint skeleton
with a body built from its bones; rig xbot: on the Mixamo Xbot model's own 67-joint rig, mesh
and skin) under ``--work`` (cached by name; needs TROUPE_TESTDATA or ../shared/testdata with
the salsa BVH files, and for xbot Xbot.glb), tracks it with the default settings (``track_bundle``, as ``troupe
track``; the flags change one setting each, for A/B runs) and prints the acceptance figures:
mean / p95 / max joint error (fingers and eyes left out, as ``troupe eval``), the forearms and
hands' mean, person-frames over 60 mm, labelling accuracy over the true foreground, identity
swaps, seconds per frame and the share of person-frames with global optimisation. Frame 0 (the
given pose) is left out of the errors and timings. Asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from worker.cli.library import SynthOptions, evaluate, synthesize, track_bundle  # noqa: E402
from worker.vision.body.rig_joints import is_scored  # noqa: E402
from worker.vision.tracking.evaluate import LOST_FRAME_MM  # noqa: E402
from worker.vision.tracking.settings import TrackingSettings  # noqa: E402

#: The acceptance targets of the rig case.
TARGETS = {
    "mean_mm": 15.0,
    "arms_mm": 25.0,
    "frames_over_60": 0,
    "label_accuracy_pct": 98.5,
    "swaps": 0,
    "s_per_frame": 4.0,
    "global_share_pct": 20.0,
}
#: Joints of each rig case.
RIG_JOINTS = {"bvh": 43, "xbot": 67}
#: Forearm and hand joints of a rig (SecondLife lForeArm / lHand, Mixamo LeftForeArm / LeftHand).
ARMS = re.compile(r"forearm$|hand$", re.IGNORECASE)


def settings_of(args: argparse.Namespace) -> TrackingSettings:
    # --options first (a partial TrackingSettings document), the single flags on top
    default = TrackingSettings.model_validate(json.loads(args.options or "{}"))
    local = default.local.model_copy(
        update={
            k: v
            for k, v in (
                ("sift_min_inside_sizes", args.sift_min_inside),
                ("sift_min_inside_relative", args.sift_relative),
                ("alpha_first", args.alpha_first),
            )
            if v is not None
        }
    )
    if args.no_retry:
        local = local.model_copy(update={"retry_first_with_alpha_after": False})
    if args.ar:
        local = local.model_copy(
            update={"autoregression_coefficients": tuple(float(a) for a in args.ar.split(","))}
        )
    update: dict = {"local": local}
    if args.unfreeze:
        update["rig"] = default.rig.model_copy(update={"frozen": ()})
    if args.unexplained:
        update["unexplained"] = default.unexplained.model_copy(update={"enabled": True})
    global_update = {
        k: v
        for k, v in (
            ("occlusion", args.occlusion),
            ("occlusion_depth_margin_m", args.occlusion_margin),
        )
        if v is not None
    }
    if args.no_hinges:
        global_update["label_through_body_hinges"] = False
    if global_update:
        update["global_"] = default.global_.model_copy(update=global_update)
    return default.model_copy(update=update)


def figures(bundle: Path, out: Path, seconds: float) -> dict:
    """The acceptance figures of one tracked run (frame 0 left out)."""
    report = evaluate(bundle, out, plots=False)
    doc = json.loads((out / "tracks.json").read_text())
    gt = json.loads((bundle / "ground_truth" / "joints.json").read_text())
    errors, arms, frames_over, global_frames = [], [], 0, 0
    n = report["frames"]
    for pid, person in doc["persons"].items():
        names = [nm for nm in person["joint_names"] if is_scored(nm)]
        g = gt["persons"][pid]
        true = np.asarray(g["positions"])[1:n][:, [g["joint_names"].index(nm) for nm in names]]
        est = np.array(
            [[f["persons"][pid]["joints"][nm] for nm in names] for f in doc["frames"][1:]]
        )
        err = np.linalg.norm(est - true, axis=-1) * 1000.0
        errors.append(err)
        arms.append(err[:, [j for j, nm in enumerate(names) if ARMS.search(nm)]])
        frames_over += int((err.mean(axis=1) > LOST_FRAME_MM).sum())
        global_frames += sum(
            1 for f in doc["frames"][1:] if f["persons"][pid]["global_optimisation"]
        )
    e = np.concatenate([x.ravel() for x in errors])
    acc = report.get("label_accuracy") or {}
    return {
        "frames": n,
        "mean_mm": float(e.mean()),
        "p95_mm": float(np.percentile(e, 95)),
        "max_mm": float(e.max()),
        "arms_mm": float(np.concatenate([a.ravel() for a in arms]).mean()),
        "frames_over_60": frames_over,
        "person_frames": len(errors) * (n - 1),
        "label_accuracy_pct": 100.0 * acc.get("overall", float("nan")),
        "swaps": report["identity_swaps"]["count"] if report.get("identity_swaps") else None,
        "s_per_frame": seconds / max(n - 1, 1),
        "global_share_pct": 100.0 * global_frames / (len(errors) * max(n - 1, 1)),
        "per_person_mm": {p: v["joint_error_mm"]["mean"] for p, v in report["persons"].items()},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rig", choices=("bvh", "xbot"), default="bvh")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--size", type=int, default=640, help="image side, pixels")
    ap.add_argument("--work", type=Path, default=Path("/tmp/troupe-bench-rigs"))
    ap.add_argument("--sift-min-inside", type=float, default=None)
    ap.add_argument("--sift-relative", type=float, default=None)
    ap.add_argument("--unfreeze", action="store_true", help="optimise every joint of the rig")
    ap.add_argument(
        "--no-retry",
        action="store_true",
        help="local.retry_first_with_alpha_after False (a rejected first iteration stops)",
    )
    ap.add_argument(
        "--alpha-first",
        type=float,
        default=None,
        help="local.alpha_first: the texture weight of the first iteration (default 2.0)",
    )
    ap.add_argument(
        "--ar",
        default=None,
        help="autoregression coefficients a1,a2,a3 of the pose prediction (default 3,-3,1)",
    )
    ap.add_argument(
        "--unexplained", action="store_true", help="switch the unexplained-foreground search on"
    )
    ap.add_argument(
        "--occlusion",
        choices=("labels", "depth", "render"),
        default=None,
        help="global.occlusion: which model pixels on other persons E_S leaves free",
    )
    ap.add_argument(
        "--occlusion-margin", type=float, default=None, help="global.occlusion_depth_margin_m"
    )
    ap.add_argument(
        "--no-hinges",
        action="store_true",
        help="global.label_through_body_hinges False: the labelling walk counts each rig "
        "joint's own DoF (the paper)",
    )
    ap.add_argument(
        "--options",
        default=None,
        help='tracking settings as JSON, e.g. \'{"global": {"render_scale": 0.5}}\' (the flags '
        "above apply on top)",
    )
    ap.add_argument("--tag", default="default", help="name of the tracking run's folder")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args()

    options = SynthOptions(
        persons=2, cameras=args.cameras, frames=args.frames, width=args.size, height=args.size,
        motion="salsa", rig=args.rig, sensor_noise=2.0, distortion_k1=-0.08,
    )  # fmt: skip
    name = f"{args.rig}_salsa_2p_{args.cameras}c_{args.size}px_{args.frames}f"
    bundle = args.work / name
    if not (bundle / "synth.json").exists():
        synthesize(bundle, options)
    out = args.work / f"{name}_{args.tag}"
    t0 = time.perf_counter()
    track_bundle(bundle, out, settings=settings_of(args))
    seconds = time.perf_counter() - t0
    fig = figures(bundle, out, seconds)
    print(f"rig {args.rig} ({RIG_JOINTS[args.rig]} joints), salsa, 2 persons x {args.cameras} cameras x {args.size}px, "
          f"{args.frames} frames, run {args.tag!r}")  # fmt: skip
    for key, value in fig.items():
        target = TARGETS.get(key)
        print(f"  {key:20s} {value if not isinstance(value, float) else round(value, 2)}"
              + (f"   (target {target})" if target is not None else ""))  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(fig, indent=2))


if __name__ == "__main__":
    main()
