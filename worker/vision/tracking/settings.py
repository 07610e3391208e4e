"""Every parameter of the tracker (paper Sec. 4 and 5), a named default with its unit.

A run records the settings it used (``TrackingSettings.model_dump()`` goes into tracks.json).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from worker.vision.child_processes import available_cores
from worker.vision.foreground.settings import SilhouetteSettings

#: ``TrackingSettings.processes`` value that picks one process per person, at most
#: ``PROCESSES_PER_CORE`` per core.
AUTO_PROCESSES = 0
#: Worker processes per core that AUTO_PROCESSES allows: with one per core a third person on
#: two cores would wait for another's process; three processes share the cores instead
#: (docs/notes/tracking.md, "PROCESSES_PER_CORE").
PROCESSES_PER_CORE = 2


class LocalOptimisationSettings(BaseModel):
    """Sec. 4.1.1: contour + SIFT correspondences, point-to-ray least squares eq. (3)-(4)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    iterations: int = Field(8, ge=1, description="Gauss-Newton iterations of eq. (4) per frame")
    alpha_first: float = Field(2.0, description="sum w^T = alpha sum w^C in the first iteration")
    alpha_after: float = Field(0.1, description="the same ratio in later iterations")
    retry_first_with_alpha_after: bool = Field(
        True,
        description="when no step of the first iteration (texture weight alpha_first) lowers "
        "the energy, retry that iteration once with alpha_after before stopping: a texture-led "
        "first step can be wrong when the SIFT matches are (docs/notes/rigs.md); False stops "
        "at once (the paper)",
    )
    beta: float = Field(
        0.05, ge=0, description="weight of the regulariser beta*theta_j = beta*theta_hat_j, m/rad"
    )
    autoregression_coefficients: tuple[float, float, float] = Field(
        (3.0, -3.0, 1.0), description="3rd-order AR prediction theta_hat = a1 t-1 + a2 t-2 + a3 t-3"
    )
    prediction_gimbal_rcond: float | None = Field(
        0.2,
        gt=0,
        lt=1,
        description="the AR prediction's angle changes of a 3-DoF joint in gimbal lock that do "
        "not rotate it are dropped (singular values of its axes below this fraction of the "
        "largest; worker.vision.tracking.prediction.without_gimbal_drift): a rig's ball joint "
        "otherwise drifts along that direction to thousands of radians; None: the AR "
        "prediction as it is (the paper)",
    )
    contour_search_px: float = Field(
        40.0, gt=0, description="largest model-to-image contour distance accepted, pixels"
    )
    texture_outlier_px: float = Field(
        6.0,
        gt=0,
        description="texture correspondences with larger reprojection error are dropped, pixels",
    )
    sift_ratio: float = Field(0.75, gt=0, lt=1, description="Lowe's ratio test for SIFT matches")
    sift_min_inside_sizes: float = Field(
        1.0,
        ge=0,
        description="SIFT keypoints are kept only this many keypoint sizes (blob diameters) "
        "inside the person's silhouette: a blob reaching the silhouette describes the "
        "occluding contour, not the surface (a head's whole disc turns with the body, not "
        "with the face); 0 keeps all (the paper)",
    )
    sift_min_inside_relative: float = Field(
        0.0,
        ge=0,
        le=1,
        description="a SIFT keypoint failing sift_min_inside_sizes is kept when it is at least "
        "this fraction of the silhouette's local half-width inside (the largest distance to "
        "the edge within one keypoint size): body-relative, so thin limbs in small images keep "
        "the keypoints along their middle; 0: the absolute test alone",
    )
    occlusion_margin_px: int = Field(
        2,
        ge=0,
        description="model outline vertices projecting within this many pixels of another "
        "person's pixels get no contour correspondence (eq. (3) and eq. (5)): there the "
        "person's own contour may lie hidden just under the occluder's edge, pixels; 0: only "
        "those projecting onto the other person (crossing, 3 persons x 4 cameras x 300 x 300, "
        "frames 1-3 at the true pose: 4 of 9 person-frames over E_bar at 0, none at 2)",
    )
    max_contour_points_per_view: int = Field(
        400, ge=10, description="contour correspondences kept per view (subsampled evenly)"
    )
    contour_render_side_px: int | None = Field(
        192,
        ge=8,
        description="the model contour of Sec. 4.1.1 is found on a render of about this many "
        "pixels along the projected body box's longer side (never above full resolution), "
        "pixels; None: at full image resolution (the paper)",
    )
    keypoint_weight: float = Field(
        0.5,
        ge=0,
        description="learned 2D landmarks (BlazePose, where the foreground used the learned "
        "stage) as point-to-ray rows of eq. (3): sum w^K = keypoint_weight sum w^C, each "
        "landmark's share in proportion to its visibility; 0: off (the paper has none)",
    )
    keypoint_outlier_body: float = Field(
        0.5,
        gt=0,
        description="a landmark farther from its projected joint at the iteration's pose than "
        "this fraction of the person's projected size (the diagonal of his projected joints' "
        "box in that view) is left out of that iteration: body-relative, so it holds at any "
        "resolution, and loose enough for a lost forearm (about a quarter of the body)",
    )
    keypoint_min_visibility: float = Field(
        0.5, ge=0, le=1, description="landmarks less visible than this are not used"
    )


