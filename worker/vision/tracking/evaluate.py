"""`troupe eval BUNDLE DIR`: compare tracks.json (+ surfaces.npz, + the label maps) with a
synthetic bundle's ground truth and write report.json and PNG plots.

report.json has ``joint_error_mm`` (mean, std, p95, max over all persons, frames, joints;
a rig's fingers and eyes, worker.vision.body.rig_joints.UNSCORED_KINDS, are left out of it and
of the lost frames, and kept in ``per_joint_mm``),
``vertex_error_mm`` (mean), ``lost_frames`` (frames where a person's mean joint error exceeds
LOST_FRAME_MM), ``frames``, and ``persons.<id>.joint_error_mm`` / ``per_joint_mm`` /
``per_frame_mm``.

Segmentation (paper Sec. 6.2.2), from the tracker's person maps ``DIR/labels/<cam>/<frame>.png``
(0 background, k + 1 the k-th person of tracks.json; ``troupe track`` and the jobs write them)
against ``BUNDLE/ground_truth/labels/<cam>/<frame>.png`` (k = person p<k>), with the measures of
:mod:`worker.vision.segmentation.evaluate`:

* ``label_accuracy``: fraction of the true foreground pixels (ground truth > 0) labelled with
  their true person: ``overall`` (all views' pixels pooled), ``mean_camera``, ``per_camera``,
  ``worst_camera`` and ``per_frame`` (camera -> accuracy per frame). With one person it is
  computed the same way and then measures how much of the true silhouette the tracker's
  silhouette covers. null when DIR has no labels/ (tracks from elsewhere).
* ``identity_swaps``: ``count`` of views (frame, camera) whose best overlap assignment of true
  to predicted persons is not the identity, ``frames`` (indices with at least one), and
  ``views`` (frame index, frame id, camera, assignment true person -> predicted person). 0 with
  one person by construction; null without labels/.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from api.tracks import TracksDocument
from worker.vision.body.rig_joints import is_scored
from worker.vision.export.label_maps import LABELS_DIR
from worker.vision.segmentation.evaluate import (
    SWAP_MIN_PIXELS,
    AccuracyReport,
    identity_swaps,
    label_counts,
)

#: A frame is lost when a person's mean joint error is above this, millimetres.
LOST_FRAME_MM = 60.0


class EvaluationError(ValueError):
    """Tracks and ground truth do not fit together."""


def _stats(errors_mm: np.ndarray) -> dict[str, float]:
    e = np.asarray(errors_mm, dtype=np.float64).ravel()
    if e.size == 0:
        return {"mean": 0.0, "std": 0.0, "p95": 0.0, "max": 0.0}
    return {
        "mean": float(e.mean()),
        "std": float(e.std()),
        "p95": float(np.percentile(e, 95)),
        "max": float(e.max()),
    }


def _read_labels(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None or image.ndim != 2:
        raise EvaluationError(f"{path}: missing or not a single-channel label image")
    return image


def _label_lookup(tracked: list[str], gt_persons: list[str]) -> np.ndarray:
    """(256,) uint8: the tracker's label (k + 1 = tracked[k]) -> the ground truth's label of
    that person (its place in the ground truth + 1); unknown labels -> 255 (never true)."""
    lut = np.full(256, 255, np.uint8)
    lut[0] = 0
    for k, pid in enumerate(tracked):
        lut[k + 1] = gt_persons.index(pid) + 1
    return lut


def label_evaluation(
    bundle_path: str | Path,
    tracks_dir: str | Path,
    frames: list[tuple[int, str]],
    tracked: list[str],
    gt_persons: list[str],
    min_pixels: int = SWAP_MIN_PIXELS,
) -> tuple[dict | None, dict | None]:
    """(label_accuracy, identity_swaps) entries of report.json (module doc), or (None, None)
    when tracks_dir has no labels/.

    frames: (index, frame id) of the tracked frames. tracked: the person ids in tracks.json
    order (label k + 1 is tracked[k]). gt_persons: the ground truth's person ids in order.
    The pixels of ground-truth persons that were not tracked count as mislabelled.
    """
    pred_root = Path(tracks_dir) / LABELS_DIR
    gt_root = Path(bundle_path) / "ground_truth" / "labels"
    if not pred_root.is_dir():
        return None, None
    if not gt_root.is_dir():
        raise EvaluationError(f"{bundle_path}: no ground_truth/labels/ to score labels/ against")
    cameras = sorted(p.name for p in gt_root.iterdir() if p.is_dir())
    lut = _label_lookup(tracked, gt_persons)
    correct = dict.fromkeys(cameras, 0)
    scored = dict.fromkeys(cameras, 0)
    per_frame: dict[str, list[float]] = {cam: [] for cam in cameras}
    swaps = []
    for index, frame_id in frames:
        views = {}
        for cam in cameras:
            gt = _read_labels(gt_root / cam / f"{frame_id}.png")
            pred = lut[_read_labels(pred_root / cam / f"{frame_id}.png")]
            c, n = label_counts(pred, gt)  # Sec. 6.2.2: over the true foreground
            correct[cam] += c
            scored[cam] += n
            per_frame[cam].append(c / n if n else 1.0)
            views[cam] = (pred, gt, None)
        swaps += [dataclasses.replace(s, frame=index) for s in identity_swaps([views], min_pixels)]
    per_camera = {cam: correct[cam] / scored[cam] if scored[cam] else 1.0 for cam in cameras}
    acc = AccuracyReport(per_camera, correct, scored)
    worst = acc.worst_camera if per_camera else None
    accuracy = acc.to_dict() | {
        "worst_camera": None if worst is None else {"camera": worst[0], "accuracy": worst[1]},
        "pixels_scored": int(sum(scored.values())),
        "per_frame": per_frame,
    }
    frame_ids = dict(frames)
    swap_entry = {
        "count": len(swaps),
        "frames": sorted({s.frame for s in swaps}),
        "views": [
            {
                "frame": s.frame,
                "frame_id": frame_ids[s.frame],
                "camera": s.camera,
                "assignment": {
                    gt_persons[t - 1]: _person_of(p, gt_persons) for t, p in s.assignment.items()
                },
            }
            for s in swaps
        ],
        "min_pixels": min_pixels,
    }
    return accuracy, swap_entry


def _person_of(label: int, gt_persons: list[str]) -> str | None:
    """Ground-truth label -> person id (None for a label no person has)."""
    return gt_persons[label - 1] if 1 <= label <= len(gt_persons) else None


def match_persons(doc: TracksDocument, gt: dict) -> dict[str, str]:
    """Tracked person id -> ground-truth person id by position, for tracks whose persons were
    found automatically (``persons: auto``) and so carry no ground-truth identity.

    The cost of a pair is the mean distance of their common joints at the first frame, metres;
    the assignment minimises the total cost (Hungarian method, scipy). Raises EvaluationError
    when there are more tracked persons than true ones.
    """
    from scipy.optimize import linear_sum_assignment

    tracked, truth = list(doc.persons), list(gt["persons"])
    if len(tracked) > len(truth):
        raise EvaluationError(
            f"{len(tracked)} tracked persons but only {len(truth)} in the ground truth"
        )
    first = doc.frames[0]
    cost = np.zeros((len(tracked), len(truth)))
    for a, pid in enumerate(tracked):
        joints = first.persons[pid].joints
        for b, gid in enumerate(truth):
            g = gt["persons"][gid]
            names = [nm for nm in joints if nm in g["joint_names"]]
            if not names:
                cost[a, b] = np.inf
                continue
            true0 = np.asarray(g["positions"][first.index], dtype=np.float64)
            est = np.array([joints[nm] for nm in names])
            cost[a, b] = np.linalg.norm(
                est - true0[[g["joint_names"].index(nm) for nm in names]], axis=1
            ).mean()
    rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e9))
    return {tracked[r]: truth[c] for r, c in zip(rows, cols, strict=True)}


def evaluate(
    bundle_path: str | Path, tracks_dir: str | Path, *, plots: bool = True, match: str = "id"
) -> dict:
    """Compute the report (and write report.json + plots into tracks_dir).

    match: "id" compares tracked person p<k> with true person p<k>; "nearest" pairs them by
    position at the first frame (``match_persons``), for persons found automatically.
    """
    if match not in ("id", "nearest"):
        raise EvaluationError(f"match must be 'id' or 'nearest', got {match!r}")
    bundle_path, tracks_dir = Path(bundle_path), Path(tracks_dir)
    doc, gt, gt_vertices, surfaces, tracks_file = _read_inputs(bundle_path, tracks_dir)

    n = len(doc.frames)
    if n == 0:
        raise EvaluationError(f"{tracks_file}: no frames")
    pairing = match_persons(doc, gt) if match == "nearest" else {p: p for p in doc.persons}
    persons = {}
    all_errors = []
    vertex_errors = []
    lost: set[int] = set()
    for pid, info in doc.persons.items():
        gid = pairing.get(pid)
        if gid is None or gid not in gt["persons"]:
            raise EvaluationError(
                f"person {pid!r} has no ground truth (has {sorted(gt['persons'])})"
            )
        names, all_err = _joint_errors(doc, pid, info.joint_names, gt["persons"][gid], n)
        scored = [j for j, nm in enumerate(names) if is_scored(nm)] or list(range(len(names)))
        err = all_err[:, scored]
        per_frame = err.mean(axis=1)
        lost.update(int(i) for i in np.flatnonzero(per_frame > LOST_FRAME_MM))
        all_errors.append(err)
        entry: dict[str, Any] = {
            "joint_error_mm": _stats(err),
            "per_joint_mm": {nm: float(all_err[:, j].mean()) for j, nm in enumerate(names)},
            "per_frame_mm": [float(x) for x in per_frame],
            "global_optimisation_frames": [
                f.index for f in doc.frames if f.persons[pid].global_optimisation
            ],
        }
        entry["ground_truth_person"] = gid
        ve = _vertex_errors(entry, pid, gid, n, gt_vertices, surfaces)
        if ve is not None:
            vertex_errors.append(ve)
        persons[pid] = entry
    report = {
        "frames": n,
        "joint_error_mm": _stats(np.concatenate([e.ravel() for e in all_errors])),
        "vertex_error_mm": _stats(np.concatenate([v.ravel() for v in vertex_errors]))
        if vertex_errors
        else None,
        "lost_frames": sorted(lost),
        "lost_frame_threshold_mm": LOST_FRAME_MM,
        "persons": persons,
    }
    report["label_accuracy"], report["identity_swaps"] = label_evaluation(
        bundle_path,
        tracks_dir,
        [(f.index, f.frame) for f in doc.frames],
        [pairing[p] for p in doc.persons],
        list(gt["persons"]),
    )
    (tracks_dir / "report.json").write_text(json.dumps(report, indent=2))
    if plots:
        _plots(report, tracks_dir)
    return report


def _read_inputs(bundle_path: Path, tracks_dir: Path):
    """The tracks (tracks.json), the true joints (ground_truth/joints.json, metres), the true
    vertices (ground_truth/vertices.npz, or None) and the tracked surfaces (or None).
    Returns (doc, gt, gt_vertices, surfaces, the tracks.json path)."""
    gt_dir = bundle_path / "ground_truth"
    if not (gt_dir / "joints.json").exists():
        raise EvaluationError(
            f"{bundle_path}: no ground_truth/joints.json (not a synthetic bundle)"
        )
    tracks_file = tracks_dir / "tracks.json"
    if not tracks_file.exists():
        raise EvaluationError(f"{tracks_dir}: no tracks.json")
    doc = TracksDocument.model_validate_json(tracks_file.read_text())
    gt = json.loads((gt_dir / "joints.json").read_text())
    gt_vertices = np.load(gt_dir / "vertices.npz") if (gt_dir / "vertices.npz").exists() else None
    surfaces_file = tracks_dir / (doc.surfaces or "surfaces.npz")
    surfaces = np.load(surfaces_file) if surfaces_file.exists() else None
    return doc, gt, gt_vertices, surfaces, tracks_file


def _joint_errors(
    doc: TracksDocument, pid: str, joint_names: list[str], g: dict, n: int
) -> tuple[list[str], np.ndarray]:
    """Position error of the joints that person pid shares with its ground truth g, over
    the n tracked frames. Returns (the joint names, errors (F, J) mm)."""
    names = [nm for nm in joint_names if nm in g["joint_names"]]
    if not names:
        raise EvaluationError(f"person {pid!r}: no joint names in common with the ground truth")
    gi = [g["joint_names"].index(nm) for nm in names]
    gt_pos = np.asarray(g["positions"], dtype=np.float64)[:n][:, gi]  # (F, J, 3)
    if len(gt_pos) < n:
        raise EvaluationError(f"tracks have {n} frames, ground truth only {len(gt_pos)}")
    est = np.array([[f.persons[pid].joints[nm] for nm in names] for f in doc.frames])
    err = np.linalg.norm(est - gt_pos, axis=-1) * 1000.0  # (F, J) mm
    return names, err


def _vertex_errors(
    entry: dict, pid: str, gid: str, n: int, gt_vertices, surfaces
) -> np.ndarray | None:
    """Vertex-to-vertex error (F, V) mm of person pid's tracked surface against the true one
    of gid, written into ``entry`` (None and the reason there when the meshes differ).
    Returns the errors, or None without a surface, truth or matching mesh."""
    if gt_vertices is not None and surfaces is not None and pid in surfaces.files:
        est_v, true_v = surfaces[pid][:n], gt_vertices[gid][:n]
        if est_v.shape[1:] == true_v.shape[1:]:
            ve = np.linalg.norm(est_v - true_v, axis=-1) * 1000.0
            entry["vertex_error_mm"] = _stats(ve)
            return ve
        # e.g. a template sized from the frames: no vertex-to-vertex truth
        entry["vertex_error_mm"] = None
        entry["vertex_error_skipped"] = (
            f"the tracked mesh has {est_v.shape[1]} vertices, the true one {true_v.shape[1]}"
        )
    return None


def _plots(report: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.2), dpi=100)
    for pid, p in report["persons"].items():
        ax.plot(p["per_frame_mm"], label=pid)
        g = p["global_optimisation_frames"]
        ax.scatter(g, [p["per_frame_mm"][i] for i in g], marker="x", s=14)
    ax.set_xlabel("frame")
    ax.set_ylabel("mean joint error (mm)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "error_over_time.png")
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(8, 3.2), dpi=100)
    for k, (pid, p) in enumerate(report["persons"].items()):
        names = list(p["per_joint_mm"])
        x = np.arange(len(names)) + 0.8 * k / max(len(report["persons"]), 1)
        ax.bar(x, list(p["per_joint_mm"].values()), width=0.8 / len(report["persons"]), label=pid)
        ax.set_xticks(np.arange(len(names)), names, rotation=70, fontsize=7)
    ax.set_ylabel("mean error (mm)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "error_per_joint.png")
    plt.close(fig)
    if report.get("label_accuracy"):
        fig, ax = plt.subplots(figsize=(8, 3.2), dpi=100)
        for cam, acc in report["label_accuracy"]["per_frame"].items():
            ax.plot(100.0 * np.asarray(acc), label=cam, lw=1)
        for f in report["identity_swaps"]["frames"]:
            ax.axvline(f, color="red", lw=0.8, ls=":")
        ax.set_xlabel("frame")
        ax.set_ylabel("label accuracy (%)")
        ax.legend(fontsize=7, ncol=4)
        fig.tight_layout()
        fig.savefig(out / "label_accuracy_over_time.png")
        plt.close(fig)
