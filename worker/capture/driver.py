"""The capture driver: a bundle tracked frame by frame, checkpointed and resumable.

One driver for ``troupe track`` (``track_bundle``) and the queue's job (``run_capture``, the
pipeline seam of ``worker.capture.pipelines``). ``capture`` runs:

1. the persons: the bundle's templates, given template files, or persons found, sized and
   posed in frame 0 (``persons: auto`` or a count; ``worker.vision.initialisation``), once:
   a resumed run reuses the templates found before;
2. per frame, ``SequenceTracker.process`` (segmentation, then Algorithm 1 per person), then a
   checkpoint written atomically: the tracker's state under ``arrays/`` first, then the JSON
   file that marks the frame finished (``worker.jobs.checkpoints``); progress after every
   frame, and a stop between frames when asked;
3. at the end, the results assembled from the checkpoints (so a run resumed at frame k equals
   an uninterrupted one): ``tracks.json``, ``surfaces.npz``, the raw person maps
   ``labels/<cam>/<frame>.png`` (0 background, k person k) and, for a job, the viewer's
   files (``worker.vision.export.results``).
"""

from __future__ import annotations

import io
import json
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from api.jobs import AUTO_PERSON
from api.progress import FrameProgress, PersonProgress
from api.tracks import FrameTracks, TracksDocument
from worker.jobs.checkpoints import load_checkpoint, save_checkpoint
from worker.jobs.job_warnings import add_job_warnings
from worker.vision.bundle import Bundle, load_bundle
from worker.vision.calibration import read_calibration
from worker.vision.export.label_maps import LABELS_DIR, write_raw_label_maps
from worker.vision.export.results import export_results
from worker.vision.export.tracks_io import write_tracks
from worker.vision.files import write_atomic
from worker.vision.foreground.settings import LearnedMaskSettings
from worker.vision.initialisation.auto import (
    InitialisationError,
    initialisation_warnings,
    initialise_bundle,
)
from worker.vision.initialisation.first_pose import FirstPoseSettings
from worker.vision.segmentation.settings import SegmentationSettings
from worker.vision.tracking.sequence import SequenceTracker, TrackError
from worker.vision.tracking.settings import TrackingSettings
from worker.vision.tracking.tracker import FrameEstimate

PIPELINE_NAME = "capture"
ARRAYS_DIR = "arrays"
"""Folder of the checkpoint folder that holds the tracker's state after each frame."""
STATE_KEY = "state"
SURFACE_KEY = "surface"
LABELS_KEY = "labels"
"""Keys of a frame's checkpoint arrays: the tracker's state, each person's surface, the person
maps."""
INITIALISATION_DIR = "initialisation"
"""Folder (of the job, or of ``troupe track``'s output) that holds the templates found in frame
0, posed there, and their record."""

__all__ = [
    "CaptureError",
    "CaptureResult",
    "PersonsRequest",
    "TrackError",
    "TrackProgress",
    "capture",
    "run_capture",
    "track_bundle",
]


class CaptureError(ValueError):
    """The job cannot run as asked (e.g. no person found for ``persons: auto``)."""


@dataclass
class TrackProgress:
    """Reported after every frame: frame index, number of frames, seconds of that frame, and
    every person's estimate."""

    frame: int
    n_frames: int
    seconds: float
    persons: dict[str, FrameEstimate]


@dataclass
class CaptureResult:
    """What ``capture`` wrote: the tracks and the file names under the results folder, main
    files first."""

    tracks: TracksDocument
    files: list[str]


