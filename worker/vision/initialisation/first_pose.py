"""First-frame pose of one person from silhouettes only.

The paper starts every sequence from a known first pose; here it is searched for. With the
person's silhouettes F_c (and the pixels O_c other persons cover) in every view and the
person's ground position c = ``centre_xy``:

1. seeds: the canonical poses (``canonical_poses``) turned to ``headings`` headings about the
   vertical through c, feet on the floor: P x headings poses Theta_s;
2. every seed is scored with the silhouette energy E_S of eq. (7)-(8)
   (``worker.vision.tracking.silhouette_energy.SilhouetteEnergy``, all DoF moving, every part
   visible; one batch);
3. the ``top_seeds`` best seeds (at most one per heading) each start the particle-based global
   optimisation on the WHOLE pose space (interacting simulated annealing of Sec. 4.1.2,
   ``worker.vision.tracking.global_optimisation``, eq. (6)-(9), with gamma = 0: there is no
   prediction at the first frame, the seed is both hypotheses of the initial particles);
4. each result is refined by the local optimisation of Sec. 4.1.1 (contour correspondences,
   eq. (3)-(4), no texture: there is no previous frame) alternating with the global
   optimisation of the limbs that the misalignment test of eq. (5) labels, as Algorithm 1
   does within a frame;
5. the candidate with the lowest E_S wins.

With the person's learned landmarks (``landmarks``: per view (33, 3) px and visibility, e.g.
his triangulated landmarks projected, ``initialisation.auto``), every energy above also has
the keypoint term kappa E_K (``worker.vision.tracking.keypoint_energy``, kappa =
``tracking.global.keypoint_weight``) and the local optimisation their joint rows
(``tracking.local.keypoint_weight``): the silhouettes alone often fit a body turned the wrong
way about as well.

The template is in its reference pose (feet on z = 0, facing +y: ``human_skeleton``); the
returned Theta (D,) poses it (root twist first: translation v, then rotation omega).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from worker.vision.body.skeleton import ROOT_DOF
from worker.vision.body.template import BodyTemplate
from worker.vision.body.twists import log_twist, rigid_transform
from worker.vision.cameras import Camera
from worker.vision.initialisation.canonical_poses import CANONICAL_POSES_DEG, canonical_joint_angles
from worker.vision.tracking.observations import ViewObservation, observe
from worker.vision.tracking.settings import GlobalOptimisationSettings, TrackingSettings


class FirstPoseError(ValueError):
    """Bad input to the first-frame pose search (shapes, counts, an empty silhouette)."""


class FirstPoseSettings(BaseModel):
    """Parameters of the first-frame search, with units."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    headings: int = Field(12, ge=1, description="headings each canonical pose is turned to")
    poses: tuple[str, ...] = Field(
        tuple(CANONICAL_POSES_DEG), description="canonical poses used as seeds"
    )
    top_seeds: int = Field(2, ge=1, description="best seeds that start a global search")
    iterations: int = Field(20, ge=1, description="annealing iterations of each global search")
    particles: int = Field(300, ge=2, description="particles of each global search")
    diffusion_rad: float = Field(
        0.15, gt=0, description="std of the initial diffusion of the angles, rad"
    )
    diffusion_m: float = Field(
        0.05, gt=0, description="std of the initial diffusion of the root translation, m"
    )
    rounds: int = Field(
        2, ge=0, description="local + misaligned-limb global rounds after the global search"
    )
    render_scale: float | None = Field(
        None,
        gt=0,
        le=1,
        description="resolution of the E_S renders, fraction of full; None: the scale at "
        "which the person's tallest silhouette spans ``grid_cells`` grid pixels",
    )
    grid_cells: int = Field(
        60, ge=8, description="grid pixels along the tallest silhouette (render_scale None)"
    )
    tracking: TrackingSettings = Field(
        TrackingSettings(), description="local / global optimisation settings used"
    )


