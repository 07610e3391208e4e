"""The learned-mask foreground (worker/vision/foreground/learned_masks.py) on one-frame uploads.

Rows, per Pose2Sim Demo_MultiPerson frame asked (``tests/data``, 4 real views of 1088 x 1920,
two performers, no plate), each frame written alone as a one-frame bundle:

* the persons the learned stage finds per view and the seconds of frame 0's foreground;
* the persons ``find_persons`` finds in the visual hull of that foreground, their heights;
* per view, each found person's projected hull against the learned mask of the same person
  (IoU, best match among the view's persons);
* the same with the learned masks off (the old foreground: one frame is its own temporal
  background).

With ``--track N``: the first N frames as a bundle through the capture driver (in process,
``persons: auto``, the small first-pose budget of tests/test_pipeline_auto_pose2sim.py, no
refinement): per frame, each tracked person's projected surface against the learned mask of
the same person (IoU, best match in the view), and the seconds.

With ``--synth``: a ``troupe synth`` render (2 persons hugging, 4 cameras, 1000 x 1000, one
frame) through the learned stage: persons found per view, and per true person the share of
his pixels the learned union covers, beside background subtraction's IoU with the truth.

With ``--leave-out CAM`` as well: tracked with the other three cameras, and scored in CAM,
which took no part: each person's projected surface against his learned mask there (IoU,
Hungarian pairing) and the median landmark reprojection error there, per frame and overall.

Run: .venv/bin/python benchmarks/bench_learned_foreground.py [--frames 0 50 99] [--synth]
[--track N [--leave-out CAM] [--keypoint-weight W] [--tracking JSON]]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from worker.vision.bundle import load_bundle  # noqa: E402
from worker.vision.calibration import read_calibration, write_calibration_json  # noqa: E402
from worker.vision.foreground import Foreground, SilhouetteSettings  # noqa: E402
from worker.vision.foreground.learned_masks import PersonMasks  # noqa: E402
from worker.vision.foreground.settings import LearnedMaskSettings  # noqa: E402
from worker.vision.foreground.subtraction import foreground_mask  # noqa: E402
from worker.vision.initialisation.find_persons import FindPersonsError, find_persons  # noqa: E402

DEMO = REPO_ROOT / "tests/data/perfanalytics__pose2sim/Pose2Sim/Demo_MultiPerson"
VIEWS = ("cam01", "cam02", "cam03", "cam04")
OFF = SilhouetteSettings(learned=LearnedMaskSettings(mode="off"))


def one_frame_bundle(root: Path, frame: int, count: int = 1, leave_out: str | None = None) -> Path:
    """Frames ``frame .. frame + count - 1`` of every view as a bundle at ``root`` (numbered
    from 0; no plate, no masks); without the camera ``leave_out`` (frames and calibration)
    when given."""
    from dataclasses import replace

    for cam in (v for v in VIEWS if v != leave_out):
        capture = cv2.VideoCapture(str(DEMO / "videos" / f"{cam}.mp4"))
        capture.set(cv2.CAP_PROP_POS_FRAMES, frame)
        (root / "cameras" / cam).mkdir(parents=True)
        for i in range(count):
            ok, bgr = capture.read()
            if not ok:
                raise SystemExit(f"cannot read frame {frame + i} of {cam}")
            cv2.imwrite(str(root / "cameras" / cam / f"{i:06d}.png"), bgr)
        capture.release()
    calibration = read_calibration(DEMO / "calibration" / "Calib.qca.txt")
    if leave_out is not None:
        kept = tuple(c for c in calibration.cameras if c.name != leave_out)
        calibration = replace(calibration, cameras=kept)
    write_calibration_json(calibration, root)
    return root


def hull_view(points: np.ndarray, voxel_m: float, camera, shape) -> np.ndarray:
    """(H, W) bool: voxel centres (N, 3) m projected, each a disc of its half-diagonal."""
    uv, depth = camera.project_with_depth(points)
    out = np.zeros(shape, np.uint8)
    for (u, v), z in zip(np.round(uv).astype(int), depth, strict=True):
        radius = max(1, int(round(0.87 * voxel_m * float(camera.K[0, 0]) / z)))
        cv2.circle(out, (int(u), int(v)), radius, 1, -1)
    return out > 0


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = int(np.count_nonzero(a | b))
    return float(np.count_nonzero(a & b)) / max(union, 1)


def pose2sim_row(frame: int, work: Path) -> None:
    bundle = load_bundle(one_frame_bundle(work / f"f{frame:03d}", frame))
    person_masks = PersonMasks()
    start = time.perf_counter()
    masks = Foreground(bundle, person_masks=person_masks).by_camera(0)
    seconds = time.perf_counter() - start
    evidence = person_masks.last
    assert evidence is not None
    found = {cam: len(evidence.found(cam)) for cam in bundle.cameras}
    print(f"frame {frame}: learned persons per view {found}, foreground {seconds:.2f} s")
    start = time.perf_counter()
    persons = find_persons(bundle.calibration, masks)
    seconds = time.perf_counter() - start
    heights = ", ".join(f"{p.height_m:.2f}" for p in persons)
    print(f"  hull: {len(persons)} persons, heights {heights} m ({seconds:.2f} s)")
    for cam in bundle.cameras:
        own = [e.mask > 0.5 for e in evidence.found(cam).values()]
        if not own:
            print(f"  {cam}: no learned person (the view's foreground is subtraction's)")
            continue
        camera = bundle.calibration.camera(cam)
        ious = [
            max(iou(hull_view(p.points, p.voxel_m, camera, masks[cam].shape), m) for m in own)
            for p in persons
        ]
        print(f"  {cam}: hull vs own learned mask IoU " + ", ".join(f"{x:.3f}" for x in ious))
    old = Foreground(bundle, OFF).by_camera(0)
    pixels = {cam: int(m.sum()) for cam, m in old.items()}
    try:
        count = len(find_persons(bundle.calibration, old))
        print(f"  learned masks off: foreground px {pixels}, {count} persons")
    except FindPersonsError as exc:
        print(f"  learned masks off: foreground px {pixels}: {exc}")


LEAN_INIT = {"headings": 4, "top_seeds": 1, "iterations": 4, "particles": 60, "rounds": 1}


def mesh_view(camera, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixels the projected triangles (T, 3) of ``vertices`` (V, 3) m cover."""
    pixels, _ = camera.project_with_depth(np.asarray(vertices, np.float64))
    out = np.zeros((camera.height, camera.width), np.uint8)
    for triangle in np.round(pixels[faces] * 16).astype(np.int32):
        cv2.fillConvexPoly(out, triangle, 1, shift=4)
    return out > 0