@dataclass
class PersonsRequest:
    """Who is tracked.

    initialise: None (templates only), "auto" (counted) or a count N: persons found in frame 0.
    templates: template files by person id, used instead of (or, with ``initialise`` a count,
    beside) the bundle's templates/. only: the ids to track (None: all).
    """

    initialise: str | int | None = None
    templates: dict[str, Path] = field(default_factory=dict)
    only: list[str] | None = None

    @classmethod
    def from_job(cls, persons: list[str] | str | int | None) -> PersonsRequest:
        """A job's ``persons``: None (the bundle's templates/), "auto", a count, or a list of
        template paths and/or "auto" entries (N entries: N persons, templates for the
        non-"auto" ones; ["auto"]: one person, not counted)."""
        if persons is None or isinstance(persons, str | int):
            initialise = None if persons is None or persons == "" else persons
            return cls(initialise=initialise)
        paths = {Path(p).stem: Path(p) for p in persons if p != AUTO_PERSON}
        if len(paths) == len(persons):
            return cls(templates=paths)
        return cls(initialise=len(persons), templates=paths)

    @classmethod
    def from_cli(cls, persons: Sequence[str] | None) -> PersonsRequest:
        """``troupe track --persons``: None (every template), ids to track, or one entry "auto"
        or a number N (found in frame 0)."""
        if persons and len(persons) == 1 and (persons[0] == "auto" or persons[0].isdigit()):
            return cls(initialise="auto" if persons[0] == "auto" else int(persons[0]))
        return cls(only=list(persons) if persons else None)


def _save_arrays(path: Path, arrays: dict[str, np.ndarray]) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]  # numpy stub: kwargs as bool
    write_atomic(path, buf.getvalue())


def _load_arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def _frame_arrays(seq: SequenceTracker, estimates: dict[str, FrameEstimate]) -> dict:
    """What a frame's checkpoint holds: the tracker's state (``state/...``, opaque here and
    handed back on resume) and the frame's outputs: every person's surface (refined when
    refinement ran, (V, 3) float32 m) and the person maps (C, H, W) uint8."""
    arrays = {f"{STATE_KEY}/{k}": v for k, v in seq.checkpoint().items()}
    for pid, est in estimates.items():
        arrays[f"{SURFACE_KEY}/{pid}"] = est.vertices.astype(np.float32)
    arrays[LABELS_KEY] = np.stack(list(seq.label_maps().values()))
    return arrays


