"""Synthetic bundles named by their options and seed, and measured tracking runs on them.

A bundle is synthesised once into the work folder under its name (the same options give the
same bytes, so a cached bundle is the bundle). A tracking run is
``worker.capture.driver.track_bundle`` with a progress callback that records per frame: wall
seconds and each person's stage seconds (``FrameEstimate.stage_seconds``); with several
persons the person maps it writes (``out/labels``, the label maps the persons were tracked on)
are scored against the ground truth (paper Sec. 6.2.2). Frame 0 is the
given pose and is left out of every timing.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from worker.capture.driver import TrackProgress, track_bundle
from worker.vision.bundle import load_bundle
from worker.vision.export.label_maps import LABELS_DIR, read_label_images
from worker.vision.segmentation.evaluate import accuracy_report
from worker.vision.segmentation.settings import SegmentationSettings
from worker.vision.synth.bundle_writer import SynthOptions, synthesize
from worker.vision.tracking.evaluate import evaluate
from worker.vision.tracking.settings import TrackingSettings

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


def ensure_bundle(
    work: Path,
    spec: BundleSpec,
    *,
    name: str | None = None,
    options: SynthOptions | None = None,
    drop_masks: bool = False,
) -> tuple[Path, float]:
    """The bundle of ``spec`` under ``work`` (synthesised if missing); (path, synth seconds).

    name: its folder under ``work/bundles`` (default ``spec.name``); options: the synthesis
    options (default ``spec.options()``); drop_masks: remove ``masks/``, so that the tracker
    subtracts the background.
    """
    root = work / "bundles" / (name or spec.name)
    if (root / "synth.json").is_file():
        return root, 0.0
    t0 = time.perf_counter()
    # Written beside and renamed when whole, so that a tracker waiting for it (another
    # process) never sees half a bundle, or the masks before they are removed.
    partial = root.with_name(root.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    synthesize(partial, options or spec.options())
    if drop_masks:
        shutil.rmtree(partial / "masks")
    partial.rename(root)
    return root, time.perf_counter() - t0


@dataclass
class TrackRun:
    """One measured tracking run (frames 1.. timed).

    frame_s: (F-1,) wall seconds per frame; frame_cpu_s: (F-1,) CPU seconds of this process
    and its worker processes (all threads, user + system) per frame, which a busy machine
    inflates less; stage_s:
    stage -> (F-1,) seconds summed over the persons (plus SEGMENTATION_STAGE); joint_error_mm:
    mean over persons, frames 1.., joints;
    joint_error_p95_mm: 95th percentile of the per-person, per-frame mean joint errors;
    label_accuracy: pooled over cameras and frames 1.. (None with one person);
    per_person_mm: person -> mean joint error; identity_swaps: swapped views as ``troupe eval``
    counts them, and worst_camera its worst view ({"camera", "accuracy"}), both None without
    label maps.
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
    frame_cpu_s: list[float] = field(default_factory=list)
    identity_swaps: int | None = None
    worst_camera: dict | None = None

    @property
    def median_s(self) -> float:
        return float(np.median(self.frame_s)) if self.frame_s else float("nan")

    @property
    def median_cpu_s(self) -> float:
        return float(np.median(self.frame_cpu_s)) if self.frame_cpu_s else float("nan")

    @property
    def mean_s(self) -> float:
        return float(np.mean(self.frame_s)) if self.frame_s else float("nan")

    def to_dict(self) -> dict:
        return asdict(self) | {
            "median_s": self.median_s,
            "mean_s": self.mean_s,
            "median_cpu_s": self.median_cpu_s,
        }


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
    swaps = report.get("identity_swaps")
    labels = report.get("label_accuracy")
    return {
        "mean": float(frames.mean()) if frames.size else 0.0,
        "p95": float(np.percentile(frames, 95)) if frames.size else 0.0,
        "lost": len(lost),
        "per_person": per_person,
        "swaps": None if swaps is None else int(swaps["count"]),
        "worst_camera": None if labels is None else labels.get("worst_camera"),
    }


