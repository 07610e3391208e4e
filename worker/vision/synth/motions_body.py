"""Turn a scripted body plan into poses: planted feet that step, legs by IK, trunk and arms.

A :class:`BodyPlan` gives, per frame, where the person stands (the point on the floor between
the feet, the heading), how the body leans and squats, and the angles of the trunk, head and
arms. :func:`realise` then

1. plans footsteps (:func:`plan_feet`): each foot stays planted until, at its next step slot,
   the place it should be (beside the stance centre, at the heading) has moved by more than
   :data:`STEP_THRESHOLD_M` or :data:`STEP_THRESHOLD_RAD`; it then swings there along a lifted
   arc. Slots alternate between the feet so that one foot is always on the floor.
2. sets the pelvis height so that both feet are within reach (:func:`pelvis_heights`),
3. solves both legs by point IK on the ankle, heel and toe of each foot
   (:mod:`worker.vision.synth.motions_ik`), warm-started frame to frame.

No foot slides while planted, and the feet rest flat on z = 0 (within the IK residual).
Arms that must reach a target (a hug, a push) are solved afterwards by :func:`reach`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import gaussian_filter1d, minimum_filter1d
from scipy.spatial.transform import Rotation

from worker.vision.body.skeleton import ROOT_DOF, Skeleton
from worker.vision.synth.motions_ik import PointIK
from worker.vision.synth.motions_pose import (
    HEEL_BACK_FRACTION,
    continuous_rotvec,
    root_twist,
    stature,
    yaw_rotation,
)

#: A planted foot steps when its wanted place moved by more than this (metres) ...
STEP_THRESHOLD_M = 0.04
#: ... or its wanted heading by more than this (radians).
STEP_THRESHOLD_RAD = np.deg2rad(8.0)
#: Default time between two steps of the same foot, seconds (a walking stride).
DEFAULT_STEP_PERIOD_S = 1.1
#: Fraction of the step period a foot spends in the air.
SWING_FRACTION = 0.4
#: Foot roll of a step: toe up at landing and heel up at push-off, radians, each growing with
#: the step length (radians per metre) up to its maximum.
LAND_PITCH_RAD = np.deg2rad(15.0)
LAND_PITCH_PER_M = np.deg2rad(35.0)
PUSH_OFF_PITCH_RAD = np.deg2rad(30.0)
PUSH_OFF_PITCH_PER_M = np.deg2rad(60.0)
#: Fractions of the step period: heel rise before lift-off, roll to flat after landing.
HEEL_RISE_FRACTION = 0.25
LAND_FLAT_FRACTION = 0.12
#: Highest lift of a swinging foot, metres, and lift per metre of step length.
MAX_LIFT_M = 0.09
LIFT_PER_STEP_M = 0.15
#: Legs are kept this fraction short of straight (keeps the knees soft and the IK reachable).
LEG_REACH_FRACTION = 0.985
#: IK weight of the ankle and heel of a planted foot relative to its toe: where the ankle's
#: range runs out (late stance) the heel lifts and the foot rolls over its toe.
HEEL_WEIGHT = 0.3
#: Knee (and elbow) angle the limb IK starts from at least, radians (a straight knee is
#: singular: the ankle cannot move along the leg).
MIN_START_KNEE_RAD = 0.2
#: Weight of the scripted position of an arm point that has no target (see :func:`reach`).
SWIVEL_HINT_WEIGHT = 0.15
#: A leg IK whose worst foot point misses by more than this (metres) is retried.
LEG_RETRY_ERROR_M = 0.01
#: Smoothing of the pelvis height, seconds (Gaussian sigma).
PELVIS_SMOOTHING_S = 0.08
#: Pull of leg and arm angles towards the previous frame in the IK, metres per radian.
LIMB_PRIOR_WEIGHT_M_PER_RAD = 0.004


def smootherstep(u: np.ndarray) -> np.ndarray:
    """Perlin's C2 ramp 6u^5 - 15u^4 + 10u^3 of u clipped to [0, 1]."""
    u = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)
    return u * u * u * (u * (6 * u - 15) + 10)