@dataclass
class FirstPoseResult:
    """Outcome of :func:`initial_pose_search`.

    theta: (D,) the pose found. energy: its E_S (eq. (7); plus kappa E_K with landmarks).
    seed_energies: (S,) the same of every seed. seed_names: "<pose>@<heading deg>" of every
    seed. candidates: (K, D) the refined candidates and candidate_energies (K,) theirs.
    """

    theta: np.ndarray
    energy: float
    seed_energies: np.ndarray
    seed_names: list[str]
    candidates: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    candidate_energies: np.ndarray = field(default_factory=lambda: np.zeros(0))


def placement_twist(template: BodyTemplate, heading_rad: float, centre_xy, z_shift_m=0.0):
    """Root twist (6,) (v, omega) that turns the reference body by ``heading_rad`` about the
    vertical through its pelvis and moves the pelvis to ``centre_xy`` (2,) metres, lifted by
    ``z_shift_m``. Heading 0 faces +y; positive turns counter-clockwise seen from above."""
    pelvis = template.skeleton.positions[0]
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    target = np.array([centre_xy[0], centre_xy[1], pelvis[2] + z_shift_m])
    return log_twist(rigid_transform(R, target - R @ pelvis))


def seed_poses(
    template: BodyTemplate, centre_xy: np.ndarray, settings: FirstPoseSettings
) -> tuple[list[str], np.ndarray]:
    """The seeds of step 1: (names, (P * headings, D) Theta), feet on the floor (each canonical
    pose is lowered or lifted so that its lowest vertex is at z = 0)."""
    names, joints = canonical_joint_angles(template.skeleton, settings.poses)
    floor = template.vertices[:, 2].min()
    out, labels = [], []
    for name, theta in zip(names, joints, strict=True):
        dz = floor - template.pose(theta)[:, 2].min()
        for h in range(settings.headings):
            heading = 2.0 * np.pi * h / settings.headings
            th = theta.copy()
            th[:ROOT_DOF] = placement_twist(template, heading, centre_xy, dz)
            out.append(th)
            labels.append(f"{name}@{round(np.degrees(heading))}")
    return labels, np.array(out)


def _observations(
    cameras: Sequence[Camera],
    images: Sequence[np.ndarray | None] | None,
    masks: Sequence[np.ndarray],
    occluded: Sequence[np.ndarray | None] | None,
    landmarks: Sequence[np.ndarray | None] | None = None,
) -> list[ViewObservation]:
    cameras = list(cameras)
    if len(masks) != len(cameras):
        raise FirstPoseError(f"masks: {len(masks)} for {len(cameras)} cameras")
    images = [None] * len(cameras) if images is None else list(images)
    occluded = [None] * len(cameras) if occluded is None else list(occluded)
    if len(images) != len(cameras) or len(occluded) != len(cameras):
        raise FirstPoseError(
            f"images / occluded: {len(images)} / {len(occluded)} for {len(cameras)} cameras"
        )
    if not any(np.any(m) for m in masks):
        raise FirstPoseError("masks: the person's silhouette is empty in every view")
    marks = [None] * len(cameras) if landmarks is None else list(landmarks)
    if len(marks) != len(cameras):
        raise FirstPoseError(f"landmarks: {len(marks)} for {len(cameras)} cameras")
    return [
        observe(cam, m, img, occ, landmarks=lm)
        for cam, m, img, occ, lm in zip(cameras, masks, images, occluded, marks, strict=True)
    ]


def keypoint_energy(template: BodyTemplate, obs: Sequence[ViewObservation], theta_ref, settings):
    """kappa E_K of the views' landmarks as a callable on (N, D) poses, or None when no view
    has landmarks or ``tracking.global.keypoint_weight`` is 0 (``keypoint_energy``)."""
    from worker.vision.learned.joint_map import landmark_joints
    from worker.vision.tracking.keypoint_energy import KeypointEnergy

    kappa = settings.tracking.global_.keypoint_weight
    if kappa <= 0 or all(o.landmarks is None for o in obs):
        return None
    local = settings.tracking.local
    energy = KeypointEnergy(
        template.skeleton,
        obs,
        landmark_joints(template.skeleton.names),
        theta_ref,
        local.keypoint_min_visibility,
        local.keypoint_outlier_body,
    )
    return energy if len(energy) else None