class GlobalOptimisationSettings(BaseModel):
    """Sec. 4.1.2: misalignment detection eq. (5) and interacting simulated annealing eq. (6)-(9)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    misalignment_threshold_mm2: float = Field(
        400.0, gt=0, description="E_bar of eq. (5), mm^2 (20 mm RMSE)"
    )
    misalignment_search_px: float = Field(
        1000.0,
        gt=0,
        description="search radius of the closest-point contour correspondences of eq. (5), "
        "pixels: the paper's closest point, so that a limb far from the image contour keeps its "
        "correspondences (and its large error) instead of losing them to the local "
        "optimisation's contour_search_px",
    )
    label_through_body_hinges: bool = Field(
        True,
        description="the labelling walk of Fig. 3 (a misaligned limb labels its parent while "
        "its joint has fewer than three DoF) counts a rig's elbow, knee, wrist and ankle with "
        "the body's 1, 1, 2, 2 DoF, not the rig's 3 (worker.vision.body.rig_joints.BODY_DOF); "
        "Troupe's built-in human has exactly those DoF, so only rigs see a difference; False: "
        "each joint's own DoF (the paper)",
    )
    coverage_threshold_mm2: float | None = Field(
        None,
        gt=0,
        description="a limb is also misaligned when the image contour matched back to its "
        "outline lies this far from it, mean squared, mm^2 (the coverage test of "
        "misalignment.py, not in the paper; e.g. 400); None, the default: eq. (5) only",
    )
    local_after_global: bool = Field(
        True,
        description="after a global optimisation, the local optimisation of eq. (4) runs "
        "once more from its result, on the contour correspondences (and learned landmarks), "
        "regularised towards that result: the best particle lies in the right basin but "
        "not at its minimum, and the limbs outside the labelled DoF (a twisted chest under "
        "a lost arm) can follow (not in the paper's Algorithm 1; False: the paper)",
    )
    iterations: int = Field(15, ge=1, description="annealing iterations")
    particles_per_dof: int = Field(20, ge=1, description="particles = this * h")
    max_particles: int = Field(300, ge=1, description="upper bound on the particle count")
    whole_space_fraction: float = Field(
        0.5,
        gt=0,
        le=1,
        description="optimise all DoF when more than this share of joints is labelled",
    )
    lambda_f: float = Field(80.0, description="lambda of g_F = lambda / Z_F, eq. (8)")
    gamma: float = Field(0.01, ge=0, description="weight of E_R, eq. (6)")
    diffusion_rad: float = Field(
        0.2,
        gt=0,
        description="std of the initial Gaussian diffusion of the angles, rad (the paper's "
        "'Gaussian kernel', its width not given)",
    )
    joint_diffusion_rad: float | None = Field(
        None,
        gt=0,
        description="std of a wider initial diffusion, rad, given to ONE labelled joint's "
        "angles (a joint drawn at random per particle, the root excepted) in "
        "joint_diffusion_fraction of the inner particles, the others at diffusion_rad: a lost "
        "limb lies far from both the local optimum and the prediction, and a wide diffusion "
        "of all h DoF at once spreads the particles too thin (not in the paper; e.g. 0.5); "
        "None, the default: diffusion_rad for all",
    )
    joint_diffusion_fraction: float = Field(
        0.5,
        ge=0,
        le=1,
        description="share of the inner initial particles that get joint_diffusion_rad",
    )
    render_scale: float = Field(
        0.25,
        gt=0,
        le=1,
        description="resolution of the silhouette renders of E_S, fraction of full",
    )
    render_min_body_px: float | None = Field(
        120.0,
        gt=0,
        description="E_S's render resolution is raised above render_scale (up to full) until "
        "the person's silhouette is this many grid pixels tall (median over the views), so "
        "that a forearm keeps a few grid pixels in small views (640 x 640); None: "
        "render_scale alone",
    )
    energy_mesh_vertices: int | None = Field(
        1000,
        ge=4,
        description="E_S of eq. (7) renders a copy of the template decimated to about this "
        "many vertices; None: the full template mesh (the paper)",
    )
    roi_margin_fraction: float | None = Field(
        0.25,
        ge=0,
        description="E_S is evaluated in a region of interest around the silhouette and the "
        "projected reference and predicted bodies, this fraction of the box's larger side "
        "wider on every side; None: the whole image (the paper)",
    )
    occlusion: Literal["labels", "depth", "render"] = Field(
        "labels",
        description="which model pixels outside the person's silhouette eq. (8)'s I_B leaves "
        "free as occluded (worker.vision.tracking.occlusion): 'labels', every pixel labelled "
        "as another person; 'depth', such a pixel only where another person's model (his "
        "surface at frame t) lies in front of the posed model there; 'render', every pixel "
        "where another person's model lies in front (the joint projection of all persons, "
        "the paper's B_c of Fig. 4(b)), labelled or not",
    )
    keypoint_weight: float = Field(
        100.0,
        ge=0,
        description="kappa of the keypoint term of eq. (9)'s fitness, E_S + gamma ||x - "
        "P(theta_hat)||^2 + kappa E_K, E_K the visibility-weighted mean squared distance of "
        "the learned landmarks from their projected joints over the person's projected size, "
        "truncated at local.keypoint_outlier_body (worker.vision.tracking.keypoint_energy; "
        "an arm 0.3 of the body off in every view makes E_K about 0.02, where E_S changes by "
        "a few units); 0: off (the paper has none)",
    )
    keypoint_misalignment_body: float | None = Field(
        0.1,
        gt=0,
        description="the keypoint test beside eq. (5): a limb whose elbow, wrist, knee or "
        "ankle landmark lies farther than this fraction of the person's projected size from "
        "its projected joint (median over at least two views) is misaligned; None: off (the "
        "paper has none)",
    )
    keypoint_test_replaces_contour: bool = Field(
        True,
        description="where the keypoint test can decide (its landmarks seen in at least two "
        "views), it alone says which limbs are misaligned, and eq. (5)'s contour test (and "
        "the coverage test) is not applied: on real silhouettes (clothes, a template that is "
        "not the person's shape) E_m exceeds E_bar for most limbs of a well-placed body, and "
        "the whole-space search then runs every frame without improving on the local "
        "optimum (docs/notes/learned.md); False: both tests (a limb either flags counts)",
    )
    occlusion_depth_margin_m: float = Field(
        0.0,
        ge=0,
        description="with occlusion 'depth' or 'render', another person's model counts as in "
        "front where it is less than this behind the posed model too, metres",
    )


class SurfaceRefinementSettings(BaseModel):
    """Sec. 4.2: Laplacian surface refinement eq. (10)-(11)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = True
    iterations: int = Field(
        8, ge=0, description="deformations per frame, correspondences recomputed"
    )
    alpha: float = Field(0.5, ge=0, description="weight of the image constraints of eq. (10)")
    blend_lambda: float = Field(0.1, ge=0, le=1, description="V = lambda V^r + (1 - lambda) V^p")
    carry: Literal["template", "accumulate"] = Field(
        "template",
        description="S^p of that blend: the template skinned at the frame's pose ('template'), "
        "or the skinned surface carried from the previous frame, so that the refinements "
        "accumulate ('accumulate'); worker.vision.tracking.tracker",
    )
    contour_search_px: float = Field(
        20.0, gt=0, description="largest contour distance used, pixels"
    )
    iterate_from: Literal["previous", "skinned"] = Field(
        "previous",
        description="each deformation starts from the previous one's result, the differential "
        "coordinates and weights taken there ('previous': the paper's 'several iterations of "
        "the deformation, using lower weights'), or every one solves eq. (10) anew from the "
        "skinned V^p ('skinned'); worker.vision.tracking.surface_refinement",
    )
    displacement: Literal["normal", "free"] = Field(
        "normal",
        description="unknowns of eq. (10): each vertex moves along its normal of V^p only "
        "('normal'), or anywhere ('free', V^r as the paper writes it); "
        "worker.vision.tracking.surface_refinement",
    )
    laplacian_unit_m: float = Field(
        1e-3,
        gt=0,
        description="length unit of the Laplacian term of eq. (10), metres (mm, as the paper)",
    )