def _label_accuracy(bundle: Path, out: Path) -> float | None:
    """Labelling accuracy (paper Sec. 6.2.2) of the person maps ``track_bundle`` wrote under
    ``out/labels``, frames 1.. pooled over the cameras: the scored pixels are the mask's
    foreground that has a true person (None when no maps were written)."""
    if not (out / LABELS_DIR).is_dir():
        return None
    maps = read_label_images(out / LABELS_DIR)
    b = load_bundle(bundle)
    preds: dict[str, list[np.ndarray]] = {}
    gts: dict[str, list[np.ndarray]] = {}
    fgs: dict[str, list[np.ndarray]] = {}
    for cam, frames in maps.items():
        for i, frame in enumerate(b.frames):
            if i == 0 or frame not in frames:
                continue
            gt = b.ground_truth_labels(cam, i)
            mask = b.mask(cam, i)
            preds.setdefault(cam, []).append(frames[frame])
            gts.setdefault(cam, []).append(gt)
            fgs.setdefault(cam, []).append(gt > 0 if mask is None else mask & (gt > 0))
    if not preds:
        return None
    stack = lambda d: {k: np.stack(v) for k, v in d.items()}  # noqa: E731
    return accuracy_report(stack(preds), stack(gts), stack(fgs)).overall


def tree_cpu_s() -> float:
    """CPU seconds (user + system, all threads) of this process and of all its descendants
    so far: the live ones' own (the person and view workers of ``tracking.processes``) and
    the ended ones', which their reapers hold as children's time (one place at a time)."""
    import psutil

    me = psutil.Process()
    total = 0.0
    for proc in [me, *me.children(recursive=True)]:
        try:
            t = proc.cpu_times()
        except psutil.Error:  # ended in between
            continue
        total += t.user + t.system + t.children_user + t.children_system
    return total


def track_run(
    bundle: Path,
    out: Path,
    label: str,
    *,
    settings: TrackingSettings | None = None,
    segmentation: SegmentationSettings | None = None,
    persons: list[str] | None = None,
) -> TrackRun:
    """Track ``bundle`` (every frame) into ``out`` with ``track_bundle``; its measurements
    (see TrackRun)."""
    frame_s: list[float] = []
    frame_cpu_s: list[float] = []
    cpu_last = [tree_cpu_s()]
    global_ran: list[bool] = []
    stage_s: dict[str, list[float]] = {}

    def on_frame(p: TrackProgress) -> None:
        cpu_now = tree_cpu_s()
        cpu_s, cpu_last[0] = cpu_now - cpu_last[0], cpu_now
        if p.frame == 0:
            return
        frame_s.append(p.seconds)
        frame_cpu_s.append(cpu_s)
        sums: dict[str, float] = {}
        for est in p.persons.values():
            global_ran.append(est.global_ran)
            for stage, s in est.stage_seconds.items():
                sums[stage] = sums.get(stage, 0.0) + s
        sums[SEGMENTATION_STAGE] = max(p.seconds - sum(e.seconds for e in p.persons.values()), 0.0)
        for stage, s in sums.items():
            stage_s.setdefault(stage, [0.0] * (len(frame_s) - 1)).append(s)

    t_start = time.perf_counter()
    track_bundle(
        bundle, out, persons=persons, settings=settings, segmentation=segmentation,
        on_frame=on_frame,
    )  # fmt: skip
    wall = time.perf_counter() - t_start
    errors = _joint_errors(bundle, out)
    n_persons = len(persons) if persons else len(errors["per_person"])
    return TrackRun(
        bundle=bundle.name,
        label=label,
        frame_s=frame_s,
        stage_s=stage_s,
        joint_error_mm=errors["mean"],
        joint_error_p95_mm=errors["p95"],
        lost_frames=errors["lost"],
        per_person_mm=errors["per_person"],
        label_accuracy=_label_accuracy(bundle, out) if n_persons > 1 else None,
        global_share=float(np.mean(global_ran)) if global_ran else 0.0,
        wall_s=wall,
        frame_cpu_s=frame_cpu_s,
        identity_swaps=errors["swaps"],
        worst_camera=errors["worst_camera"],
    )