def track_row(
    count: int,
    work: Path,
    keypoint_weight: float | None = None,
    extra: dict | None = None,
    leave_out: str | None = None,
) -> None:
    from worker.capture.driver import INITIALISATION_DIR, run_capture
    from worker.vision.body.gltf_template import load_template

    root = one_frame_bundle(work / "track", 0, count, leave_out)
    job = work / "job"
    job.mkdir()
    tracking: dict = {"refinement": {"enabled": False}}
    if keypoint_weight is not None:
        tracking["local"] = {"keypoint_weight": keypoint_weight}
    for part, values in (extra or {}).items():
        tracking[part] = {**tracking.get(part, {}), **values}
    print(f"tracking options: {json.dumps(tracking)}")
    start = time.perf_counter()
    tracked: list[float] = []  # when each frame was done (the "tracking" progress calls)

    def on_frame(progress) -> None:
        if progress.stage == "tracking":
            tracked.append(time.perf_counter())

    run_capture(
        job,
        root,
        persons="auto",
        options={"initialisation": LEAN_INIT, "tracking": tracking},
        start_frame=0,
        checkpoint_dir=job / "checkpoints",
        on_frame=on_frame,
        should_stop=lambda: False,
    )
    frames = np.diff(tracked)
    print(
        f"track {count} frames: initialisation and frame 0 {tracked[0] - start:.1f} s, then "
        f"{np.median(frames):.1f} s per frame (median; {frames.min():.1f}-{frames.max():.1f})"
    )
    bundle = load_bundle(root)
    surfaces = np.load(job / "results" / "surfaces.npz")
    templates = {
        pid: load_template(job / INITIALISATION_DIR / "templates" / f"{pid}.glb", name=pid)
        for pid in surfaces.files
    }
    faces = {pid: t.faces for pid, t in templates.items()}
    tracks = json.loads((job / "results" / "tracks.json").read_text())
    if leave_out is not None:
        left_out_row(work, count, leave_out, tracks, surfaces, templates)
    ran = [
        sum(bool(f["persons"][pid].get("global_optimisation")) for f in tracks["frames"])
        for pid in surfaces.files
    ]
    print("global optimisation ran in " + ", ".join(f"{n}/{count}" for n in ran) + " frames")
    person_masks = PersonMasks()
    for i in range(count):
        persons = tracks["frames"][i]["persons"]
        errors = "; ".join(
            f"{pid} "
            + ", ".join(
                f"{persons[pid]['keypoint_errors_px'].get(cam, float('nan')):.0f}"
                for cam in bundle.cameras
            )
            for pid in surfaces.files
        )
        print(f"  frame {i}: landmark reprojection error px per view: {errors}")
        person_masks.frame("track", i, {cam: bundle.image(cam, i) for cam in bundle.cameras})
        evidence = person_masks.last
        assert evidence is not None
        cells = []
        for pid in surfaces.files:
            ious = []
            for cam in bundle.cameras:
                own = [e.mask > 0.5 for e in evidence.found(cam).values()]
                drawn = mesh_view(bundle.calibration.camera(cam), surfaces[pid][i], faces[pid])
                ious.append(max((iou(drawn, m) for m in own), default=0.0))
            cells.append(f"{pid} " + ", ".join(f"{x:.2f}" for x in ious))
        print(f"  frame {i}: IoU with own learned mask per view: " + "; ".join(cells))


