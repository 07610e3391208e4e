"""All persons of a bundle, frame by frame (paper Algorithm 2's per-person loop), resumable.

``SequenceTracker.process(i)`` segments frame i's foreground into the persons (paper Sec. 5,
``worker.vision.segmentation``) from their state at frame i - 1, then runs Algorithm 1 per
person (``PersonTracker``). Frame 0 is the templates' pose (the bundle's templates are posed at
frame 0: docs/ARCHITECTURE.md, "Bundle layout"). The foreground is ``worker.vision.foreground``:
the bundle's masks, else background subtraction against its plates, else against the temporal
background of the camera's frames. The tracker owns its state: ``checkpoint()`` gives it as
arrays and ``resume(i, arrays)`` takes it back.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, cast

import numpy as np

from api.tracks import FrameTracks, PersonFrame, PersonInfo, TracksDocument
from worker.vision.body.skinning import SkinningMethod
from worker.vision.bundle import Bundle
from worker.vision.foreground import Foreground
from worker.vision.segmentation.settings import SegmentationSettings
from worker.vision.tracking.person_process import PersonProcesses
from worker.vision.tracking.settings import TrackingSettings
from worker.vision.tracking.tracker import FrameEstimate, PersonTracker

#: A tracked person's expected ROI for the learned stage is built as MediaPipe builds its own
#: from the alignment points: centred on his projected hip centre, turned towards his projected
#: shoulders, the circle about the hips this times the farthest projected joint (the head top,
#: hands and feet reach past the joints). An upright ROI centred on the pelvis (1.25 times the
#: joints' extent) held the man leaning in a kick on Pose2Sim cam03 badly and the landmark
#: model took the woman behind him (docs/notes/learned.md).
EXPECTED_ROI_MARGIN = 1.1
#: Checkpoint key prefix of the segmenter's appearance model (person keys are "<pid>/...").
APPEARANCE_KEY = "_segmentation_appearance"


class TrackError(ValueError):
    """The bundle cannot be tracked as asked (no template, unknown person, no silhouettes)."""


class SequenceTracker:
    """All persons of a bundle, frame by frame (module docstring).

    bundle: the sequence, with its templates. persons: the template ids to track (None:
    all, sorted). settings / segmentation: None gives the defaults.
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
        self.foreground = Foreground(bundle, self.settings.silhouettes)
        self._paired: dict[str, set[str]] = {}  # pid -> views where the learned stage had him
        # One BLAS thread, as in process() and in the person workers: the templates' and the
        # trackers' set-up then rounds the same wherever it runs (processes 1 or more).
        with threadpool_limits(limits=1, user_api="blas"):
            self._set_up(bundle, segmentation)

    def _set_up(self, bundle: Bundle, segmentation: SegmentationSettings | None) -> None:
        from worker.vision.tracking.rig_dof import tracking_template

        self.templates = {
            pid: tracking_template(bundle.templates[pid], pid, self.settings.rig)
            for pid in self.ids
        }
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
            self.trackers: dict[str, Any] = dict(self._persons.trackers)  # the remote proxies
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
        fg = self._foreground(i)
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

    def _foreground(self, i: int) -> list[np.ndarray]:
        """Frame i's foreground in every view, calibration camera order: C x (H, W) bool."""
        return [self.foreground.camera(cam, i) for cam in self.names]

    def _images(self, i: int) -> list[np.ndarray]:
        return [self.bundle.image(cam, i) for cam in self.names]

    def process(self, i: int) -> tuple[FrameTracks, dict[str, FrameEstimate]]:
        """Track frame i (after frame i - 1, or after a resume at i - 1)."""
        from threadpoolctl import threadpool_limits

        # Many small products: BLAS threads fight Open3D's for the cores (docs/notes/tracking.md).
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
        if i > 0:
            self.foreground.expect(i, self._expected_rois())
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
            marks = self._landmarks(i)
            estimates = self._each(
                "step", lambda pid: (images, *sils[pid], marks.get(pid)), remember=False
            )
        for pid in self.trackers:
            self._silhouettes[pid] = sils[pid][0]
        if i > 0:  # what frame i shows, with every person at frame i (as a resume sees it)
            self._set_others()
            self._each("remember_pending", lambda pid: ())
        errors, landmarks = self._keypoint_errors(i, estimates)
        self._paired = {pid: set(by_cam) for pid, by_cam in errors.items()}
        return FrameTracks(
            index=i,
            frame=self.bundle.frames[i],
            persons={
                pid: self._person_frame(pid, est, errors.get(pid, {}), landmarks.get(pid, {}))
                for pid, est in estimates.items()
            },
        ), estimates

    def _expected_rois(self) -> dict[str, list]:
        """``expected_rois`` of the persons at their current pose, for the next frame."""
        from worker.vision.learned.joint_map import landmark_joints

        skeletons = {pid: self.templates[pid].skeleton for pid in self.ids}
        joints = {
            pid: sk.joint_positions(self.trackers[pid].theta) for pid, sk in skeletons.items()
        }
        maps = {pid: landmark_joints(sk.names) for pid, sk in skeletons.items()}
        return expected_rois(self.cameras, joints, self._paired, maps)

    def _landmarks(self, i: int) -> dict[str, list[np.ndarray | None]]:
        """Per person, per view: his learned landmarks of frame i (33, 3) or None, paired
        with the persons at their frame i - 1 pose (``keypoint_errors.assign_landmarks``);
        empty when the foreground did not use the learned stage or the landmarks are used
        nowhere (``local.keypoint_weight``, ``global.keypoint_weight`` and
        ``global.keypoint_misalignment_body`` all off)."""
        from worker.vision.learned.joint_map import landmark_joints
        from worker.vision.tracking.keypoint_errors import assign_landmarks

        s = self.settings
        used = (
            s.local.keypoint_weight > 0
            or s.global_.keypoint_weight > 0
            or s.global_.keypoint_misalignment_body is not None
        )
        evidence = self.foreground.learned_evidence(i) if used else None
        if evidence is None:
            return {}
        skeletons = {pid: self.templates[pid].skeleton for pid in self.ids}
        return assign_landmarks(
            self.cameras,
            {pid: sk.joint_positions(self.trackers[pid].theta) for pid, sk in skeletons.items()},
            {pid: landmark_joints(sk.names) for pid, sk in skeletons.items()},
            evidence,
            min_visibility=self.settings.local.keypoint_min_visibility,
            min_presence=self.settings.silhouettes.learned.min_presence,
        )

    def _keypoint_errors(
        self, i: int, estimates: dict[str, FrameEstimate]
    ) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, np.ndarray]]]:
        """Per person, per view: the learned landmarks' reprojection error at frame i, px, and
        the landmarks paired with him (33, 3) (``keypoint_errors.py``); both empty where the
        foreground did not use the learned stage."""
        from worker.vision.learned.joint_map import landmark_joints
        from worker.vision.tracking.keypoint_errors import keypoint_errors, paired_landmarks

        evidence = self.foreground.learned_evidence(i)
        if evidence is None:
            return {}, {}
        maps = {pid: landmark_joints(self.templates[pid].skeleton.names) for pid in estimates}
        joints = {pid: est.joints for pid, est in estimates.items()}
        presence = self.settings.silhouettes.learned.min_presence
        return (
            keypoint_errors(self.cameras, joints, maps, evidence, min_presence=presence),
            paired_landmarks(self.cameras, joints, maps, evidence, min_presence=presence),
        )

    def _person_frame(
        self,
        pid: str,
        est: FrameEstimate,
        keypoint_errors_px: dict[str, float],
        landmarks: dict[str, np.ndarray],
    ) -> PersonFrame:
        names = self.templates[pid].skeleton.names
        return PersonFrame(
            keypoint_errors_px=keypoint_errors_px,
            landmarks_px={
                cam: [
                    [round(float(v), 1) for v in row[:2]] + [round(float(row[2]), 3)]
                    for row in marks
                ]
                for cam, marks in landmarks.items()
            },
            theta=[float(x) for x in est.theta],
            joints={n: [float(v) for v in est.joints[j]] for j, n in enumerate(names)},
            limb_residuals_mm2={
                n: float(est.limb_energies_mm2[j])
                for j, n in enumerate(names)
                if np.isfinite(est.limb_energies_mm2[j])
            },
            global_optimisation=est.global_ran,
            global_dofs=est.global_dofs,
            local_notes=est.local_notes,
            refinement_residual_px=est.refinement_residual_px,
            seconds=est.seconds,
        )

    def label_maps(self) -> dict[str, np.ndarray]:
        """The last processed frame's person maps {camera: (H, W) uint8}, 0 background, k + 1
        person k (of ``self.ids``), composed from the persons' silhouettes (first wins)."""
        labels = compose_labels([self._silhouettes[pid] for pid in self.ids])
        return dict(zip(self.names, labels, strict=True))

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
            sils = _unpack_silhouettes(arrays, pid)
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
                t.pose(t.skeleton.zero_pose(), method=cast(SkinningMethod, self.settings.skinning)),
            )
            for k, t in enumerate(self.templates[pid] for pid in self.ids)
        ]
        fg0 = self._foreground(0)
        self.segmenter.start(self._images(0), fg0, persons0)
        labels = compose_labels([self._silhouettes[pid] for pid in self.ids])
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


