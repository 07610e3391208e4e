"""Benchmark of the multi-person segmentation (paper Sec. 5): accuracy and seconds per frame.

On a synthetic bundle (``troupe synth`` options below, cached under --cache by its options),
every evaluated frame t+1 is segmented given the GROUND-TRUTH persons of frame t (surfaces and
poses, worker.vision.segmentation.ground_truth); appearance models are fitted to the ground-truth
labels of frame 0 and frame t, with parts from the models rendered into those frames. Reports
the labelling accuracy over the foreground pixels (mask and true person; paper Sec. 6.2.2) per
camera and overall, identity swaps, and wall-clock / CPU seconds of the stages: appearance fit,
shape prior (eq. (18)-(23)), and the views' unary + MRF + contours.

Tables on request: --samples 25,50,100,200,300,400 (Fig. 13: accuracy and seconds against n),
--ablation (Fig. 14: appearance only, shape prior only, both), --renderers (the prior's
samples rasterised, the default, or ray-cast), --grid 32,64,128,1000 [--grid-n
50] (cost of rendering the prior at reduced resolution; a grid as large as the image is full
resolution), --processes 1,2 (speed-up of the view pool, which then also runs the mixture fits
and the prior's pose samples).

Run: .venv/bin/python benchmarks/bench_segmentation.py [--motion hug] [--size 1000]
     [--cameras 8] [--frames 4,8,11] [--degraded] [--samples ...] [--ablation] [--renderers]
     [--grid ...]
     [--processes 1,2] [--json out.json] [--png out.png]
Prints tables; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import cv2
import numpy as np

from worker.vision.bundle import load_bundle
from worker.vision.render import colorize_persons
from worker.vision.segmentation.appearance import LabelledView, fit_appearance, part_map
from worker.vision.segmentation.evaluate import accuracy_report, identity_swaps
from worker.vision.segmentation.ground_truth import (
    ground_truth_person_states,
    load_bundle_templates,
)
from worker.vision.segmentation.labels import LabelSpace
from worker.vision.segmentation.segment import segment_frame, view_pool
from worker.vision.segmentation.settings import SegmentationSettings
from worker.vision.segmentation.shape_prior import compute_shape_prior
from worker.vision.synth.bundle_writer import SynthOptions, synthesize

#: Degraded data: similar-toned clothes, sensor noise (grey levels std), silhouette noise.
DEGRADED = dict(similar_tones=True, sensor_noise=4.0, silhouette_noise=0.02)
#: Frames of the synthetic bundle (evaluated frames must be below).
BUNDLE_FRAMES = 12
DEFAULT_CACHE = Path("/tmp/troupe-bench-segmentation")


def bundle_for(args) -> Path:
    """The bundle of the command-line options, synthesised once into the cache."""
    extra = DEGRADED if args.degraded else {}
    options = SynthOptions(
        persons=args.persons,
        cameras=args.cameras,
        frames=BUNDLE_FRAMES,
        width=args.size,
        height=args.size,
        motion=args.motion,
        seed=args.seed,
        **extra,
    )
    name = (
        f"{args.motion}_p{args.persons}_c{args.cameras}_{args.size}_s{args.seed}"
        f"{'_deg' if args.degraded else ''}"
    )
    root = Path(args.cache) / name
    if not (root / "synth.json").is_file():
        print(f"synthesising {root} ...", flush=True)
        synthesize(root, options)
    return root


class Timer:
    """Wall-clock and process CPU seconds of a block."""

    def __enter__(self):
        self.wall, self.cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.wall
        self.cpu = time.process_time() - self.cpu


def labelled_views(bundle, cameras, frame: int, persons) -> list[LabelledView]:
    out = []
    for cam in cameras:
        labels = bundle.ground_truth_labels(cam.name, frame)
        out.append(
            LabelledView(bundle.image(cam.name, frame), labels, part_map(cam, labels, persons))
        )
    return out


def run_frames(root: Path, frames: list[int], settings: SegmentationSettings, pool=None) -> dict:
    """Segment the given frames with ground truth of the previous frames; accuracy + timings."""
    bundle = load_bundle(root)
    templates = load_bundle_templates(root)
    cameras = list(bundle.calibration.cameras)
    first = ground_truth_person_states(root, 0, templates)
    first_views = labelled_views(bundle, cameras, 0, first)
    preds, gts, fgs, swaps_in = {}, {}, {}, []
    stages = {"appearance": [], "prior": [], "views": []}
    cpu = {"appearance": [], "prior": [], "views": []}
    for f in frames:
        previous = ground_truth_person_states(root, f - 1, templates)
        with Timer() as t_app:
            views = first_views + labelled_views(bundle, cameras, f - 1, previous)
            appearance = fit_appearance(
                views, LabelSpace.of(previous), settings.appearance, executor=pool
            )
        images = [bundle.image(c.name, f) for c in cameras]
        masks = [bundle.mask(c.name, f) for c in cameras]
        with Timer() as t_prior:
            prior = compute_shape_prior(cameras, masks, previous, settings.prior, executor=pool)
        with Timer() as t_views:
            seg = segment_frame(
                cameras, images, masks, previous, appearance, settings, prior=prior, executor=pool
            )
        for name, t in (("appearance", t_app), ("prior", t_prior), ("views", t_views)):
            stages[name].append(t.wall)
            cpu[name].append(t.cpu)
        frame_views = {}
        for i, cam in enumerate(cameras):
            gt = bundle.ground_truth_labels(cam.name, f)
            scored = masks[i] & (gt > 0)
            pred = seg.labels(cam.name)
            preds.setdefault(cam.name, []).append(pred)
            gts.setdefault(cam.name, []).append(gt)
            fgs.setdefault(cam.name, []).append(scored)
            frame_views[cam.name] = (pred, gt, scored)
        swaps_in.append(frame_views)
    report = accuracy_report(
        {k: np.stack(v) for k, v in preds.items()},
        {k: np.stack(v) for k, v in gts.items()},
        {k: np.stack(v) for k, v in fgs.items()},
    )
    swaps = identity_swaps(swaps_in)
    return {
        "report": report,
        "swaps": swaps,
        "wall": {k: float(np.median(v)) for k, v in stages.items()},
        "cpu": {k: float(np.median(v)) for k, v in cpu.items()},
        "preds": preds,
        "gts": gts,
        "fgs": fgs,
        "bundle": bundle,
    }


def with_prior(settings: SegmentationSettings, **update) -> SegmentationSettings:
    return settings.model_copy(update={"prior": settings.prior.model_copy(update=update)})


def with_mrf(settings: SegmentationSettings, **update) -> SegmentationSettings:
    return settings.model_copy(update={"mrf": settings.mrf.model_copy(update=update)})


def row(label: str, out: dict) -> str:
    rep = out["report"]
    worst = rep.worst_camera
    return (
        f"{label:<28} {100 * rep.overall:>8.3f} {100 * worst[1]:>8.3f} {len(out['swaps']):>6d}"
        f" {out['wall']['prior']:>8.2f} {out['wall']['views']:>8.2f} {out['wall']['appearance']:>8.2f}"
        f" {out['cpu']['prior']:>8.2f} {out['cpu']['views']:>8.2f}"
    )


HEADER = (
    f"{'setting':<28} {'acc %':>8} {'worst %':>8} {'swaps':>6} {'prior s':>8} {'views s':>8}"
    f" {'app s':>8} {'prior cpu':>8} {'views cpu':>8}"
)


def save_png(out: dict, path: Path) -> None:
    """The first evaluated frame of every camera: image | truth | prediction (errors yellow)."""
    tiles = []
    for name in out["preds"]:
        pred, gt, scored = out["preds"][name][0], out["gts"][name][0], out["fgs"][name][0]
        ys, xs = np.nonzero(gt > 0)
        pad = 10
        y0, y1 = max(ys.min() - pad, 0), min(ys.max() + pad, gt.shape[0])
        x0, x1 = max(xs.min() - pad, 0), min(xs.max() + pad, gt.shape[1])
        err = colorize_persons(pred).copy()
        err[(pred != gt) & scored] = (255, 255, 0)
        tiles.append(
            np.hstack([colorize_persons(gt), err])[
                y0:y1, np.r_[x0:x1, gt.shape[1] + x0 : gt.shape[1] + x1]
            ]
        )
    h = max(t.shape[0] for t in tiles)
    image = np.hstack([np.pad(t, ((0, h - t.shape[0]), (0, 4), (0, 0))) for t in tiles])
    cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--motion", default="hug")
    ap.add_argument("--persons", type=int, default=2)
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--size", type=int, default=1000, help="image width = height, pixels")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--degraded", action="store_true", help="similar tones + noise")
    ap.add_argument("--frames", default="4,8,11", help="frames t+1 to segment (comma list)")
    ap.add_argument("--samples", default="", help="Fig. 13: comma list of n")
    ap.add_argument("--grid", default="", help="comma list of prior grid sizes, pixels")
    ap.add_argument(
        "--grid-n", type=int, default=0, help="pose samples of the grid runs (0: default)"
    )
    ap.add_argument("--ablation", action="store_true", help="Fig. 14 table")
    ap.add_argument(
        "--renderers", action="store_true", help="the prior's samples rasterised vs ray-cast"
    )
    ap.add_argument("--processes", default="", help="comma list of view-pool sizes")
    ap.add_argument("--cache", default=str(DEFAULT_CACHE))
    ap.add_argument("--json", default="", help="write the results here")
    ap.add_argument("--png", default="", help="write label maps of the first frame here")
    args, _ = ap.parse_known_args()
    root = bundle_for(args)
    frames = [int(f) for f in args.frames.split(",") if f]
    base = SegmentationSettings()
    print(
        f"segmentation: {args.persons} persons x {args.cameras} cameras x {args.size}x{args.size},"
        f" {args.motion}{' degraded' if args.degraded else ''}, frames {frames}, GT of frame t;"
        f" {os.cpu_count()} CPUs, {platform.processor() or platform.machine()}"
    )
    print("seconds: median per frame, wall clock (CPU = process time, all threads)")
    print(HEADER)
    results = {}
    main_out = run_frames(root, frames, base)
    results["default"] = main_out
    print(row("default", main_out), flush=True)
    for n in [int(x) for x in args.samples.split(",") if x]:
        out = run_frames(root, frames, with_prior(base, n_samples=n))
        results[f"n={n}"] = out
        print(row(f"n = {n}", out), flush=True)
    grid_n = args.grid_n or base.prior.n_samples
    for g in [int(x) for x in args.grid.split(",") if x]:
        out = run_frames(root, frames, with_prior(base, grid_px=g, n_samples=grid_n))
        results[f"grid={g},n={grid_n}"] = out
        print(row(f"prior grid {g} px, n = {grid_n}", out), flush=True)
    if args.ablation:
        for label, s in (
            ("appearance only", with_mrf(base, use_shape_prior=False)),
            ("shape prior only", with_mrf(base, use_appearance=False)),
            ("both", base),
        ):
            out = run_frames(root, frames, s)
            results[label] = out
            print(row(label, out), flush=True)
    if args.renderers:
        for r in ("raster", "raycast"):
            out = run_frames(root, frames, with_prior(base, renderer=r))
            results[f"renderer={r}"] = out
            print(row(f"prior renderer {r}", out), flush=True)
    for p in [int(x) for x in args.processes.split(",") if x]:
        if p == 1:
            out = run_frames(root, frames, base)
        else:
            with view_pool(p) as pool:
                list(pool.map(abs, range(p)))  # start the workers outside the timing
                out = run_frames(root, frames, base, pool=pool)
        results[f"processes={p}"] = out
        print(row(f"{p} view processes", out), flush=True)
    print(
        "per camera (default, %):",
        " ".join(f"{k} {100 * v:.2f}" for k, v in main_out["report"].per_camera.items()),
    )
    if args.png:
        save_png(main_out, Path(args.png))
    if args.json:
        doc = {
            "bundle": str(root),
            "frames": frames,
            "settings": base.model_dump(),
            "results": {
                k: {
                    "label_accuracy": v["report"].to_dict(),
                    "identity_swaps": len(v["swaps"]),
                    "wall_s": v["wall"],
                    "cpu_s": v["cpu"],
                }
                for k, v in results.items()
            },
        }
        Path(args.json).write_text(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