def _wrap(a: np.ndarray | float) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@dataclass
class BodyPlan:
    """A person's scripted motion, per frame (N frames at ``fps``).

    centre: (N, 2) metres, world xy of the point on the floor midway between the feet.
    yaw: (N,) radians, heading (0 faces +y, positive turns left, i.e. counter-clockwise).
    lean: (N,) radians, forward lean of the whole body about the ankles.
    tilt: (N,) radians, sideways lean to the person's right, about the ankles.
    squat: (N,) metres the pelvis is lowered below the height the legs allow.
    angles: dof name ("spine.0", "shoulder_l.1", ...) -> (N,) radians for trunk, head, arms.
    stance_width: metres between the ankle centres (default: the skeleton's hip width).
    step_period_s: seconds between two steps of one foot; step_offset_s: time of the first
        step slot of the right foot (the left one's is half a period later).
    """

    fps: float
    centre: np.ndarray
    yaw: np.ndarray
    lean: np.ndarray | None = None
    tilt: np.ndarray | None = None
    squat: np.ndarray | None = None
    angles: dict[str, np.ndarray] = field(default_factory=dict)
    stance_width: float | None = None
    step_period_s: float = DEFAULT_STEP_PERIOD_S
    step_offset_s: float = 0.0

    def __post_init__(self) -> None:
        self.centre = np.asarray(self.centre, dtype=np.float64).reshape(-1, 2)
        n = len(self.centre)
        self.yaw = np.broadcast_to(np.asarray(self.yaw, dtype=np.float64), (n,)).copy()
        for name in ("lean", "tilt", "squat"):
            v = getattr(self, name)
            v = np.zeros(n) if v is None else np.broadcast_to(np.asarray(v, float), (n,)).copy()
            setattr(self, name, v)
        self.angles = {
            k: np.broadcast_to(np.asarray(v, float), (n,)).copy() for k, v in self.angles.items()
        }

    @property
    def n_frames(self) -> int:
        return len(self.centre)


@dataclass
class FeetTrack:
    """Per frame and foot (index 0 = left, 1 = right), world frame:

    ankle: (N, 2, 3) metres, ankle joint centre targets.
    yaw: (N, 2) radians, foot heading; pitch: (N, 2) radians, toe up positive.
    planted: (N, 2) bool, the foot is on the floor (it may roll on heel or toe).
    """

    ankle: np.ndarray
    yaw: np.ndarray
    pitch: np.ndarray
    planted: np.ndarray


@dataclass
class _Step:
    """One step of one foot: times (s), floor points (2,) and headings before and after."""

    lift_s: float
    land_s: float
    start: np.ndarray  # floor point (2,) of the ankle when flat, before and after
    goal: np.ndarray
    yaw0: float
    yaw1: float
    pitch0: float = 0.0  # foot roll at lift-off (heel up, < 0) and landing (toe up, > 0)
    pitch1: float = 0.0


def _foot_offsets(skeleton: Skeleton, stance_width: float | None) -> np.ndarray:
    """(2, 2) body-frame xy of the left and right ankles relative to the stance centre."""
    left = skeleton.positions[skeleton.index["ankle_l"]]
    right = skeleton.positions[skeleton.index["ankle_r"]]
    half = 0.5 * (right[0] - left[0]) if stance_width is None else 0.5 * stance_width
    return np.array([[-half, left[1]], [half, right[1]]])


