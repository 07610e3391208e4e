"""Synthetic bundles named by their options and seed, and measured tracking runs on them.

A bundle is synthesised once into the work folder under its name (the same options give the
same bytes, so a cached bundle is the bundle). A tracking run drives
``worker.tracking.run.SequenceTracker`` frame by frame, as the service pipeline does, and
records per frame: wall seconds, each person's stage seconds (``FrameEstimate.stage_seconds``)
and, with several persons, the label maps the persons were tracked on (from the tracker's
checkpoint), which are scored against the ground truth (paper Sec. 6.2.2). Frame 0 is the
given pose and is left out of every timing.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from worker.bundle import load_bundle
from worker.segmentation.evaluate import accuracy_report
from worker.segmentation.settings import SegmentationSettings
from worker.synth.bundle_writer import SynthOptions, synthesize
from worker.tracking.evaluate import evaluate
from worker.tracking.run import SequenceTracker, write_tracks
from worker.tracking.settings import TrackingSettings

#: Stage name of the per-frame time outside the persons' Algorithm 1 (with several persons
#: mostly the multi-person segmentation of Sec. 5; also reading the images).
SEGMENTATION_STAGE = "segmentation+io"


@dataclass(frozen=True)
class BundleSpec:
    """A synthetic bundle: ``troupe synth`` options; ``name`` says them all, seed included."""

    persons: int = 1
    cameras: int = 4
    width: int = 500
    height: int = 500
    frames: int = 4
    motion: str = "walk"
    seed: int = 0
    wobble_m: float = 0.0

    @property
    def name(self) -> str:
        wobble = f"_w{self.wobble_m:g}" if self.wobble_m else ""
        return (
            f"{self.motion}_p{self.persons}_c{self.cameras}_{self.width}x{self.height}"
            f"_f{self.frames}_s{self.seed}{wobble}"
        )

    @property
    def pixels(self) -> int:
        return self.width * self.height

    def describe(self) -> str:
        return (
            f"{self.motion}, {self.persons} person{'s' if self.persons > 1 else ''}, "
            f"{self.cameras} cameras, {self.width}x{self.height}, {self.frames} frames, "
            f"seed {self.seed}" + (f", wobble {self.wobble_m:g} m" if self.wobble_m else "")
        )

    def options(self) -> SynthOptions:
        return SynthOptions(
            persons=self.persons,
            cameras=self.cameras,
            frames=self.frames,
            width=self.width,
            height=self.height,
            motion=self.motion,
            seed=self.seed,
            wobble_m=self.wobble_m,
        )


def ensure_bundle(work: Path, spec: BundleSpec) -> tuple[Path, float]:
    """The bundle of ``spec`` under ``work`` (synthesised if missing); (path, synth seconds)."""
    root = work / "bundles" / spec.name
    if (root / "synth.json").is_file():
        return root, 0.0
    t0 = time.perf_counter()
    synthesize(root, spec.options())
    return root, time.perf_counter() - t0


@dataclass
class TrackRun:
    """One measured tracking run (frames 1.. timed).

    frame_s: (F-1,) wall seconds per frame; stage_s: stage -> (F-1,) seconds summed over the
    persons (plus SEGMENTATION_STAGE); joint_error_mm: mean over persons, frames 1.., joints;
    label_accuracy: pooled over cameras and frames 1.. (None with one person);
    per_person_mm: person -> mean joint error.
    """

    bundle: str
    label: str
    frame_s: list[float]
    stage_s: dict[str, list[float]]
    joint_error_mm: float
    joint_error_p95_mm: float
    lost_frames: int
    per_person_mm: dict[str, float]
    label_accuracy: float | None = None
    global_share: float = 0.0
    wall_s: float = 0.0
    extra: dict = field(default_factory=dict)

    @property
    def median_s(self) -> float:
        return float(np.median(self.frame_s)) if self.frame_s else float("nan")

    @property
    def mean_s(self) -> float:
        return float(np.mean(self.frame_s)) if self.frame_s else float("nan")

    def to_dict(self) -> dict:
        return asdict(self) | {"median_s": self.median_s, "mean_s": self.mean_s}


def _labels_from_checkpoint(arrays: dict[str, np.ndarray], ids: list[str]) -> np.ndarray:
    """(C, H, W) uint8 label maps (k = k-th person of ``ids``) from SequenceTracker.checkpoint."""
    labels = None
    for k, pid in enumerate(ids):
        width = int(arrays[f"{pid}/silhouette_width"])
        sil = np.unpackbits(arrays[f"{pid}/silhouettes"], axis=-1)[..., :width].astype(bool)
        if labels is None:
            labels = np.zeros(sil.shape, np.uint8)
        labels[sil & (labels == 0)] = k + 1
    return labels


def _joint_errors(bundle: Path, tracks: Path) -> dict:
    """Joint errors of frames 1.. (frame 0 is the given pose): mean, p95, lost, per person."""
    report = evaluate(bundle, tracks, plots=False)
    per_person = {}
    errors = []
    for pid, entry in report["persons"].items():
        per_frame = np.asarray(entry["per_frame_mm"], dtype=np.float64)[1:]
        per_person[pid] = float(per_frame.mean()) if per_frame.size else 0.0
        errors.append(per_frame)
    frames = np.concatenate(errors) if errors else np.zeros(0)
    lost = {int(i) for i in report["lost_frames"] if int(i) > 0}
    return {
        "mean": float(frames.mean()) if frames.size else 0.0,
        "p95": float(np.percentile(frames, 95)) if frames.size else 0.0,
        "lost": len(lost),
        "per_person": per_person,
    }


def track_run(
    bundle: Path,
    out: Path,
    label: str,
    *,
    settings: TrackingSettings | None = None,
    segmentation: SegmentationSettings | None = None,
    persons: list[str] | None = None,
) -> TrackRun:
    """Track ``bundle`` (every frame) into ``out``; its measurements (see TrackRun)."""
    t_start = time.perf_counter()
    seq = SequenceTracker(load_bundle(bundle), persons, settings, segmentation)
    n = seq.bundle.n_frames
    surfaces = {pid: np.zeros((n, t.n_vertices, 3), np.float32) for pid, t in seq.templates.items()}
    doc_frames, frame_s, global_ran = [], [], []
    stage_s: dict[str, list[float]] = {}
    preds: dict[str, list[np.ndarray]] = {}
    gts: dict[str, list[np.ndarray]] = {}
    fgs: dict[str, list[np.ndarray]] = {}
    for i in range(n):
        t0 = time.perf_counter()
        frame, estimates = seq.process(i)
        dt = time.perf_counter() - t0
        for pid, est in estimates.items():
            surfaces[pid][i] = est.vertices
        doc_frames.append(frame)
        if i == 0:
            continue
        frame_s.append(dt)
        sums: dict[str, float] = {}
        for est in estimates.values():
            global_ran.append(est.global_ran)
            for stage, s in est.stage_seconds.items():
                sums[stage] = sums.get(stage, 0.0) + s
        sums[SEGMENTATION_STAGE] = max(dt - sum(e.seconds for e in estimates.values()), 0.0)
        for stage, s in sums.items():
            stage_s.setdefault(stage, [0.0] * (len(frame_s) - 1)).append(s)
        if len(seq.ids) > 1:
            labels = _labels_from_checkpoint(seq.checkpoint(), seq.ids)
            for c, cam in enumerate(seq.names):
                gt = seq.bundle.ground_truth_labels(cam, i)
                mask = seq.bundle.mask(cam, i)
                scored = gt > 0 if mask is None else (mask > 0) & (gt > 0)
                preds.setdefault(cam, []).append(labels[c])
                gts.setdefault(cam, []).append(gt)
                fgs.setdefault(cam, []).append(scored)
    write_tracks(out, seq.document(doc_frames), surfaces)
    errors = _joint_errors(bundle, out)
    accuracy = None
    if preds:
        accuracy = accuracy_report(
            {k: np.stack(v) for k, v in preds.items()},
            {k: np.stack(v) for k, v in gts.items()},
            {k: np.stack(v) for k, v in fgs.items()},
        ).overall
    return TrackRun(
        bundle=bundle.name,
        label=label,
        frame_s=frame_s,
        stage_s=stage_s,
        joint_error_mm=errors["mean"],
        joint_error_p95_mm=errors["p95"],
        lost_frames=errors["lost"],
        per_person_mm=errors["per_person"],
        label_accuracy=accuracy,
        global_share=float(np.mean(global_ran)) if global_ran else 0.0,
        wall_s=time.perf_counter() - t_start,
    )