def expected_rois(
    cameras: Sequence,
    joints: dict[str, np.ndarray],
    paired: dict[str, set[str]],
    joint_maps: dict[str, dict[int, int]],
) -> dict[str, list]:
    """Camera -> the persons expected there (``learned_masks.ExpectedPerson``), for each
    person (``joints``: pid -> (J, 3) m, his pose) in the views where the last frame's learned
    persons had no one paired with him (``paired``: pid -> the cameras where one was) and his
    hip centre projects into the image with every joint in front of the camera: where the
    learned stage looks for him in the next frame (``Foreground.expect``).

    ``joint_maps``: pid -> BlazePose landmark -> joint index (``learned.joint_map``). The ROI
    is ``Roi.from_alignment`` of his projected hip centre (landmarks 23, 24; joint 0 where the
    rig has no hips) and a point towards his shoulders (11, 12; straight up without them) at
    EXPECTED_ROI_MARGIN times his farthest projected joint; the expected landmarks are his
    projected joints, NaN where the rig has none.
    """
    from worker.vision.foreground.learned_masks import ExpectedPerson
    from worker.vision.learned import Roi

    out: dict[str, list] = {}
    for pid, points in joints.items():
        of = joint_maps.get(pid, {})
        for camera in cameras:
            if camera.name in paired.get(pid, ()):
                continue
            uv, depth = camera.project_with_depth(points)
            if np.any(depth <= 0):
                continue
            hip = uv[[of[23], of[24]]].mean(axis=0) if {23, 24} <= set(of) else uv[0]
            if not (0 <= hip[0] < camera.width and 0 <= hip[1] < camera.height):
                continue
            up = uv[[of[11], of[12]]].mean(axis=0) - hip if {11, 12} <= set(of) else (0, -1)
            norm = float(np.hypot(*up))
            direction = np.asarray(up) / norm if norm > 0 else np.array([0.0, -1.0])
            radius = EXPECTED_ROI_MARGIN * float(np.max(np.linalg.norm(uv - hip, axis=1)))
            landmarks = np.full((33, 2), np.nan)
            for k, j in of.items():
                landmarks[k] = uv[j]
            roi = Roi.from_alignment(hip, hip + radius * direction)
            out.setdefault(camera.name, []).append(ExpectedPerson(roi, landmarks))
    return out


def compose_labels(silhouettes: Sequence[Sequence[np.ndarray]]) -> list[np.ndarray]:
    """Person maps from per-person silhouettes: silhouettes[k][c] (H, W) bool of person k in
    view c -> C x (H, W) uint8, 0 background, k + 1 person k (the first person wins a pixel
    two silhouettes share)."""
    labels = []
    for c in range(len(silhouettes[0])):
        lab = np.zeros(silhouettes[0][c].shape, np.uint8)
        for k, person in enumerate(silhouettes):
            lab[person[c] & (lab == 0)] = k + 1
        labels.append(lab)
    return labels


def _unpack_silhouettes(arrays: dict[str, np.ndarray], pid: str) -> np.ndarray:
    """Person ``pid``'s silhouettes from ``SequenceTracker.checkpoint()``: (C, H, W) bool."""
    width = int(arrays[f"{pid}/silhouette_width"])
    return np.unpackbits(arrays[f"{pid}/silhouettes"], axis=-1)[..., :width].astype(bool)