def foot_local_points(skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """Heel and toe of a foot relative to its ankle joint, foot frame (x right, y toe-wards,
    z up), metres: (3,), (3,). Both lie on the floor in the reference pose."""
    H = stature(skeleton)
    j = skeleton.index["ankle_r"]
    a = skeleton.positions[j]
    tip = skeleton.joints[j].tip
    tip = a + [0.0, 0.12 * H, -a[2]] if tip is None else np.asarray(tip, float)
    return np.array([0.0, -HEEL_BACK_FRACTION * H, -a[2]]), np.array([0.0, tip[1] - a[1], -a[2]])


def _foot_rotation(yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """(..., 3, 3) foot frames: heading about z, then pitch about the foot's x (toe up > 0)."""
    c, s = np.cos(pitch), np.sin(pitch)
    P = np.zeros(np.shape(pitch) + (3, 3))
    P[..., 0, 0] = 1.0
    P[..., 1, 1], P[..., 1, 2] = c, -s
    P[..., 2, 1], P[..., 2, 2] = s, c
    return yaw_rotation(yaw) @ P


def _rolled_ankle(floor_xy, yaw, pitch, ankle_h, heel, toe) -> np.ndarray:
    """Ankle (..., 3) of a foot whose flat position is floor_xy, rolled by ``pitch`` about its
    heel (pitch > 0, toe up) or its toe (pitch < 0, heel up)."""
    flat = np.concatenate([floor_xy, np.full(np.shape(yaw) + (1,), ankle_h)], -1)
    Rz = yaw_rotation(yaw)
    R = _foot_rotation(yaw, pitch)
    pivot = np.where(np.asarray(pitch)[..., None] > 0, heel, toe)  # (..., 3) foot frame
    pivot_world = flat + np.einsum("...ab,...b->...a", Rz, pivot)
    return pivot_world - np.einsum("...ab,...b->...a", R, pivot)


def _plan_steps(
    plan: BodyPlan, offsets: np.ndarray, s: int
) -> tuple[list[_Step], np.ndarray, float]:
    """Steps of foot s, and its initial floor point and heading."""
    n, dt = plan.n_frames, 1.0 / plan.fps
    R = yaw_rotation(plan.yaw)[:, :2, :2]
    wanted = plan.centre + np.einsum("nab,b->na", R, offsets[s])
    # Before frame 0 the stance centre is extrapolated at its initial velocity, so that a
    # motion that starts on the move starts with the feet where its earlier steps put them.
    v0 = (plan.centre[min(1, n - 1)] - plan.centre[0]) * plan.fps
    w0 = _wrap(plan.yaw[min(1, n - 1)] - plan.yaw[0]) * plan.fps

    def wanted_at(t: float) -> tuple[np.ndarray, float]:
        if t >= 0:
            k = min(int(round(t / dt)), n - 1)
            return wanted[k].copy(), float(plan.yaw[k])
        heading = plan.yaw[0] + w0 * t
        return plan.centre[0] + v0 * t + yaw_rotation(heading)[:2, :2] @ offsets[s], heading

    T = plan.step_period_s
    swing = SWING_FRACTION * T
    # The slot before the first one may still be in the air at frame 0: start one earlier.
    first = (plan.step_offset_s + (0.5 * T if s == 0 else 0.0)) % T - T
    pos, heading = wanted_at(first - T + 0.5 * (swing + T))
    start_pos, start_heading = pos.copy(), heading
    steps: list[_Step] = []
    slot = first
    end = (n - 1) * dt
    while slot <= end:
        # Land where the foot should be in the middle of its next stance.
        goal, goal_yaw = wanted_at(slot + 0.5 * (swing + T))
        goal_yaw = heading + _wrap(goal_yaw - heading)
        if (
            np.linalg.norm(goal - pos) > STEP_THRESHOLD_M
            or abs(goal_yaw - heading) > STEP_THRESHOLD_RAD
        ):
            steps.append(_Step(slot, slot + swing, pos, goal, heading, goal_yaw))
            pos, heading = goal, goal_yaw
        slot += T
    return steps, start_pos, start_heading


def plan_feet(skeleton: Skeleton, plan: BodyPlan) -> FeetTrack:
    """Footsteps that follow the plan's stance centre and heading (see the module doc).

    A stepping foot rolls: it lands heel first (toe up by up to :data:`LAND_PITCH_RAD`), goes
    flat, and late in its stance lifts the heel (up to :data:`PUSH_OFF_PITCH_RAD`) before it
    leaves the floor from its toe; the roll scales with the step length.
    """
    n, dt = plan.n_frames, 1.0 / plan.fps
    times = np.arange(n) * dt
    offsets = _foot_offsets(skeleton, plan.stance_width)
    heel, toe = foot_local_points(skeleton)
    ankle_h = -heel[2]
    T = plan.step_period_s
    ankle = np.empty((n, 2, 3))
    yaw = np.empty((n, 2))
    pitch = np.zeros((n, 2))
    planted = np.ones((n, 2), dtype=bool)
    for s in (0, 1):
        steps, pos, heading = _plan_steps(plan, offsets, s)
        floor = np.tile(pos, (n, 1))
        head = np.full(n, heading)
        for st in steps:
            after = times >= st.land_s
            floor[after], head[after] = st.goal, st.yaw1
        for k, st in enumerate(steps):
            length = float(np.linalg.norm(st.goal - st.start))
            land = min(LAND_PITCH_RAD, LAND_PITCH_PER_M * length)
            push = min(PUSH_OFF_PITCH_RAD, PUSH_OFF_PITCH_PER_M * length)
            # Heel rise before the lift-off (within the stance before it).
            prev_land = steps[k - 1].land_s if k else -np.inf
            rise = min(HEEL_RISE_FRACTION * T, 0.5 * (st.lift_s - max(prev_land, st.lift_s - T)))
            m = (times >= st.lift_s - rise) & (times < st.lift_s)
            if rise > 0:
                pitch[m, s] += -push * smootherstep((times[m] - (st.lift_s - rise)) / rise)
            # Heel strike: toe up at landing, flat after LAND_FLAT_FRACTION of a period.
            nxt = steps[k + 1].lift_s if k + 1 < len(steps) else np.inf
            flat = min(LAND_FLAT_FRACTION * T, 0.5 * (nxt - st.land_s))
            m = (times >= st.land_s) & (times < st.land_s + flat)
            pitch[m, s] += land * (1 - smootherstep((times[m] - st.land_s) / flat))
            st.pitch0, st.pitch1 = -push, land
        ankle[:, s] = _rolled_ankle(floor, head, pitch[:, s], ankle_h, heel, toe)
        yaw[:, s] = head
        for st in steps:
            m = (times >= st.lift_s) & (times < st.land_s)
            if not m.any():
                continue
            u = (times[m] - st.lift_s) / (st.land_s - st.lift_s)
            a = smootherstep(u)[:, None]
            a0 = _rolled_ankle(
                st.start, np.float64(st.yaw0), np.float64(st.pitch0), ankle_h, heel, toe
            )
            a1 = _rolled_ankle(
                st.goal, np.float64(st.yaw1), np.float64(st.pitch1), ankle_h, heel, toe
            )
            length = float(np.linalg.norm(st.goal - st.start))
            lift = min(MAX_LIFT_M, 0.02 + LIFT_PER_STEP_M * length) * np.sin(np.pi * u) ** 2
            ankle[m, s] = (1 - a) * a0 + a * a1 + np.outer(lift, [0.0, 0.0, 1.0])
            yaw[m, s] = st.yaw0 + a[:, 0] * (st.yaw1 - st.yaw0)
            pitch[m, s] = st.pitch0 + a[:, 0] * (st.pitch1 - st.pitch0)
            planted[m, s] = False
    return FeetTrack(ankle, yaw, pitch, planted)


def _pelvis_rotation(plan: BodyPlan) -> np.ndarray:
    """(N, 3, 3): heading, then forward lean and sideways tilt in the body frame."""
    Rz = yaw_rotation(plan.yaw)
    assert plan.lean is not None and plan.tilt is not None  # __post_init__ fills them
    lean = Rotation.from_rotvec(np.outer(-plan.lean, [1.0, 0, 0])).as_matrix()
    tilt = Rotation.from_rotvec(np.outer(plan.tilt, [0, 1.0, 0])).as_matrix()
    return Rz @ lean @ tilt


def pelvis_heights(
    skeleton: Skeleton,
    plan: BodyPlan,
    feet: FeetTrack,
    rotations: np.ndarray,
    pelvis_xy: np.ndarray,
) -> np.ndarray:
    """Pelvis height per frame (N,) metres such that each leg reaches its ankle target with
    :data:`LEG_REACH_FRACTION` of its length, smoothed, minus ``plan.squat``."""
    sk = skeleton
    pelvis_ref = sk.positions[0]
    heights = []
    for s, side in enumerate(("l", "r")):
        hip = sk.positions[sk.index[f"hip_{side}"]]
        knee = sk.positions[sk.index[f"knee_{side}"]]
        ankle = sk.positions[sk.index[f"ankle_{side}"]]
        reach = LEG_REACH_FRACTION * (np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee))
        hip_off = np.einsum("nab,b->na", rotations, hip - pelvis_ref)  # hip relative to pelvis
        target = feet.ankle[:, s]
        d_xy = np.linalg.norm(pelvis_xy + hip_off[:, :2] - target[:, :2], axis=1)
        dz = np.sqrt(np.maximum(reach**2 - d_xy**2, 0.0))
        heights.append(target[:, 2] + dz - hip_off[:, 2])
    raw = np.minimum(*heights)
    sigma = PELVIS_SMOOTHING_S * plan.fps
    width = max(1, int(np.ceil(2 * sigma)) | 1)
    smooth = gaussian_filter1d(minimum_filter1d(raw, width, mode="nearest"), sigma, mode="nearest")
    return np.minimum(smooth, raw) - plan.squat


def realise(skeleton: Skeleton, plan: BodyPlan) -> np.ndarray:
    """Poses (N, D) for ``plan``: root from the stance centre, heading, lean and pelvis height;
    legs by IK onto the planned feet; trunk, head and arm angles from ``plan.angles``."""
    sk = skeleton
    feet = plan_feet(sk, plan)
    theta = _root_and_angles(sk, plan, feet)
    return _fit_legs(sk, theta, feet)


def _root_and_angles(sk: Skeleton, plan: BodyPlan, feet: FeetTrack) -> np.ndarray:
    """Poses (N, D), clamped to the joint limits: the root twist from the stance centre,
    heading, lean about the ankles and the pelvis height over the feet (metres, radians),
    and the scripted angles of ``plan.angles``; the legs are still at zero."""
    n = plan.n_frames
    R = _pelvis_rotation(plan)
    pelvis_ref = sk.positions[0]
    ankle_z = sk.positions[sk.index["ankle_l"], 2]
    # Lean about the ankles: the pelvis moves forward / sideways by its height above them.
    lever = pelvis_ref[2] - ankle_z
    assert plan.lean is not None and plan.tilt is not None  # __post_init__ fills them
    fwd = np.stack([-np.sin(plan.yaw), np.cos(plan.yaw)], 1)
    right = np.stack([np.cos(plan.yaw), np.sin(plan.yaw)], 1)
    pelvis_xy = (
        plan.centre
        + fwd * (lever * np.sin(plan.lean))[:, None]
        + right * (lever * np.sin(plan.tilt))[:, None]
    )
    z = pelvis_heights(sk, plan, feet, R, pelvis_xy)
    theta = np.zeros((n, sk.n_dof))
    names = sk.dof_names
    for name, values in plan.angles.items():
        theta[:, names.index(name)] = values
    prev_w = None
    for i in range(n):
        prev_w = continuous_rotvec(R[i], prev_w)
        theta[i, :ROOT_DOF] = root_twist(sk, R[i], np.array([*pelvis_xy[i], z[i]]), prev_w)
    return sk.clamp(theta)


def _fit_legs(sk: Skeleton, theta: np.ndarray, feet: FeetTrack) -> np.ndarray:
    """Hip, knee and ankle angles of every frame of theta (N, D) by IK of the ankle, heel
    and toe onto the planned feet (planted heels weighted HEEL_WEIGHT), warm-started from
    the previous frame's legs, with a retry from mid-range legs when the fit stays over
    LEG_RETRY_ERROR_M. Returns theta with the legs filled in."""
    n = theta.shape[0]
    heel, toe = foot_local_points(sk)
    joints, refs = [], []
    for side in ("l", "r"):
        j = sk.index[f"ankle_{side}"]
        a = sk.positions[j]
        joints += [j, j, j]
        refs += [a, a + heel, a + toe]
    ref_points = np.array(refs)
    free = np.zeros(sk.n_dof, dtype=bool)
    for side in ("l", "r"):
        for joint in ("hip", "knee", "ankle"):
            free[sk.dof_slices[sk.index[f"{joint}_{side}"]]] = True
    ik = PointIK(sk, joints, ref_points, free=free)
    knees = [sk.dof_slices[sk.index[f"knee_{side}"]].start for side in ("l", "r")]
    retry_pose = np.zeros(sk.n_dof)
    for side in ("l", "r"):
        retry_pose[sk.dof_slices[sk.index[f"hip_{side}"]].start] = 0.3
        retry_pose[sk.dof_slices[sk.index[f"knee_{side}"]].start] = 0.6
        retry_pose[sk.dof_slices[sk.index[f"ankle_{side}"]].start] = 0.2
    Rf = _foot_rotation(feet.yaw, feet.pitch)  # (N, 2, 3, 3)
    leg = np.zeros(sk.n_dof)
    for i in range(n):
        targets, weights = _foot_targets(feet, Rf, heel, toe, i)
        prior = theta[i].copy()
        prior[free] = leg[free]
        start = prior.copy()
        # A straight knee is a singular start (the ankle cannot move along the leg).
        start[knees] = np.maximum(start[knees], MIN_START_KNEE_RAD)
        res = ik.solve(
            targets, start, weights=weights, prior=prior, prior_weight=LIMB_PRIOR_WEIGHT_M_PER_RAD
        )
        if res.errors.max() > LEG_RETRY_ERROR_M:
            # Cold starts (frame 0) can stall far from the feet: retry from mid-range legs.
            retry = prior.copy()
            retry[free] = np.clip(retry_pose[free], sk.lower_limits[free], sk.upper_limits[free])
            again = ik.solve(
                targets,
                retry,
                weights=weights,
                prior=prior,
                prior_weight=LIMB_PRIOR_WEIGHT_M_PER_RAD,
            )
            if again.errors.max() < res.errors.max():
                res = again
        theta[i, free] = res.theta[free]
        leg = res.theta
    return theta


def _foot_targets(
    feet: FeetTrack, Rf: np.ndarray, heel: np.ndarray, toe: np.ndarray, i: int
) -> tuple[np.ndarray, np.ndarray]:
    """IK targets of frame i: ankle, heel and toe of both feet (6, 3) metres (Rf: (N, 2, 3,
    3) foot rotations; heel, toe: (3,) offsets from the ankle), and their weights (6,)."""
    targets = np.empty((6, 3))
    for s in (0, 1):
        a = feet.ankle[i, s]
        targets[3 * s : 3 * s + 3] = [a, a + Rf[i, s] @ heel, a + Rf[i, s] @ toe]
    weights = np.ones(6)
    for s in (0, 1):
        if feet.planted[i, s]:
            weights[3 * s : 3 * s + 2] = HEEL_WEIGHT
    return targets, weights


# --------------------------------------------------------------------------- arms
ARM_JOINTS = ("clavicle", "shoulder", "elbow", "wrist")


def arm_point_specs(skeleton: Skeleton, side: str) -> tuple[list[str], list[int], np.ndarray]:
    """IK points of one arm: names (elbow, wrist, hand), joints and reference positions."""
    sk = skeleton
    e, w = sk.index[f"elbow_{side}"], sk.index[f"wrist_{side}"]
    tip = sk.joints[w].tip
    return (
        [f"elbow_{side}", f"wrist_{side}", f"hand_{side}"],
        [e, w, w],
        np.array([sk.positions[e], sk.positions[w], np.asarray(tip, float)]),
    )


def arm_points(skeleton: Skeleton, theta: np.ndarray, side: str) -> np.ndarray:
    """Posed elbow, wrist and hand tip of one arm: (N, 3, 3) metres (frame, point, xyz)."""
    _, joints, refs = arm_point_specs(skeleton, side)
    T = skeleton.forward_kinematics(np.asarray(theta).reshape(-1, skeleton.n_dof))[:, joints]
    return np.einsum("npab,pb->npa", T[..., :3, :3], refs) + T[..., :3, 3]


def reach(
    skeleton: Skeleton,
    theta: np.ndarray,
    targets: Mapping[str, np.ndarray],
    weights: Mapping[str, np.ndarray],
    point_weights: Mapping[str, np.ndarray] | None = None,
) -> np.ndarray:
    """Move the arms towards targets, blending with their scripted pose.

    theta: (N, D) poses whose arms are the scripted (free) pose.
    targets: side ("l" / "r") -> (N, 3, 3) world targets of that arm's elbow, wrist and hand
        tip, metres.
    weights: side -> (N,) in [0, 1]: 0 keeps the scripted arm, 1 reaches the target; in between
        the targets are blended with the scripted arm's own points.
    point_weights: side -> (3,) IK weights of elbow, wrist and hand (default ones; 0 leaves
        that point to the solver).
    Returns (N, D): theta with clavicle, shoulder, elbow and wrist angles of those arms solved.
    """
    sk = skeleton
    out = np.array(theta, dtype=np.float64, copy=True)
    for side, tgt in targets.items():
        names, joints, refs = arm_point_specs(sk, side)
        free = np.zeros(sk.n_dof, dtype=bool)
        for j in ARM_JOINTS:
            free[sk.dof_slices[sk.index[f"{j}_{side}"]]] = True
        ik = PointIK(sk, joints, refs, free=free)
        elbow = sk.dof_slices[sk.index[f"elbow_{side}"]].start
        scripted = arm_points(sk, out, side)
        w = np.clip(np.asarray(weights[side], dtype=np.float64), 0.0, 1.0)
        pw = None if point_weights is None else point_weights.get(side)
        pw = np.ones(3) if pw is None else np.asarray(pw, dtype=np.float64)
        hint = pw <= 0.0
        pw_eff = np.where(hint, SWIVEL_HINT_WEIGHT, pw)
        prev = None
        for i in range(len(out)):
            if w[i] <= 0.0:
                prev = None
                continue
            Y = (1 - w[i]) * scripted[i] + w[i] * np.asarray(tgt[i])
            # A point left to the solver is pulled weakly to where the script has it, which
            # settles the arm's swivel about the shoulder-wrist line.
            Y[hint] = scripted[i][hint]
            start = out[i].copy()
            if prev is not None:
                start[free] = prev[free]
            # A straight elbow is a singular start, like a straight knee.
            start[elbow] = max(start[elbow], MIN_START_KNEE_RAD)
            res = ik.solve(
                Y, start, weights=pw_eff, prior=start, prior_weight=LIMB_PRIOR_WEIGHT_M_PER_RAD
            )
            out[i, free] = res.theta[free]
            prev = res.theta
    return out