class UnexplainedSettings(BaseModel):
    """Foreground no model part explains, and the limb chain that takes it
    (worker.vision.tracking.unexplained; not in the paper)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = Field(
        False,
        description="look for unexplained foreground after the local optimisation: a lost "
        "limb chain that can reach an unexplained volume is misaligned (eq. (5)'s labelling) "
        "and the particles of the global optimisation start from poses that reach into it. "
        "Off by default: it brings an isolated lost limb back, but in close contact it made "
        "the arms worse (docs/notes/rigs.md)",
    )
    margin_px: int = Field(
        3, ge=1, description="the model's projection is grown by this before U_c is cut, pixels"
    )
    min_view_fraction: float = Field(
        0.02, ge=0, description="a view counts when U_c holds this fraction of Z_F"
    )
    min_views: int = Field(2, ge=1, description="a voxel must be in U_c in this many views")
    min_own_fraction: float = Field(
        0.5,
        ge=0,
        le=1,
        description="a voxel must be in the person's own silhouette (not another person's "
        "pixels) in this fraction of the views it projects into",
    )
    voxel_m: float = Field(0.04, gt=0, description="voxel side of the unexplained volumes, m")
    reach_m: float = Field(
        0.6, ge=0, description="the voxel box is the model's box grown by this, metres"
    )
    min_model_distance_m: float = Field(
        0.08, ge=0, description="a voxel nearer than this to a model vertex is explained, m"
    )
    min_volume_m3: float = Field(
        0.0008, gt=0, description="unexplained volumes smaller than this are ignored, m^3"
    )
    reach_slack_m: float = Field(
        0.1, ge=0, description="a chain reaches a volume within its length plus this, metres"
    )
    hypotheses: int = Field(
        12, ge=1, description="reaching poses (inverse kinematics solves) per person-frame"
    )
    lost_limb_distance_m: float = Field(
        0.25,
        ge=0,
        description="a chain whose end joint is this near an unexplained volume is not lost "
        "and does not take it, metres",
    )
    particle_fraction: float = Field(
        0.5,
        ge=0,
        le=1,
        description="fraction of the initial particles started around the reaching poses",
    )


class RigSettings(BaseModel):
    """Which rig joints the pose leaves out (worker.vision.tracking.rig_dof)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    frozen: tuple[Literal["fingers", "eyes", "toes", "collars", "buttocks"], ...] = Field(
        ("fingers", "eyes", "toes", "collars", "buttocks"),
        description="kinds of rig joints (worker.vision.body.rig_joints.JOINT_KINDS, matched "
        "by name) kept at the template's pose relative to their parent, without DoF; () "
        "optimises every joint of the rig. Troupe's built-in human has none of them",
    )