def left_out_row(work: Path, count: int, cam: str, tracks: dict, surfaces, templates) -> None:
    """The persons tracked without camera ``cam`` projected into it: per person the IoU of
    his projected surface with the learned mask paired with him (Hungarian on IoU) and the
    median landmark reprojection error (``keypoint_errors``, labels as given), per frame,
    then the mean IoU and the median error over the frames."""
    from scipy.optimize import linear_sum_assignment

    from worker.vision.learned.joint_map import landmark_joints
    from worker.vision.tracking.keypoint_errors import keypoint_errors

    full = load_bundle(one_frame_bundle(work / "full", 0, count))
    camera = full.calibration.camera(cam)
    pids = sorted(surfaces.files)
    maps = {p: landmark_joints(templates[p].skeleton.names) for p in pids}
    person_masks = PersonMasks()
    ious: dict[str, list[float]] = {p: [] for p in pids}
    errors: dict[str, list[float]] = {p: [] for p in pids}
    for i in range(count):
        person_masks.frame("full", i, {cam: full.image(cam, i)})
        evidence = person_masks.last
        assert evidence is not None
        masks = [e.mask > 0.5 for e in evidence.found(cam).values()]
        drawn = {p: mesh_view(camera, surfaces[p][i], templates[p].faces) for p in pids}
        if masks:
            overlap = np.array([[iou(drawn[p], m) for m in masks] for p in pids])
            rows, cols = linear_sum_assignment(-overlap)
            paired = dict(zip(rows.tolist(), cols.tolist(), strict=True))
        else:
            overlap, paired = np.zeros((len(pids), 0)), {}
        for r, p in enumerate(pids):
            ious[p].append(float(overlap[r, paired[r]]) if r in paired else 0.0)
        joints = {
            p: np.array([tracks["frames"][i]["persons"][p]["joints"][n] for n in
                         templates[p].skeleton.names])
            for p in pids
        }  # fmt: skip
        found = keypoint_errors([camera], joints, maps, evidence)
        for p in pids:
            if cam in found.get(p, {}):
                errors[p].append(found[p][cam])
        print(
            f"  frame {i}, left-out {cam}: "
            + "; ".join(
                f"{p} IoU {ious[p][-1]:.2f}, landmarks "
                f"{found.get(p, {}).get(cam, float('nan')):.0f} px"
                for p in pids
            )
        )
    print(
        f"left-out {cam}, {count} frames: "
        + "; ".join(
            f"{p} mean IoU {np.mean(ious[p]):.3f} (min {min(ious[p]):.2f}), median landmark "
            f"error {np.median(errors[p]) if errors[p] else float('nan'):.1f} px "
            f"({len(errors[p])} frames paired)"
            for p in pids
        )
    )


def synth_row(work: Path) -> None:
    from worker.vision.synth.bundle_writer import SynthOptions, synthesize

    root = work / "synth"
    synthesize(root, SynthOptions(persons=2, cameras=4, frames=1, seed=0))
    bundle = load_bundle(root)
    person_masks = PersonMasks()
    images = {cam: bundle.image(cam, 0) for cam in bundle.cameras}
    soft = person_masks.frame("synth", 0, images)
    evidence = person_masks.last
    assert evidence is not None
    print("synth (hug, 2 persons, 4 cameras, 1000 x 1000):")
    for cam in bundle.cameras:
        truth = bundle.ground_truth_labels(cam, 0)
        plate = bundle.background(cam)
        assert truth is not None and plate is not None
        learned = soft[cam]
        union = learned > 0.5 if learned is not None else np.zeros(truth.shape, bool)
        recall = [
            float(np.count_nonzero(union & (truth == k)) / np.count_nonzero(truth == k))
            for k in range(1, int(truth.max()) + 1)
        ]
        subtracted = foreground_mask(images[cam], plate)
        print(
            f"  {cam}: learned persons {len(evidence.found(cam))}, union covers "
            + ", ".join(f"{r:.2f}" for r in recall)
            + f" of each person; subtraction IoU {iou(subtracted, truth > 0):.3f}"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, nargs="*", default=[0])
    parser.add_argument("--synth", action="store_true")
    parser.add_argument("--track", type=int, default=0, metavar="N")
    parser.add_argument(
        "--keypoint-weight",
        type=float,
        default=None,
        help="local.keypoint_weight of the --track run (default: the settings' own)",
    )
    parser.add_argument(
        "--tracking",
        type=json.loads,
        default=None,
        metavar="JSON",
        help='further tracking options of the --track run, e.g. \'{"global": '
        '{"keypoint_weight": 0}}\'',
    )
    parser.add_argument(
        "--leave-out",
        choices=VIEWS,
        default=None,
        help="track with the other three cameras and score the projection into this one",
    )
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-learned-fg-") as tmp:
        for frame in args.frames:
            pose2sim_row(frame, Path(tmp))
        if args.synth:
            synth_row(Path(tmp))
        if args.track:
            track_row(args.track, Path(tmp), args.keypoint_weight, args.tracking, args.leave_out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