MIN_RENDER_SCALE = 0.05
"""Smallest automatic E_S render scale, fraction of full resolution."""


def resolved_render_scale(masks: Sequence[np.ndarray], settings: FirstPoseSettings) -> float:
    """settings.render_scale, or (None) the scale at which the tallest bounding box of the
    silhouettes spans ``grid_cells`` grid pixels, within [MIN_RENDER_SCALE, 1]."""
    if settings.render_scale is not None:
        return float(settings.render_scale)
    side = 0
    for m in masks:
        ys, xs = np.nonzero(m)
        if ys.size:
            side = max(side, int(ys.max() - ys.min() + 1), int(xs.max() - xs.min() + 1))
    if side == 0:
        return 1.0
    return float(np.clip(settings.grid_cells / side, MIN_RENDER_SCALE, 1.0))


def _energy(template, obs, theta_ref, settings: FirstPoseSettings):
    from worker.vision.tracking.silhouette_energy import SilhouetteEnergy

    g = settings.tracking.global_
    assert settings.render_scale is not None  # resolved by the caller
    return SilhouetteEnergy(
        template,
        obs,
        None,
        theta_reference=theta_ref,
        lambda_f=g.lambda_f,
        render_scale=settings.render_scale,
        method=settings.tracking.skinning,
    )


def _search_settings(settings: FirstPoseSettings, *, whole_space: bool) -> TrackingSettings:
    """Tracking settings of the first-frame optimisations: gamma 0 (no prediction) and the
    search's render scale; for the whole-space search also its particles (N = ``particles``
    for all D DoF), iterations and initial diffusion (the limb searches of ``refine_pose``
    keep the tracker's particle counts and schedule)."""
    update: dict = {"gamma": 0.0, "render_scale": settings.render_scale}
    if whole_space:
        update |= {
            "iterations": settings.iterations,
            "particles_per_dof": settings.particles,
            "max_particles": settings.particles,
            "diffusion_rad": settings.diffusion_rad,
        }
    g: GlobalOptimisationSettings = settings.tracking.global_.model_copy(update=update)
    return settings.tracking.model_copy(update={"global_": g})


def refine_pose(
    template: BodyTemplate,
    theta: np.ndarray,
    obs: Sequence[ViewObservation],
    settings: FirstPoseSettings,
    rng: np.random.Generator,
) -> np.ndarray:
    """Step 4: ``settings.rounds`` rounds of local optimisation (eq. (3)-(4), no texture) and
    global optimisation of the limbs labelled by the misalignment test (eq. (5)); a final
    local optimisation. Returns (D,) Theta."""
    from worker.vision.tracking.global_optimisation import global_optimisation
    from worker.vision.tracking.local_optimisation import local_optimisation
    from worker.vision.tracking.misalignment import detect_misalignment

    if settings.render_scale is None:
        scale = resolved_render_scale([o.silhouette for o in obs], settings)
        settings = settings.model_copy(update={"render_scale": scale})
    tracking = _search_settings(settings, whole_space=False)
    keypoints = keypoint_energy(template, obs, theta, settings)
    for _ in range(settings.rounds):
        local = local_optimisation(
            template, theta, obs, theta_prediction=theta, texture=None, settings=tracking
        )
        theta = local.theta
        mis = detect_misalignment(
            template, local.vertices, local.correspondences, obs, tracking.global_
        )
        if not mis.any:
            break
        theta = global_optimisation(
            template, theta, theta, mis.dof, obs, None, settings=tracking, rng=rng,
            keypoints=keypoints,
        ).theta  # fmt: skip
    local = local_optimisation(
        template, theta, obs, theta_prediction=theta, texture=None, settings=tracking
    )
    return local.theta


