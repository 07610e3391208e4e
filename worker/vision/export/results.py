"""``export_results``: everything a studio keeps from a job, written into its results folder.

tracks.json, surfaces.npz     the tracker's output (worker.vision.export.tracks_io)
result.glb                    skinned, animated persons with refined surfaces (gltf_result)
person_<id>.bvh               one BVH per person (bvh_export)
calibration.json              the calibration used (the viewer's camera view needs it)
labels/<cam>/<frame>.png      colourised label maps (label_maps), if given
frames/<cam>/<frame>.jpg      the footage, if the bundle is given (camera view)
quality.json                  per-frame quality for the viewer: residuals, global flags,
                              errors against ground truth when given
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import cv2
import numpy as np

from api.tracks import TracksDocument
from worker.vision.body.template import BodyTemplate
from worker.vision.bundle import Bundle
from worker.vision.calibration import Calibration, write_calibration_json
from worker.vision.export.bvh_export import write_person_bvh
from worker.vision.export.gltf_result import write_result_glb
from worker.vision.export.label_maps import LABELS_DIR, read_label_images, write_label_maps
from worker.vision.export.tracks_io import person_arrays, write_tracks
from worker.vision.render.colorize import person_palette

RESULT_GLB = "result.glb"
QUALITY_FILE = "quality.json"
FRAMES_DIR = "frames"
#: JPEG quality of the footage copied for the viewer (0..100).
FOOTAGE_JPEG_QUALITY = 90


def quality_document(
    tracks: TracksDocument, ground_truth_joints: Mapping[str, np.ndarray] | None = None
) -> dict:
    """Per-frame quality of every person: total limb residual (mm^2, sum over limbs of E_m of
    eq. (5)), whether global optimisation ran, and, with ground truth {pid: (F, J, 3) metres},
    the mean and max joint position error (mm)."""
    persons = {}
    for k, pid in enumerate(sorted(tracks.persons)):
        residual, global_opt = [], []
        for frame in tracks.frames:
            pf = frame.persons.get(pid)
            residual.append(None if pf is None else float(sum(pf.limb_residuals_mm2.values())))
            global_opt.append(bool(pf is not None and pf.global_optimisation))
        entry = {
            "color": "#" + "".join(f"{int(c):02x}" for c in person_palette()[k + 1]),
            "residual_mm2": residual,
            "global_optimisation": global_opt,
        }
        if ground_truth_joints is not None and pid in ground_truth_joints:
            _, joints, _ = person_arrays(tracks, pid)
            err = 1e3 * np.linalg.norm(joints - np.asarray(ground_truth_joints[pid]), axis=-1)
            entry["gt_joint_error_mean_mm"] = err.mean(axis=1).tolist()
            entry["gt_joint_error_max_mm"] = err.max(axis=1).tolist()
        persons[pid] = entry
    return {
        "frames": [f.frame for f in tracks.frames],
        "indices": [f.index for f in tracks.frames],
        "persons": persons,
    }


def copy_footage(bundle: Bundle, results_dir: str | Path, frame_indices: list[int]) -> int:
    """Write frames ``frame_indices`` of every camera of ``bundle`` as JPEG into
    results_dir/frames/<cam>/<frame>.jpg; returns the number of images written.

    Read through the Bundle, so frames uploaded as PNG, JPEG or video all reach the viewer,
    cropped to the calibrated size when the bundle was loaded with ``size_mismatch="crop"``.
    """
    n = 0
    for cam in bundle.cameras:
        out = Path(results_dir) / FRAMES_DIR / cam
        out.mkdir(parents=True, exist_ok=True)
        for i in frame_indices:
            bgr = cv2.cvtColor(bundle.image(cam, i), cv2.COLOR_RGB2BGR)
            path = out / f"{bundle.frames[i]}.jpg"
            if not cv2.imwrite(str(path), bgr, [cv2.IMWRITE_JPEG_QUALITY, FOOTAGE_JPEG_QUALITY]):
                raise OSError(f"cannot write {path}")
            n += 1
    return n


def export_results(
    job_results_dir: str | Path,
    tracks: TracksDocument,
    surfaces: dict[str, np.ndarray],
    templates: dict[str, BodyTemplate],
    calibration: Calibration,
    label_maps: Mapping[str, Mapping[str, np.ndarray]] | None = None,
    *,
    bundle: Bundle | None = None,
    ground_truth_joints: Mapping[str, np.ndarray] | None = None,
) -> list[str]:
    """Write all results (module docstring) into ``job_results_dir``; returns the names
    written, relative to it, main files first.

    surfaces: {pid: (F, V, 3)} metres world; templates: {pid: BodyTemplate}; label_maps:
    {camera: {frame id: (H, W) uint8 person map}} (None: those under labels/, if any);
    bundle: the sequence, whose footage of the tracked frames is copied for the viewer; ground_truth_joints: {pid: (F, J, 3)} metres, for quality.json.
    """
    out = Path(job_results_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = [write_tracks(out, tracks, surfaces).name]
    if tracks.surfaces:
        names.append(tracks.surfaces)
    names.append(write_result_glb(out / RESULT_GLB, tracks, surfaces, templates).name)
    for pid in sorted(tracks.persons):
        names.append(write_person_bvh(out / f"person_{pid}.bvh", tracks, pid, templates[pid]).name)
    names.append(write_calibration_json(calibration, out / "calibration.json").name)
    (out / QUALITY_FILE).write_text(
        json.dumps(quality_document(tracks, ground_truth_joints), indent=1) + "\n",
        encoding="utf-8",
    )
    names.append(QUALITY_FILE)
    if label_maps is None and (out / LABELS_DIR).is_dir():
        label_maps = read_label_images(out / LABELS_DIR)
    if label_maps is not None:
        names += [p.relative_to(out).as_posix() for p in write_label_maps(out, label_maps)]
    if bundle is not None:
        copy_footage(bundle, out, [f.index for f in tracks.frames])
    return names