class TrackingSettings(BaseModel):
    """All tracker settings of one run."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    local: LocalOptimisationSettings = LocalOptimisationSettings()
    global_: GlobalOptimisationSettings = Field(GlobalOptimisationSettings(), alias="global")
    refinement: SurfaceRefinementSettings = SurfaceRefinementSettings()
    silhouettes: SilhouetteSettings = SilhouetteSettings()
    rig: RigSettings = RigSettings()
    unexplained: UnexplainedSettings = UnexplainedSettings()
    skinning: str = Field("dqs", pattern="^(dqs|lbs)$", description="eq. (1) blending")
    pipeline: str = Field(
        "local+global",
        pattern="^(local\\+global|local|global)$",
        description="pose stages of Algorithm 1: local + global (the paper), local only, or "
        "global only (every frame, on the whole space; ablation of Fig. 10)",
    )
    seed: int = Field(0, description="random seed of the particle optimiser")
    processes: int = Field(
        AUTO_PROCESSES,
        ge=0,
        description="worker processes of a multi-person job: persons tracked in parallel "
        "(round-robin over the processes) and views segmented in parallel; 1: all in-process; "
        "0: one per person, at most two per core (the results are the same)",
    )

    def worker_processes(self, n_persons: int) -> int:
        """Processes a job of ``n_persons`` persons runs with (1: in-process)."""
        if n_persons <= 1:
            return 1
        if self.processes == AUTO_PROCESSES:
            return max(1, min(n_persons, PROCESSES_PER_CORE * available_cores()))
        return self.processes
