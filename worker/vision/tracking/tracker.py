"""Algorithm 1 of the paper: pose and shape estimation of one person, frame after frame.

    prediction (3rd-order autoregression) -> local optimisation (Sec. 4.1.1, eq. (3)-(4))
    -> misalignment test (eq. (5)) -> global optimisation of the labelled limbs if needed
    (Sec. 4.1.2, eq. (6)-(9)) [-> local optimisation again from its result, on the contours:
    ``global.local_after_global``, not in the paper] -> skinning (eq. (1)) -> surface
    refinement (Sec. 4.2, eq. (10)-(11)) -> V = lambda V^r + (1 - lambda) V^p carried to the
    next frame.

The refined surface is carried between frames in the template's reference pose: the
refinement offset of every vertex is rotated back by its dominant bone (so skinning the carried
surface at the new pose applies T_i(Theta^{t+1}) to the adapted surface, as Algorithm 1 does).
Which mesh is S^p in the paper's V = lambda V^r + (1 - lambda) V^p is open to two readings
(``SurfaceRefinementSettings.carry``): "template" (default), the template skinned at this
frame's pose, so that the adapted surface stays within lambda of one frame's refinement of
the template ("lambda = 0.1 ... enforces mesh consistency", Sec. 4.2); "accumulate", the
skinned adapted surface of the previous frame, so that every frame adds lambda of its
refinement and the carried surface integrates them ("template" is the default: the integrated
surface absorbs pose errors; measurements in docs/notes/tracking.md).

``TrackingSettings.pipeline`` selects the pose stages for the ablation of Fig. 10: "local+global"
(Algorithm 1), "local" (no global optimisation) or "global" (no local optimisation; the
particle optimisation on the whole space every frame, from the previous pose and the prediction).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import cast

import numpy as np

from worker.vision.body.skinning import SkinningMethod
from worker.vision.body.template import BodyTemplate
from worker.vision.cameras import Camera
from worker.vision.tracking.correspondences import Correspondences, Features
from worker.vision.tracking.observations import ViewObservation, observe
from worker.vision.tracking.settings import TrackingSettings

#: Poses kept for the autoregressive prediction (its order is 3).
HISTORY_LENGTH = 3


@dataclass
class FrameEstimate:
    """What Algorithm 1 found for one person at one frame.

    theta: (D,) pose. vertices: (V, 3) this frame's surface, metres, world frame: the refined
    mesh S^r of Sec. 4.2 (eq. (10)), or the skinned S^p without refinement.
    carried_vertices: (V, 3) the surface that initiates the next frame, V = lambda V^r +
    (1 - lambda) V^p (Sec. 4.2, last paragraph; = vertices without refinement).
    joints: (J, 3) joint positions, metres. limb_energies_mm2: (J,) E_m of eq. (5) after the
    local optimisation (NaN where a limb had no contour correspondence). local_notes: the
    local optimisation's LocalResult.notes (why it stopped early, a retried first iteration).
    """

    theta: np.ndarray
    vertices: np.ndarray
    joints: np.ndarray
    limb_energies_mm2: np.ndarray
    carried_vertices: np.ndarray | None = None
    global_ran: bool = False
    global_dofs: int = 0
    refinement_residual_px: float | None = None
    stage_seconds: dict[str, float] = field(default_factory=dict)
    local_notes: list[str] = field(default_factory=list)

    @property
    def seconds(self) -> float:
        return float(sum(self.stage_seconds.values()))


class PersonTracker:
    """Tracks one person through a sequence with Algorithm 1.

    template: the person's body model, its reference pose = the pose at the first frame.
    cameras: the calibrated cameras, in the order observations are given.
    """

    def __init__(
        self,
        template: BodyTemplate,
        cameras: Sequence[Camera],
        settings: TrackingSettings | None = None,
        *,
        theta0: np.ndarray | None = None,
        person_id: int = 1,
    ):
        from worker.vision.tracking.surface_refinement import MeshTopology

        self.template = template
        self.cameras = list(cameras)
        self.settings = settings or TrackingSettings()
        self.person_id = person_id
        theta0 = template.skeleton.zero_pose() if theta0 is None else np.asarray(theta0, float)
        self.history: list[np.ndarray] = [theta0.copy()]
        self.surface_ref = template.vertices.copy()  # carried surface, reference pose
        self.vertices = template.pose(theta0, method=self._skinning)  # V^t, posed
        self.features: list | None = None  # SIFT features of frame t per view
        self.visible_parts: list[frozenset[int]] | None = (
            None  # parts visible at frame t per view (None: all)
        )
        self.others: list = []  # other persons' RenderMeshes at frame t (set by the caller)
        self.rng = np.random.default_rng(self.settings.seed)
        self.topology = MeshTopology.of(template.faces)
        self._dominant = template.dominant_bone
        self._chains: list | None = None  # limb chains of the skeleton, on first use
        self._joint_of: dict[int, int] | None = None  # landmark -> joint, on first use

    @property
    def _skinning(self) -> SkinningMethod:
        return cast(SkinningMethod, self.settings.skinning)

    @property
    def theta(self) -> np.ndarray:
        return self.history[-1]

    # ----------------------------------------------------------------- frame t
    def start(self, images: Sequence[np.ndarray | None], silhouettes: Sequence[np.ndarray]) -> None:
        """Remember what frame t (the first frame) shows: SIFT features and visible parts."""
        self._remember(images, silhouettes, self.vertices)

    def _remember(self, images, silhouettes, vertices, features=None) -> None:
        """SIFT features of frame t and the body parts visible at frame t (eq. (8)): with
        other persons (``self.others``: their RenderMeshes at frame t), a part counts as
        visible where it shows in the joint render of everyone; alone, every part counts.
        features: the SIFT features of these images if already detected (step() detects
        frame t+1's for the matching; they are frame t's of the next step), else None."""
        from worker.vision.render import RenderMesh, SceneRenderer
        from worker.vision.render.raster import raster_layers
        from worker.vision.tracking.correspondences import detect_features
        from worker.vision.tracking.silhouette_energy import visible_parts_from_layers

        if features is None:
            features = [
                None
                if img is None
                else detect_features(
                    img,
                    sil,
                    self.settings.local.sift_min_inside_sizes,
                    self.settings.local.sift_min_inside_relative,
                )
                for img, sil in zip(images, silhouettes, strict=True)
            ]
        self.features = list(features)
        mesh = RenderMesh(
            vertices, self.template.faces, self.person_id, self.template.face_parts.astype(np.int16)
        )
        self._renderer_t = SceneRenderer([mesh])
        if not self.others:
            self.visible_parts = None
            return
        scale = self.settings.global_.render_scale
        n_parts = len(self.template.part_names)
        everyone = raster_layers(self.cameras, [mesh, *self.others], scale)
        alone = raster_layers(self.cameras, [mesh], scale)
        self.visible_parts = [
            visible_parts_from_layers(joint, self.person_id, n_parts, alone=own)
            for joint, own in zip(everyone, alone, strict=True)
        ]

    # ----------------------------------------------------------------- frame t+1
    def step(
        self,
        images: Sequence[np.ndarray | None],
        silhouettes: Sequence[np.ndarray],
        occluded: Sequence[np.ndarray | None] | None = None,
        landmarks: Sequence[np.ndarray | None] | None = None,
        *,
        remember: bool = True,
    ) -> FrameEstimate:
        """Estimate frame t+1 from its images (H, W, 3) uint8 and this person's silhouettes
        (H, W) bool, one per camera (occluded: pixels of other persons, or None; landmarks:
        his learned 2D landmarks (33, 3) x, y px and visibility, or None, per camera)."""
        from worker.vision.tracking.prediction import predict_pose, without_gimbal_drift

        s = self.settings
        times: dict[str, float] = {}
        tick = time.perf_counter()

        def lap(name: str) -> None:
            nonlocal tick
            now = time.perf_counter()
            times[name] = times.get(name, 0.0) + now - tick
            tick = now

        obs = self._observe(images, silhouettes, occluded, landmarks)
        prediction = predict_pose(
            self.history[-HISTORY_LENGTH:], s.local.autoregression_coefficients
        )
        if s.local.prediction_gimbal_rcond is not None and len(self.history) > 1:
            prediction = without_gimbal_drift(
                self.template.skeleton,
                self.history[-1],
                prediction,
                s.local.prediction_gimbal_rcond,
            )
        lap("observations")

        run_local = s.pipeline != "global"
        texture, features_t1 = self._texture_correspondences(images, silhouettes, run_local)
        lap("sift")

        n_joints = self.template.skeleton.n_joints
        energies = np.full(n_joints, np.nan)
        local_notes: list[str] = []
        if run_local:
            local = self._local_optimisation(obs, prediction, texture)
            theta = local.theta
            local_notes = list(local.notes)
            lap("local")
            keypoints = self._keypoint_energy(local.theta, obs)
            energies, dofs = self._misaligned_limbs(local, obs, keypoints)
            dofs, hypotheses = self._unexplained_limbs(local, obs, dofs)
        else:
            # Global only (ablation): the whole space every frame, from the previous pose and
            # the prediction (the two hypotheses of Sec. 4.1.2's initial particles).
            theta = self.theta
            dofs = np.arange(self.template.skeleton.n_dof)
            hypotheses = None
            keypoints = self._keypoint_energy(theta, obs)
        theta, global_ran, h = self._global_optimisation(
            theta, prediction, dofs, obs, hypotheses, keypoints
        )
        lap("global")
        if global_ran and run_local and s.global_.local_after_global:
            theta, notes = self._local_after_global(obs, theta)
            local_notes += notes
            lap("local")

        vertices_p = self.template.pose(theta, method=self._skinning, vertices=self.surface_ref)
        lap("skinning")
        vertices, refined, residual = self._refine(theta, vertices_p, obs)
        lap("refinement")

        self._advance(theta, vertices, images, silhouettes, features_t1, remember)
        lap("remember")
        # The frame's surface is the refined S^r; the paper initiates the next frame with the
        # blend (measured, salsa 1000 x 1000, frames 1-9: vertex error 4.7 mm for S^r against
        # 5.2 mm for the blend).
        return FrameEstimate(
            theta=theta,
            vertices=vertices if refined is None else refined,
            carried_vertices=vertices,
            joints=self.template.skeleton.joint_positions(theta),
            limb_energies_mm2=energies,
            global_ran=global_ran,
            global_dofs=h,
            refinement_residual_px=residual,
            stage_seconds=times,
            local_notes=local_notes,
        )

    # ----------------------------------------------------------------- steps of Algorithm 1
    def _observe(
        self,
        images: Sequence[np.ndarray | None],
        silhouettes: Sequence[np.ndarray],
        occluded: Sequence[np.ndarray | None] | None,
        landmarks: Sequence[np.ndarray | None] | None = None,
    ) -> list[ViewObservation]:
        """Frame t+1 as seen by every camera: silhouette F_c, its contour and distance
        transform, the image, the pixels of other persons and the learned landmarks
        (``observe``)."""
        s = self.settings
        occluded = occluded or [None] * len(self.cameras)
        landmarks = landmarks or [None] * len(self.cameras)
        obs: list[ViewObservation] = [
            observe(cam, sil, img, occ, s.local.occlusion_margin_px, marks)
            for cam, sil, img, occ, marks in zip(
                self.cameras, silhouettes, images, occluded, landmarks, strict=True
            )
        ]
        return obs

    def _texture_correspondences(
        self,
        images: Sequence[np.ndarray | None],
        silhouettes: Sequence[np.ndarray],
        run_local: bool,
    ) -> tuple[Correspondences | None, list[Features] | None]:
        """SIFT matches between frame t and t+1 lifted onto the surface V^t (the texture
        correspondences of eq. (3), Sec. 4.1.1). Returns (texture correspondences or None,
        frame t+1's SIFT features per view or None) (None: no local optimisation, or a view
        without an image)."""
        from worker.vision.tracking.correspondences import detect_features, texture_correspondences

        s = self.settings
        texture = None
        have_images = all(img is not None for img in images)
        if (
            run_local
            and have_images
            and self.features is not None
            and all(f is not None for f in self.features)
        ):
            features_t1 = [
                detect_features(
                    cast(np.ndarray, img),
                    sil,
                    s.local.sift_min_inside_sizes,
                    s.local.sift_min_inside_relative,
                )
                for img, sil in zip(images, silhouettes, strict=True)
            ]
            texture = texture_correspondences(
                self.vertices,
                self.template.faces,
                self.cameras,
                self.features,
                features_t1,
                ratio=s.local.sift_ratio,
                renderer=self._renderer_t,
            )
        else:
            features_t1 = None
        return texture, features_t1

    def _local_optimisation(
        self,
        obs: list[ViewObservation],
        prediction: np.ndarray,
        texture,
        start: np.ndarray | None = None,
    ):
        """Local pose optimisation towards frame t+1 (Sec. 4.1.1, eq. (3)-(4)) from ``start``
        (D,) (None: Theta^t), on the carried surface; prediction: (D,) the pose the
        regulariser pulls towards (the autoregressive one)."""
        from worker.vision.tracking.local_optimisation import local_optimisation

        return local_optimisation(
            self.template,
            self.theta if start is None else start,
            obs,
            theta_prediction=prediction,
            texture=texture,
            settings=self.settings,
            surface=self.surface_ref,
        )

    def _local_after_global(
        self, obs: list[ViewObservation], theta_global: np.ndarray
    ) -> tuple[np.ndarray, list[str]]:
        """Eq. (4) once more, from the global optimisation's pose theta_global (D,) and
        regularised towards it, on the contours alone: the SIFT matches pulled the first local
        optimum away, and the ISA's best particle is in the right basin but not at its
        minimum (measured: docs/notes/rigs.md). Returns (theta (D,), notes)."""
        result = self._local_optimisation(obs, theta_global, None, start=theta_global)
        return result.theta, [f"after global: {note}" for note in result.notes]

    def _keypoint_energy(self, theta: np.ndarray, obs: list[ViewObservation]):
        """The learned landmarks' E_K and keypoint test at the local optimum theta (D,)
        (``worker.vision.tracking.keypoint_energy``), or None when no view has landmarks or
        both the keypoint term and the keypoint test are off."""
        from worker.vision.learned.joint_map import landmark_joints
        from worker.vision.tracking.keypoint_energy import KeypointEnergy

        g = self.settings.global_
        if g.keypoint_weight <= 0 and g.keypoint_misalignment_body is None:
            return None
        if all(o.landmarks is None for o in obs):
            return None
        if self._joint_of is None:
            self._joint_of = landmark_joints(self.template.skeleton.names)
        local = self.settings.local
        energy = KeypointEnergy(
            self.template.skeleton,
            obs,
            self._joint_of,
            theta,
            local.keypoint_min_visibility,
            local.keypoint_outlier_body,
        )
        return energy if len(energy) else None

    def _misaligned_limbs(
        self, local, obs: list[ViewObservation], keypoints=None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Misalignment test of eq. (5) after the local optimisation, with the keypoint test
        of ``keypoints`` (a KeypointEnergy, or None) where ``global.keypoint_misalignment_body``
        is set (alone where it decides and ``global.keypoint_test_replaces_contour``). Returns (E_m per limb (J,) mm^2, NaN where a limb had no correspondence; the
        DoF indices of the misaligned limbs to optimise globally, empty unless the pipeline is
        "local+global")."""
        from worker.vision.tracking.misalignment import detect_misalignment

        s = self.settings
        detection = local.correspondences if local.detection is None else local.detection
        flagged = None
        contour_test = True
        if keypoints is not None and s.global_.keypoint_misalignment_body is not None:
            flagged = keypoints.misaligned_joints(local.theta, s.global_.keypoint_misalignment_body)
            contour_test = not (s.global_.keypoint_test_replaces_contour and keypoints.decides)
        mis = detect_misalignment(
            self.template,
            local.vertices,
            detection,
            obs,
            s.global_,
            local.detection_outline,
            flagged,
            contour_test,
        )
        energies = mis.energies_mm2
        dofs = mis.dof if (mis.any and s.pipeline == "local+global") else np.zeros(0, int)
        return energies, dofs

    def _unexplained_limbs(
        self, local, obs: list[ViewObservation], dofs: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Foreground no model part explains at the local optimum
        (``worker.vision.tracking.unexplained``): the DoF of the chains that reach it join
        ``dofs`` (h,) of eq. (5)'s labelling, and poses that reach into it (K, D) become
        particle hypotheses. Returns (the DoF to optimise globally, the hypotheses or None)."""
        from worker.vision.tracking.unexplained import (
            find_unexplained,
            limb_chains,
            reach_hypotheses,
        )

        s = self.settings
        if not s.unexplained.enabled or s.pipeline != "local+global":
            return dofs, None
        if self._chains is None:
            self._chains = limb_chains(self.template.skeleton)
        skeleton = self.template.skeleton
        found = find_unexplained(
            skeleton,
            local.theta,
            local.vertices,
            self.template.faces,
            obs,
            s.unexplained,
            self._chains,
        )
        chains = {v.chain for v in found.volumes if v.chain >= 0}
        if not chains:
            return dofs, None
        if len(dofs) < skeleton.n_dof:
            extra = np.concatenate([self._chains[k].dofs for k in sorted(chains)])
            dofs = np.union1d(dofs, extra).astype(np.int64)
        hypotheses = reach_hypotheses(
            skeleton, local.theta, found, s.unexplained.hypotheses, self.rng
        )
        return dofs, hypotheses

    def _global_optimisation(
        self,
        theta: np.ndarray,
        prediction: np.ndarray,
        dofs: np.ndarray,
        obs: list[ViewObservation],
        hypotheses: np.ndarray | None = None,
        keypoints=None,
    ) -> tuple[np.ndarray, bool, int]:
        """Global optimisation of the DoF ``dofs`` (h,) of the misaligned limbs (Sec. 4.1.2,
        eq. (6)-(9)), from theta (D,) and the prediction (D,); hypotheses: (K, D) further
        poses the particles start around, or None; keypoints: the landmarks' KeypointEnergy
        for eq. (9)'s keypoint term, or None. Returns (theta (D,), whether it ran, h)."""
        from worker.vision.tracking.global_optimisation import global_optimisation

        global_ran = False
        h = 0
        if len(dofs):
            result = global_optimisation(
                self.template,
                theta,
                prediction,
                dofs,
                obs,
                self.visible_parts,
                settings=self.settings,
                rng=self.rng,
                surface=self.surface_ref,
                hypotheses=hypotheses,
                hypothesis_fraction=self.settings.unexplained.particle_fraction,
                occluders=self.others,
                keypoints=keypoints,
            )
            theta = result.theta
            global_ran = True
            h = len(dofs)
        return theta, global_ran, h

    def _refine(
        self, theta: np.ndarray, vertices_p: np.ndarray, obs: list[ViewObservation]
    ) -> tuple[np.ndarray, np.ndarray | None, float | None]:
        """Surface refinement of the skinned surface S^p (Sec. 4.2, eq. (10)-(11)), when
        enabled. vertices_p: (V, 3) metres. Returns (the surface carried to the next frame
        (V, 3) metres (``_carry``; vertices_p without refinement), S^r (V, 3) metres or None,
        the last refinement residual in pixels or None)."""
        from worker.vision.tracking.surface_refinement import refine_surface

        s = self.settings
        residual = None
        vertices = vertices_p
        refined = None
        if s.refinement.enabled and s.refinement.iterations > 0:
            ref = refine_surface(
                vertices_p,
                self.template.faces,
                obs,
                settings=s.refinement,
                topology=self.topology,
                laplacian_unit_m=s.refinement.laplacian_unit_m,
            )
            refined = ref.vertices_refined
            residual = float(ref.residual_px[-1]) if len(ref.residual_px) else None
            vertices = self._carry(theta, vertices_p, refined, ref.vertices)
        return vertices, refined, residual

    def _advance(
        self,
        theta: np.ndarray,
        vertices: np.ndarray,
        images: Sequence[np.ndarray | None],
        silhouettes: Sequence[np.ndarray],
        features_t1: list | None,
        remember: bool,
    ) -> None:
        """Frame t+1 becomes frame t: the pose joins the history of the prediction, the carried
        surface (V, 3) metres becomes V^t, and its features and visible parts are remembered
        now or, with remember False, by ``remember_pending``."""
        self.history = (self.history + [theta])[-HISTORY_LENGTH:]
        self.vertices = vertices
        if remember:
            self._remember(images, silhouettes, vertices, features=features_t1)
        else:  # the caller remembers once every person has been stepped (remember_pending)
            self._pending = (images, silhouettes, vertices, features_t1)

    _pending: tuple | None  # set by step(..., remember=False)

    def remember_pending(self) -> None:
        """Finish a ``step(..., remember=False)``: features and visible parts of the frame just
        tracked, with ``self.others`` set to the other persons at that same frame."""
        assert self._pending is not None  # set by step(..., remember=False)
        images, silhouettes, vertices, features = self._pending
        self._remember(images, silhouettes, vertices, features=features)
        self._pending = None

    # ----------------------------------------------------------------- checkpoints
    def state_arrays(self) -> dict[str, np.ndarray]:
        """Everything needed to continue from this frame, as arrays (checkpoint)."""
        import json

        rng_state = json.dumps(self.rng.bit_generator.state).encode()
        return {
            "history": np.array(self.history),
            "surface_ref": self.surface_ref,
            "vertices": self.vertices,
            "rng": np.frombuffer(rng_state, dtype=np.uint8),
        }

    def load_state(
        self,
        arrays: dict[str, np.ndarray],
        images: Sequence[np.ndarray | None],
        silhouettes: Sequence[np.ndarray],
    ) -> None:
        """Continue from a checkpoint written by :meth:`state_arrays` at frame t, given that
        frame's images and this person's silhouettes (to recompute features)."""
        import json

        self.history = [np.asarray(h, dtype=np.float64) for h in arrays["history"]]
        self.surface_ref = np.asarray(arrays["surface_ref"], dtype=np.float64)
        self.vertices = np.asarray(arrays["vertices"], dtype=np.float64)
        self.rng.bit_generator.state = json.loads(bytes(arrays["rng"]).decode())
        self._remember(images, silhouettes, self.vertices)

    def _unposed(self, theta: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """Posed offsets (V, 3) at pose theta rotated back to the reference pose by each
        vertex's dominant bone."""
        T = self.template.skeleton.forward_kinematics(theta)
        R = T[self._dominant, :3, :3]  # (V, 3, 3)
        return np.einsum("vji,vj->vi", R, offsets)

    def _carry(
        self, theta: np.ndarray, vertices_p: np.ndarray, refined: np.ndarray, blend: np.ndarray
    ) -> np.ndarray:
        """The adapted surface V = lambda V^r + (1 - lambda) V^p that initiates the next frame
        (Sec. 4.2), (V, 3) metres at pose theta; sets ``surface_ref`` to it in the reference
        pose. vertices_p: the skinned carried surface; refined: V^r; blend: their blend.
        ``SurfaceRefinementSettings.carry`` says which S^p the blend takes (module doc)."""
        if self.settings.refinement.carry == "accumulate":
            self.surface_ref = self.surface_ref + self._unposed(theta, blend - vertices_p)
            return blend
        plain = self.template.pose(theta, method=self._skinning)  # S^p of the template
        lam = self.settings.refinement.blend_lambda
        adapted = lam * refined + (1.0 - lam) * plain
        self.surface_ref = self.template.vertices + self._unposed(theta, adapted - plain)
        return adapted