def initial_pose_search(
    template: BodyTemplate,
    cameras: Sequence[Camera],
    images: Sequence[np.ndarray | None] | None,
    masks: Sequence[np.ndarray],
    centre_xy,
    *,
    occluded: Sequence[np.ndarray | None] | None = None,
    settings: FirstPoseSettings | None = None,
    seed: int = 0,
    landmarks: Sequence[np.ndarray | None] | None = None,
) -> FirstPoseResult:
    """Steps 1-5 of the module docstring; see :func:`initial_pose` for the arguments."""
    from worker.vision.tracking.global_optimisation import global_optimisation

    settings = FirstPoseSettings() if settings is None else settings
    centre_xy = np.asarray(centre_xy, dtype=np.float64).reshape(-1)
    if centre_xy.shape != (2,):
        raise FirstPoseError(f"centre_xy: expected shape (2,), got {centre_xy.shape}")
    rng = np.random.default_rng(seed)
    obs = _observations(cameras, images, masks, occluded, landmarks)
    settings = settings.model_copy(update={"render_scale": resolved_render_scale(masks, settings)})
    names, seeds = seed_poses(template, centre_xy, settings)
    scorer = _energy(template, obs, seeds[0], settings)
    keypoints = keypoint_energy(template, obs, seeds[0], settings)
    kappa = settings.tracking.global_.keypoint_weight

    def with_keypoints(energies: np.ndarray, thetas: np.ndarray) -> np.ndarray:
        return energies if keypoints is None else energies + kappa * keypoints(thetas)

    seed_e = with_keypoints(scorer(seeds), seeds)

    # Step 3: the best seeds, one per heading, each starts a whole-space global search.
    n_head = settings.headings
    chosen, headings_used = [], set()
    for i in np.argsort(seed_e, kind="stable"):
        if i % n_head in headings_used:
            continue
        chosen.append(int(i))
        headings_used.add(i % n_head)
        if len(chosen) == settings.top_seeds:
            break
    search = _search_settings(settings, whole_space=True)
    all_dofs = np.arange(template.skeleton.n_dof)
    refined = []
    for i in chosen:
        result = global_optimisation(
            template,
            seeds[i],
            seeds[i],
            all_dofs,
            obs,
            None,
            settings=search,
            rng=rng,
            diffusion_m=settings.diffusion_m,
            keypoints=keypoints,
        )
        refined.append(refine_pose(template, result.theta, obs, settings, rng))
    candidates = np.array(refined)
    cand_e = with_keypoints(_energy(template, obs, candidates[0], settings)(candidates), candidates)
    best = int(np.argmin(cand_e))
    return FirstPoseResult(
        theta=candidates[best].copy(),
        energy=float(cand_e[best]),
        seed_energies=seed_e,
        seed_names=names,
        candidates=candidates,
        candidate_energies=cand_e,
    )


def initial_pose(
    template: BodyTemplate,
    cameras: Sequence[Camera],
    images: Sequence[np.ndarray | None] | None,
    masks: Sequence[np.ndarray],
    centre_xy,
    *,
    others=(),
    occluded: Sequence[np.ndarray | None] | None = None,
    settings: FirstPoseSettings | None = None,
    seed: int = 0,
) -> np.ndarray:
    """First-frame pose Theta (D,) of one person (module docstring).

    template: the person's BodyTemplate, reference pose. cameras: the calibrated views.
    images: (H, W, 3) uint8 per view, or None (only silhouettes are used at the first frame).
    masks: (H, W) bool per view: this person's silhouette F_c, or the whole foreground when
        ``others`` is given. centre_xy: (2,) metres, the person's ground position (pelvis).
    others: RenderMeshes of the other persons (their current posed meshes, or proxies): the
        foreground they cover in front of this person is taken out of F_c and marked occluded
        (``split.person_views``). occluded: (H, W) bool per view, pixels of other persons
        (ignored when ``others`` is given). settings: FirstPoseSettings. seed: random seed.
    """
    if others:
        from worker.vision.initialisation.split import person_views

        masks, occluded = person_views(template, cameras, masks, centre_xy, others)
    return initial_pose_search(
        template,
        cameras,
        images,
        masks,
        centre_xy,
        occluded=occluded,
        settings=settings,
        seed=seed,
    ).theta


__all__ = [
    "FirstPoseError",
    "FirstPoseResult",
    "FirstPoseSettings",
    "initial_pose",
    "initial_pose_search",
    "placement_twist",
    "refine_pose",
    "seed_poses",
]
