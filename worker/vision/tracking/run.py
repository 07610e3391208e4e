"""`troupe track`: run the tracker in-process on a bundle and write tracks.json + surfaces.npz.

The bundle's templates are posed at frame 0 (DESIGN.md), so every person starts at Theta = 0.
Silhouettes come from the bundle's masks, else from background subtraction against its plates,
else against the temporal background of the camera's frames (worker.vision.foreground.background, the
same background person finding uses).
With several persons, each person's silhouette is the multi-person segmentation's label map
(worker.vision.segmentation, paper Sec. 5) where that stage is available; until then the foreground is
split by the persons' predicted models (a pixel goes to the nearest projected model).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from api.tracks import FrameTracks, PersonFrame, PersonInfo, TracksDocument
from worker.vision.bundle import Bundle, load_bundle
from worker.vision.export.label_maps import write_raw_label_maps
from worker.vision.npz_io import write_npz
from worker.vision.segmentation.settings import SegmentationSettings
from worker.vision.tracking.person_process import PersonProcesses
from worker.vision.tracking.settings import TrackingSettings
from worker.vision.tracking.tracker import FrameEstimate, PersonTracker

#: Checkpoint key prefix of the segmenter's appearance model (person keys are "<pid>/...").
APPEARANCE_KEY = "_segmentation_appearance"


class TrackError(ValueError):
    """The bundle cannot be tracked as asked (no template, unknown person, no silhouettes)."""


@dataclass
class TrackProgress:
    """Reported after every frame: frame index, number of frames, seconds of that frame."""

    frame: int
    n_frames: int
    seconds: float
    persons: dict[str, FrameEstimate]


def _silhouette(bundle: Bundle, cam: str, i: int, settings: TrackingSettings) -> np.ndarray:
    from worker.vision.foreground.background import background_plate
    from worker.vision.foreground.subtraction import foreground_mask

    mask = bundle.mask(cam, i)
    if mask is not None:
        return mask
    # The plate, or without one the (cached) temporal background: real footage rarely has plates.
    background = background_plate(bundle, cam)
    return foreground_mask(bundle.image(cam, i), background, settings.silhouettes)


class SequenceTracker:
    """All persons of a bundle, frame by frame (Algorithm 2's per-person loop), resumable.

    ``process(i)`` tracks frame i (frame 0 is the templates' pose) and returns the FrameTracks;
    ``checkpoint()`` / ``resume(i, arrays)`` save and restore the state after a frame.
    """

    def __init__(
        self,
        bundle: Bundle,
        persons: Sequence[str] | None = None,
        settings: TrackingSettings | None = None,
        segmentation: SegmentationSettings | None = None,
    ):
        from threadpoolctl import threadpool_limits

        self.settings = settings or TrackingSettings()
        self.bundle = bundle
        if not bundle.templates:
            raise TrackError(f"{bundle.root}: no templates/<person>.glb in the bundle")
        self.ids = sorted(bundle.templates) if not persons else list(persons)
        unknown = [p for p in self.ids if p not in bundle.templates]
        if unknown:
            raise TrackError(
                f"unknown persons {unknown}; the bundle has {sorted(bundle.templates)}"
            )
        self.cameras = list(bundle.calibration.cameras)
        self.names = [c.name for c in self.cameras]
        # One BLAS thread, as in process() and in the person workers: the templates' and the
        # trackers' set-up then rounds the same wherever it runs (processes 1 or more).
        with threadpool_limits(limits=1, user_api="blas"):
            self._set_up(bundle, segmentation)

    def _set_up(self, bundle: Bundle, segmentation: SegmentationSettings | None) -> None:
        from worker.vision.body.gltf_template import load_template

        self.templates = {pid: load_template(bundle.templates[pid], name=pid) for pid in self.ids}
        # Algorithm 2: with several persons and processes > 1, every person's Algorithm 1 runs
        # in a worker process (person_process.py) and the views are segmented in a pool.
        processes = self.settings.worker_processes(len(self.ids))
        parallel = processes > 1
        self._persons: PersonProcesses | None = None
        if parallel:
            self._persons = PersonProcesses(
                {pid: (t, bundle.templates[pid]) for pid, t in self.templates.items()},
                {pid: k + 1 for k, pid in enumerate(self.ids)},
                self.cameras,
                self.settings,
                processes,
            )
            self.trackers = self._persons.trackers
        else:
            self.trackers = {
                pid: PersonTracker(t, self.cameras, self.settings, person_id=k + 1)
                for k, (pid, t) in enumerate(self.templates.items())
            }
        self._silhouettes: dict[str, list[np.ndarray]] = {}
        from worker.vision.segmentation.for_tracking import FrameSegmenter

        try:
            self.segmenter = FrameSegmenter(
                self.cameras,
                segmentation,
                seed=self.settings.seed,
                processes=processes,
            )
        except BaseException:
            self.close()
            raise
        self._previous: tuple[list[np.ndarray], list[np.ndarray]] | None = None

    def close(self) -> None:
        """Stop the worker processes (person trackers, view pool), if any; idempotent. The
        tracker cannot process frames afterwards."""
        if self._persons is not None:
            self._persons.close()
        segmenter = getattr(self, "segmenter", None)
        if segmenter is not None:
            segmenter.close()

    def __enter__(self) -> SequenceTracker:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _each(self, method: str, args_of: Callable[[str], tuple], **kwargs) -> dict:
        """``tracker.<method>(*args_of(pid), **kwargs)`` for every person: one after the other
        in-process, or sent to all worker processes at once and then collected."""
        if self._persons is None:
            return {
                pid: getattr(tr, method)(*args_of(pid), **kwargs)
                for pid, tr in self.trackers.items()
            }
        pending = {
            pid: tr.submit(method, *args_of(pid), **kwargs) for pid, tr in self.trackers.items()
        }
        return {pid: call.result() for pid, call in pending.items()}

    def _person_states(self) -> list:
        """The persons as the segmentation sees them (PersonState, ids 1..K), at their pose of
        the last processed frame."""
        from worker.vision.segmentation.state import PersonState

        return [
            PersonState(
                k + 1, self.templates[pid], self.trackers[pid].theta, self.trackers[pid].vertices
            )
            for k, pid in enumerate(self.ids)
        ]

    def person_silhouettes(
        self, i: int, images: list[np.ndarray] | None = None
    ) -> dict[str, tuple[list[np.ndarray], list]]:
        """Per person: its silhouette and its occluded pixels (other persons) in every view at
        frame i. With several persons the foreground is segmented into them first (paper
        Sec. 5, Algorithm 2) from the persons' state at frame i - 1."""
        fg = [_silhouette(self.bundle, cam, i, self.settings) for cam in self.names]
        if len(self.ids) == 1:
            return {self.ids[0]: (fg, [None] * len(self.names))}
        images = self._images(i) if images is None else images
        persons = self._person_states()
        if self._previous is None:
            labels = self.segmenter.start(images, fg, persons)
        else:
            labels = self.segmenter.segment(i, images, fg, persons, *self._previous)
        self._previous = (images, labels)
        return {
            pid: (
                [lab == k + 1 for lab in labels],
                [(lab > 0) & (lab != k + 1) for lab in labels],
            )
            for k, pid in enumerate(self.ids)
        }

    def _images(self, i: int) -> list[np.ndarray]:
        return [self.bundle.image(cam, i) for cam in self.names]

    def process(self, i: int) -> tuple[FrameTracks, dict[str, FrameEstimate]]:
        """Track frame i (after frame i - 1, or after a resume at i - 1)."""
        from threadpoolctl import threadpool_limits

        # Many small products: BLAS threads fight Open3D's for the cores (measured 10-100x).
        with threadpool_limits(limits=1, user_api="blas"):
            return self._process(i)

    def _set_others(self) -> None:
        from worker.vision.render import RenderMesh

        for pid, tr in self.trackers.items():
            tr.others = [
                RenderMesh(
                    o.vertices,
                    o.template.faces,
                    o.person_id,
                    o.template.face_parts.astype(np.int16),
                )
                for q, o in self.trackers.items()
                if q != pid
            ]

    def _process(self, i: int) -> tuple[FrameTracks, dict[str, FrameEstimate]]:
        images = self._images(i)
        self._set_others()
        sils = self.person_silhouettes(i, images)
        estimates: dict[str, FrameEstimate] = {}
        if i == 0:
            self._each("start", lambda pid: (images, sils[pid][0]))
            for pid, tr in self.trackers.items():
                estimates[pid] = FrameEstimate(
                    theta=tr.theta.copy(),
                    vertices=tr.vertices.copy(),
                    joints=tr.template.skeleton.joint_positions(tr.theta),
                    limb_energies_mm2=np.full(tr.template.skeleton.n_joints, np.nan),
                )
        else:
            estimates = self._each("step", lambda pid: (images, *sils[pid]), remember=False)
        for pid in self.trackers:
            self._silhouettes[pid] = sils[pid][0]
        if i > 0:  # what frame i shows, with every person at frame i (as a resume sees it)
            self._set_others()
            self._each("remember_pending", lambda pid: ())
        return FrameTracks(
            index=i,
            frame=self.bundle.frames[i],
            persons={pid: self._person_frame(pid, est) for pid, est in estimates.items()},
        ), estimates

    def _person_frame(self, pid: str, est: FrameEstimate) -> PersonFrame:
        names = self.templates[pid].skeleton.names
        return PersonFrame(
            theta=[float(x) for x in est.theta],
            joints={n: [float(v) for v in est.joints[j]] for j, n in enumerate(names)},
            limb_residuals_mm2={
                n: float(est.limb_energies_mm2[j])
                for j, n in enumerate(names)
                if np.isfinite(est.limb_energies_mm2[j])
            },
            global_optimisation=est.global_ran,
            global_dofs=est.global_dofs,
            refinement_residual_px=est.refinement_residual_px,
            seconds=est.seconds,
        )

    def label_maps(self) -> dict[str, np.ndarray]:
        """The last processed frame's person maps {camera: (H, W) uint8}, 0 background, k + 1
        person k (of ``self.ids``), composed from the persons' silhouettes (first wins)."""
        out = {}
        for c, cam in enumerate(self.names):
            lab = np.zeros(self._silhouettes[self.ids[0]][c].shape, np.uint8)
            for k, pid in enumerate(self.ids):
                lab[self._silhouettes[pid][c] & (lab == 0)] = k + 1
            out[cam] = lab
        return out

    def checkpoint(self) -> dict[str, np.ndarray]:
        """State after the last processed frame: arrays keyed ``<pid>/<name>``."""
        out = {}
        states = self._each("state_arrays", lambda pid: ())
        for pid in self.trackers:
            for name, arr in states[pid].items():
                out[f"{pid}/{name}"] = arr
            sil = np.stack(self._silhouettes[pid])
            out[f"{pid}/silhouettes"] = np.packbits(sil, axis=-1)
            out[f"{pid}/silhouette_width"] = np.array(sil.shape[-1])
        if len(self.ids) > 1:  # the segmenter's last appearance model (warm start of its EM)
            for name, arr in self.segmenter.appearance_arrays().items():
                out[f"{APPEARANCE_KEY}/{name}"] = arr
        return out

    def resume(self, i: int, arrays: dict[str, np.ndarray]) -> None:
        """Continue after frame i from ``checkpoint()``'s arrays."""
        images = self._images(i)
        for pid, tr in self.trackers.items():  # everyone's surface first: others' renders
            tr.vertices = np.asarray(arrays[f"{pid}/vertices"], dtype=np.float64)
        states = {}
        for pid in self.trackers:
            width = int(arrays[f"{pid}/silhouette_width"])
            sils = np.unpackbits(arrays[f"{pid}/silhouettes"], axis=-1)[..., :width].astype(bool)
            states[pid] = {
                k.split("/", 1)[1]: v for k, v in arrays.items() if k.startswith(f"{pid}/")
            }
            self._silhouettes[pid] = list(sils)
        self._set_others()
        self._each("load_state", lambda pid: (states[pid], images, self._silhouettes[pid]))
        if len(self.ids) > 1:
            self._resume_segmentation(i, images)
            prefix = f"{APPEARANCE_KEY}/"
            self.segmenter.load_appearance_arrays(
                {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)},
                self._person_states(),
            )

    def _resume_segmentation(self, i: int, images: list[np.ndarray]) -> None:
        """The segmenter's memory after frame i: frame 0's labelled views (from the templates,
        as at the start) and frame i's images and labels (from the checkpointed silhouettes)."""
        from worker.vision.segmentation.state import PersonState

        persons0 = [
            PersonState(
                k + 1,
                t,
                t.skeleton.zero_pose(),
                t.pose(t.skeleton.zero_pose(), method=self.settings.skinning),
            )
            for k, t in enumerate(self.templates[pid] for pid in self.ids)
        ]
        fg0 = [_silhouette(self.bundle, cam, 0, self.settings) for cam in self.names]
        self.segmenter.start(self._images(0), fg0, persons0)
        labels = []
        for c in range(len(self.names)):
            lab = np.zeros(self._silhouettes[self.ids[0]][c].shape, np.uint8)
            for k, pid in enumerate(self.ids):
                lab[self._silhouettes[pid][c] & (lab == 0)] = k + 1
            labels.append(lab)
        self._previous = (images, labels)

    def document(self, frames: list[FrameTracks]) -> TracksDocument:
        from importlib.metadata import version

        return TracksDocument(
            software_version=version("troupe"),
            up=[float(x) for x in self.bundle.calibration.up],
            settings=self.settings.model_dump(by_alias=True, mode="json"),
            persons={
                pid: PersonInfo(
                    template=f"templates/{self.bundle.templates[pid].name}",
                    joint_names=list(t.skeleton.names),
                    joint_parents=[int(p) for p in t.skeleton.parents],
                    dof_names=t.skeleton.dof_names,
                    n_vertices=t.n_vertices,
                )
                for pid, t in self.templates.items()
            },
            frames=frames,
        )


def write_tracks(out: Path, doc: TracksDocument, surfaces: dict[str, np.ndarray]) -> None:
    """tracks.json and surfaces.npz (pid -> (F, V, 3) float32) into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "tracks.json").write_text(doc.model_dump_json())
    write_npz(out / "surfaces.npz", surfaces)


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
) -> TracksDocument:
    """Track the persons of a bundle; write ``out/tracks.json``, ``out/surfaces.npz`` and the
    person maps ``out/labels/<cam>/<frame>.png`` (0 background, k person k).
    ``segmentation``: settings of the multi-person segmentation (None: the defaults).
    ``templates``: person -> template path used instead of the bundle's templates/ (e.g. the
    ones ``persons: auto`` found, worker.vision.initialisation.auto).
    ``size_mismatch``: ``load_bundle``'s ("crop": frames a few pixels larger than calibrated
    are cropped)."""
    bundle = load_bundle(bundle_path, size_mismatch=size_mismatch)
    if templates:
        bundle.templates = dict(templates)
    with SequenceTracker(bundle, persons, settings, segmentation) as seq:
        n_frames = seq.bundle.n_frames if frames is None else min(frames, seq.bundle.n_frames)
        surfaces = {
            pid: np.zeros((n_frames, t.n_vertices, 3), np.float32)
            for pid, t in seq.templates.items()
        }
        doc_frames = []
        for i in range(n_frames):
            t0 = time.perf_counter()
            frame, estimates = seq.process(i)
            for pid, est in estimates.items():
                surfaces[pid][i] = est.vertices
            doc_frames.append(frame)
            write_raw_label_maps(out, seq.bundle.frames[i], seq.label_maps())
            if on_frame is not None:
                on_frame(TrackProgress(i, n_frames, time.perf_counter() - t0, estimates))
    doc = seq.document(doc_frames)
    write_tracks(Path(out), doc, surfaces)
    return doc