def _tracker_state(saved: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The tracker's part of a frame's checkpoint arrays (``_frame_arrays``)."""
    prefix = f"{STATE_KEY}/"
    return {k[len(prefix) :]: v for k, v in saved.items() if k.startswith(prefix)}


def choose_templates(
    bundle: Bundle,
    request: PersonsRequest,
    work_dir: Path,
    *,
    initialisation: FirstPoseSettings | None = None,
    seed: int = 0,
    size_mismatch: str = "error",
    learned: LearnedMaskSettings | None = None,
) -> None:
    """Set ``bundle.templates`` as ``request`` asks (step 1 of the module docstring). Persons
    found in frame 0 go to ``work_dir/initialisation`` (a rerun reuses them). learned: how the
    persons' learned masks enter frame 0's foreground (the tracking settings'
    ``silhouettes.learned``; None: the defaults)."""
    if request.initialise is None:
        if request.templates:
            bundle.templates = dict(request.templates)
        return
    bundle.templates = dict(request.templates) | initialise_bundle(
        bundle.root,
        persons=request.initialise,
        out_dir=work_dir / INITIALISATION_DIR,
        calibration=bundle.calibration,
        fixed=dict(request.templates) or None,
        settings=initialisation or FirstPoseSettings(),
        seed=seed,
        size_mismatch=size_mismatch,
        learned=learned,
    )


def capture(
    bundle: Bundle,
    results_dir: Path,
    checkpoint_dir: Path,
    *,
    settings: TrackingSettings,
    segmentation: SegmentationSettings | None = None,
    only: Sequence[str] | None = None,
    frames: int | None = None,
    start_frame: int = 0,
    on_frame: Callable[[TrackProgress], None] | None = None,
    should_stop: Callable[[], bool] = lambda: False,
    viewer_files: bool = False,
) -> CaptureResult | None:
    """Track frames ``start_frame..n-1`` of ``bundle`` (steps 2 and 3 of the module docstring).

    results_dir: where the results go. checkpoint_dir: the per-frame checkpoints (a run with
    ``start_frame`` k > 0 resumes from frame k - 1's). only: the persons to track (None: all
    templates). frames: track only the first N frames. viewer_files: also write result.glb,
    the BVH files, colourised label maps, footage and quality.json.
    Returns what it wrote, or None when ``should_stop`` stopped it before the last frame.
    """
    seq = SequenceTracker(bundle, only, settings, segmentation)
    n = bundle.n_frames if frames is None else min(frames, bundle.n_frames)
    arrays_dir = checkpoint_dir / ARRAYS_DIR
    try:  # worker processes (settings.processes > 1) end with the frames
        if start_frame > 0:
            saved = _load_arrays(arrays_dir / f"{start_frame - 1:06d}.npz")
            seq.resume(start_frame - 1, _tracker_state(saved))
        for i in range(start_frame, n):
            if should_stop():
                return None
            t0 = time.perf_counter()
            frame, estimates = seq.process(i)
            _save_arrays(arrays_dir / f"{i:06d}.npz", _frame_arrays(seq, estimates))
            save_checkpoint(checkpoint_dir, i, {"frame": frame.model_dump(mode="json")})
            if on_frame is not None:
                on_frame(TrackProgress(i, n, time.perf_counter() - t0, estimates))
    finally:
        seq.close()
    return _assemble(seq, checkpoint_dir, results_dir, n, viewer_files)


def _assemble(
    seq: SequenceTracker, checkpoint_dir: Path, results_dir: Path, n: int, viewer_files: bool
) -> CaptureResult:
    """The results of frames 0..n-1 from their checkpoints (step 3 of the module docstring)."""
    frames = [
        FrameTracks.model_validate(load_checkpoint(checkpoint_dir, i)["frame"]) for i in range(n)
    ]
    surfaces = {pid: np.zeros((n, t.n_vertices, 3), np.float32) for pid, t in seq.templates.items()}
    for i in range(n):
        saved = _load_arrays(checkpoint_dir / ARRAYS_DIR / f"{i:06d}.npz")
        for pid in surfaces:
            surfaces[pid][i] = saved[f"{SURFACE_KEY}/{pid}"]
        labels = dict(zip(seq.names, saved[LABELS_KEY], strict=True))
        write_raw_label_maps(results_dir, seq.bundle.frames[i], labels)
    doc = seq.document(frames)
    if viewer_files:
        files = export_results(
            results_dir,
            doc,
            surfaces,
            seq.templates,
            seq.bundle.calibration,
            bundle=seq.bundle,
            ground_truth_joints=_ground_truth_joints(seq, n),
        )
    else:
        files = [write_tracks(results_dir, doc, surfaces).name, doc.surfaces or "surfaces.npz"]
    return CaptureResult(doc, files)


def _ground_truth_joints(seq: SequenceTracker, n: int) -> dict | None:
    """Ground-truth joint positions {pid: (F, J, 3)} of a synthetic bundle, in the templates'
    joint order, for the viewer's error plot; None for real footage."""
    path = Path(seq.bundle.root) / "ground_truth" / "joints.json"
    if not path.is_file():
        return None
    gt = json.loads(path.read_text())["persons"]
    out = {}
    for pid, template in seq.templates.items():
        if pid not in gt or set(template.skeleton.names) - set(gt[pid]["joint_names"]):
            return None
        order = [gt[pid]["joint_names"].index(name) for name in template.skeleton.names]
        out[pid] = np.asarray(gt[pid]["positions"], dtype=np.float64)[:n][:, order]
    return out


def track_bundle(
    bundle_path: str | Path,
    out: str | Path,
    *,
    persons: Sequence[str] | None = None,
    settings: TrackingSettings | None = None,
    frames: int | None = None,
    on_frame: Callable[[TrackProgress], None] | None = None,
    segmentation: SegmentationSettings | None = None,
    templates: dict[str, Path] | None = None,
    size_mismatch: str = "error",
    checkpoint_dir: Path | None = None,
) -> TracksDocument:
    """``troupe track``: track a bundle in-process into ``out`` (tracks.json, surfaces.npz,
    labels/<cam>/<frame>.png; persons found in frame 0 under ``out/initialisation``).

    persons: as ``troupe track --persons`` (``PersonsRequest.from_cli``). templates: person ->
    template file, instead of the bundle's templates/. size_mismatch: ``load_bundle``'s
    ("crop": frames a few pixels larger than calibrated are cropped). checkpoint_dir: keep the
    per-frame checkpoints there (None: a temporary folder, removed at the end).
    Raises TrackError, InitialisationError or BundleError (worker.vision.bundle).
    """
    out = Path(out)
    settings = settings or TrackingSettings()
    request = PersonsRequest.from_cli(persons)
    if templates:
        request.templates = dict(templates)
    bundle = load_bundle(bundle_path, size_mismatch=size_mismatch)
    choose_templates(
        bundle,
        request,
        out,
        seed=settings.seed,
        size_mismatch=size_mismatch,
        learned=settings.silhouettes.learned,
    )
    with tempfile.TemporaryDirectory(prefix="troupe-track-") as tmp:
        result = capture(
            bundle,
            out,
            checkpoint_dir if checkpoint_dir is not None else Path(tmp),
            settings=settings,
            segmentation=segmentation,
            only=request.only,
            frames=frames,
            on_frame=on_frame,
        )
    assert result is not None  # nothing asked it to stop
    return result.tracks


def run_capture(
    job_dir: Path,
    bundle_dir: Path,
    *,
    persons: list[str] | str | int | None,
    options: dict,
    start_frame: int,
    checkpoint_dir: Path,
    on_frame: Callable[[FrameProgress], None],
    should_stop: Callable[[], bool],
    size_mismatch: str = "error",
) -> dict:
    """The queue job: track the sequence into ``job_dir/results`` (the pipeline seam).

    persons: the job's (``PersonsRequest.from_job``; persons found in frame 0 are initialised
    once, progress stage "initialising", their warnings join the job's).
    options: job options; ``options["tracking"]`` overrides TrackingSettings fields and
    ``options["initialisation"]`` FirstPoseSettings fields.
    size_mismatch: the sequence's ``load_bundle`` option.
    Returns result names under ``job_dir/results``, or {} when stopped early.
    """
    job_dir, checkpoint_dir = Path(job_dir), Path(checkpoint_dir)
    settings = TrackingSettings.model_validate(options.get("tracking") or {})
    request = PersonsRequest.from_job(persons)
    cal_path = job_dir / "calibration.json"
    calibration = read_calibration(cal_path) if cal_path.is_file() else None
    bundle = load_bundle(bundle_dir, calibration, check_images="none", size_mismatch=size_mismatch)
    if request.initialise is not None:
        on_frame(FrameProgress(stage="initialising", frame=0, n_frames=bundle.n_frames))
    try:
        choose_templates(
            bundle,
            request,
            job_dir,
            initialisation=FirstPoseSettings.model_validate(options.get("initialisation") or {}),
            seed=settings.seed,
            size_mismatch=size_mismatch,
            learned=settings.silhouettes.learned,
        )
    except InitialisationError as exc:
        raise CaptureError(str(exc)) from exc
    if request.initialise is not None:
        add_job_warnings(job_dir, initialisation_warnings(job_dir / INITIALISATION_DIR))

    def progress(p: TrackProgress) -> None:
        on_frame(
            FrameProgress(
                stage="tracking",
                frame=p.frame + 1,
                n_frames=p.n_frames,
                persons=[
                    PersonProgress(
                        person=pid,
                        state="global_optimisation" if est.global_ran else "tracked",
                    )
                    for pid, est in p.persons.items()
                ],
            )
        )

    result = capture(
        bundle,
        job_dir / "results",
        checkpoint_dir,
        settings=settings,
        start_frame=start_frame,
        on_frame=progress,
        should_stop=should_stop,
        viewer_files=True,
    )
    if result is None:
        return {}
    return {"tracks": "tracks.json", "surfaces": "surfaces.npz", "labels": LABELS_DIR} | {
        name: name for name in result.files if "/" not in name
    }
