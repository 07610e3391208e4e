"""Retarget BVH motion capture onto a twist skeleton (e.g. Troupe's 39-DoF human).

Method (written here because no library retargets onto our twist chain):

1. Axes: the BVH world (``up="y"``: x, y up, z) is turned into ours (z up) by a proper rotation,
   (x, y, z) -> (x, -z, y), so handedness, and with it the performer's left and right, are kept:
   a BVH ``l...`` joint (the performer's left) drives our ``..._l`` joint.
2. Time: the take is resampled at ``fps`` by linear interpolation of joint positions (and slerp
   of the two rotations used below); past its end it plays backwards (ping-pong).
3. Scale: a body is scaled by s = (our leg length) / (the BVH leg length), i.e. to the target
   stature; the root's horizontal path by ``placement_scale`` (s by default) about ``pivot``,
   which lands at ``world_offset``. Several performers of one take keep their relative
   placement when they share pivot and placement scale (:func:`retarget_bvh_group`). The BVH
   floor is taken to be its height 0.
4. Targets with our proportions: our bones laid along the performer's bone directions from the
   hip midpoint outwards (the pelvis and the head follow the BVH joints' rotations); the
   performer's shoulders, for one, are much narrower than ours, so matching raw positions would
   bend our arms instead of transferring the motion.
5. Fit: per frame, point-target IK (:mod:`worker.vision.synth.motions_ik`), warm-started from the
   previous frame, joint limits as bounds, a weak pull towards the previous pose.

The fit residual (our posed points against the targets of step 4) and the raw distance to the
rescaled BVH joints (which also contains the proportion differences) are both reported.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d, median_filter
from scipy.spatial.transform import Rotation, Slerp

from worker.vision.body.skeleton import Skeleton
from worker.vision.synth.bvh import BvhMotion
from worker.vision.synth.motions_ik import PointIK
from worker.vision.synth.motions_pose import root_twist, stature

#: BVH world axes -> ours (z up), by the BVH's up axis. Both are proper rotations.
AXES_TO_Z_UP: dict[str, np.ndarray] = {
    "y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
    "z": np.eye(3),
}

#: Our points -> BVH joints for the SecondLife / Poser skeleton of the CMU BVH conversion.
#: A tuple means the mean of those joints; "name:end" is the joint's End Site. "pelvis" and
#: "head" name the BVH joints whose rotations drive our pelvis and head.
SECONDLIFE_JOINT_MAP: dict[str, str | tuple[str, ...]] = {
    "pelvis": "hip",
    "hip_l": "lThigh",
    "hip_r": "rThigh",
    "spine": "abdomen",
    "chest": "chest",
    "neck": ("neck", "head"),
    "head": "head",
    "clavicle_l": "lCollar",
    "shoulder_l": "lShldr",
    "elbow_l": "lForeArm",
    "wrist_l": "lHand",
    "hand_l": "lMid1",
    "clavicle_r": "rCollar",
    "shoulder_r": "rShldr",
    "elbow_r": "rForeArm",
    "wrist_r": "rHand",
    "hand_r": "rMid1",
    "knee_l": "lShin",
    "ankle_l": "lFoot",
    "toe_l": "lFoot:end",
    "knee_r": "rShin",
    "ankle_r": "rFoot",
    "toe_r": "rFoot:end",
}

#: Our fitted points: (name, joint whose bone carries it, where: "joint" = the joint centre,
#: "tip" = the bone tip, "face" = a point in front of the face), and the point each one hangs
#: from in the target chain (None: placed rigidly with the pelvis or the head).
_POINTS: tuple[tuple[str, str, str, str | None], ...] = (
    ("pelvis", "pelvis", "joint", None),
    ("hip_l", "hip_l", "joint", None),
    ("hip_r", "hip_r", "joint", None),
    ("spine", "spine", "joint", None),
    ("chest", "chest", "joint", "spine"),
    ("neck", "neck", "joint", "chest"),
    ("head_top", "neck", "tip", None),
    ("face", "neck", "face", None),
    ("clavicle_l", "clavicle_l", "joint", "chest"),
    ("shoulder_l", "shoulder_l", "joint", "clavicle_l"),
    ("elbow_l", "elbow_l", "joint", "shoulder_l"),
    ("wrist_l", "wrist_l", "joint", "elbow_l"),
    ("hand_l", "wrist_l", "tip", "wrist_l"),
    ("clavicle_r", "clavicle_r", "joint", "chest"),
    ("shoulder_r", "shoulder_r", "joint", "clavicle_r"),
    ("elbow_r", "elbow_r", "joint", "shoulder_r"),
    ("wrist_r", "wrist_r", "joint", "elbow_r"),
    ("hand_r", "wrist_r", "tip", "wrist_r"),
    ("knee_l", "knee_l", "joint", "hip_l"),
    ("ankle_l", "ankle_l", "joint", "knee_l"),
    ("toe_l", "ankle_l", "tip", "ankle_l"),
    ("knee_r", "knee_r", "joint", "hip_r"),
    ("ankle_r", "ankle_r", "joint", "knee_r"),
    ("toe_r", "ankle_r", "tip", "ankle_r"),
)
_PELVIS_GROUP = ("pelvis", "hip_l", "hip_r", "spine")
_HEAD_GROUP = ("head_top", "face")
#: The face point: forward and up of the neck joint, fractions of stature.
FACE_FORWARD_FRACTION = 0.06
FACE_UP_FRACTION = 0.06
#: Pull of each joint angle towards the previous frame, metres per radian.
RETARGET_PRIOR_WEIGHT_M_PER_RAD = 0.01
#: Mocap clean-up before resampling: a running median over this window (seconds) removes
#: short spikes, then a Gaussian of this sigma (seconds) smooths jitter (cut-off ~ 8 Hz).
DESPIKE_WINDOW_S = 0.05
SMOOTHING_SIGMA_S = 0.02
#: Solver evaluations for the first frame (cold start) and the following ones.
FIRST_FRAME_EVALUATIONS = 400
NEXT_FRAME_EVALUATIONS = 100


class RetargetError(ValueError):
    """The BVH skeleton lacks a mapped joint, or an argument is out of range."""


@dataclass
class RetargetResult:
    """Output of :func:`fit_retarget`.

    theta: (F, D) poses of the target skeleton per output frame.
    times_s: (F,) source time of each output frame, seconds.
    point_names: (P,) names of the fitted points (our joints and bone tips).
    targets: (F, P, 3) metres, world frame: the targets of step 4 (module doc).
    fit_errors: (F, P) metres: |our posed point - target|.
    raw_joints: (M,) names of our joints with a BVH counterpart (mean of the mapped joints).
    raw_errors: (F, M) metres: |our joint - the rescaled BVH joint| (contains proportion
        differences between the two skeletons).
    scale: body scale factor applied to the BVH (metres per file unit).
    """

    theta: np.ndarray
    times_s: np.ndarray
    point_names: list[str]
    targets: np.ndarray
    fit_errors: np.ndarray
    raw_joints: list[str]
    raw_errors: np.ndarray
    scale: float

    @property
    def mean_fit_error_m(self) -> float:
        return float(self.fit_errors.mean())

    @property
    def mean_raw_error_m(self) -> float:
        return float(self.raw_errors.mean())


# --------------------------------------------------------------------------- source sampling
def _clean(series: np.ndarray, frame_time_s: float, despike_s: float, sigma_s: float) -> np.ndarray:
    """Running median then Gaussian along axis 0 of (F, ...) samples at ``frame_time_s``."""
    out = series
    n = int(round(despike_s / frame_time_s)) | 1  # odd window, frames
    if n > 1 and len(out) > n:
        out = median_filter(out, size=(n,) + (1,) * (out.ndim - 1), mode="nearest")
    if sigma_s > 0 and len(out) > 1:
        out = gaussian_filter1d(out, sigma_s / frame_time_s, axis=0, mode="nearest")
    return out


def _nearest_rotation(M: np.ndarray) -> np.ndarray:
    """Closest rotations (..., 3, 3) to matrices M (SVD projection)."""
    U, _, Vt = np.linalg.svd(M)
    D = np.ones(M.shape[:-1])
    D[..., -1] = np.sign(np.linalg.det(U @ Vt))
    return (U * D[..., None, :]) @ Vt


class _Source:
    """BVH points (in our axes, file units) and joint rotations, cleaned and resampled."""

    def __init__(
        self,
        motion: BvhMotion,
        up: str,
        joint_map: Mapping,
        despike_s: float = DESPIKE_WINDOW_S,
        sigma_s: float = SMOOTHING_SIGMA_S,
    ):
        if up not in AXES_TO_Z_UP:
            raise RetargetError(f"up must be one of {sorted(AXES_TO_Z_UP)}, got {up!r}")
        self.motion = motion
        self.A = AXES_TO_Z_UP[up]
        sk = motion.skeleton
        G = motion.global_transforms()
        rest = BvhMotion(sk, motion.frame_time_s, np.zeros((1, sk.n_channels))).global_transforms()
        self.columns: dict[str, int] = {}
        pos: list[np.ndarray] = []
        rest_pos: list[np.ndarray] = []
        for key in (k for k in joint_map if k not in ("pelvis", "head")):
            names = joint_map[key]
            names = (names,) if isinstance(names, str) else tuple(names)
            p = np.zeros((motion.n_frames, 3))
            q = np.zeros(3)
            for name in names:
                joint, _, end = name.partition(":")
                try:
                    j = sk.index(joint)
                except KeyError:
                    raise RetargetError(
                        f"BVH has no joint {joint!r} (mapped to our {key!r})"
                    ) from None
                if end:
                    if j not in sk.end_sites:
                        raise RetargetError(f"BVH joint {joint!r} has no End Site")
                    off = sk.end_sites[j]
                    p += np.einsum("fab,b->fa", G[:, j, :3, :3], off) + G[:, j, :3, 3]
                    q += rest[0, j, :3, :3] @ off + rest[0, j, :3, 3]
                else:
                    p += G[:, j, :3, 3]
                    q += rest[0, j, :3, 3]
            self.columns[key] = len(pos)
            pos.append(p / len(names))
            rest_pos.append(q / len(names))
        dt = motion.frame_time_s
        self.positions = _clean(np.stack(pos, axis=1) @ self.A.T, dt, despike_s, sigma_s)
        self.rest_positions = np.array(rest_pos) @ self.A.T
        self.rotation_joints = {}
        for key in ("pelvis", "head"):
            name = joint_map.get(key)
            if not isinstance(name, str):
                raise RetargetError(f"joint_map[{key!r}] must name one BVH joint")
            try:
                self.rotation_joints[key] = sk.index(name)
            except KeyError:
                raise RetargetError(f"BVH has no joint {name!r} (mapped to our {key!r})") from None
        self.root_positions = _clean(G[:, 0, :3, 3] @ self.A.T, dt, despike_s, sigma_s)
        # World-frame rotation of each driving joint relative to its rest: A G(t) G_rest^T A^T,
        # cleaned entry-wise and projected back onto rotations.
        self.rotations = {
            key: _nearest_rotation(
                _clean(
                    self.A @ G[:, j, :3, :3] @ rest[0, j, :3, :3].T @ self.A.T,
                    dt,
                    despike_s,
                    sigma_s,
                )
            )
            for key, j in self.rotation_joints.items()
        }
        self.times = np.arange(motion.n_frames) * motion.frame_time_s

    def rest_body_frame(self) -> np.ndarray:
        """(3, 3) columns = the performer's right, forward and up in the BVH rest pose."""
        c, P = self.columns, self.rest_positions
        right = P[c["hip_r"]] - P[c["hip_l"]]
        up = P[c["neck"]] - 0.5 * (P[c["hip_r"]] + P[c["hip_l"]])
        right /= np.linalg.norm(right)
        up -= right * (up @ right)
        up /= np.linalg.norm(up)
        return np.stack([right, np.cross(up, right), up], axis=1)

    def sample(self, times: np.ndarray):
        """Positions (N, P, 3), root positions (N, 3) and rotations {key: (N, 3, 3)} at times."""
        t = np.clip(times, self.times[0], self.times[-1])
        f = np.interp(t, self.times, np.arange(len(self.times)))
        i0 = np.floor(f).astype(int).clip(0, len(self.times) - 2)
        a = (f - i0)[:, None, None]
        pos = (1 - a) * self.positions[i0] + a * self.positions[i0 + 1]
        root = (1 - a[:, 0]) * self.root_positions[i0] + a[:, 0] * self.root_positions[i0 + 1]
        rots = {
            k: Slerp(self.times, Rotation.from_matrix(R))(t).as_matrix()
            for k, R in self.rotations.items()
        }
        return pos, root, rots


def ping_pong_times(times: np.ndarray, duration: float) -> np.ndarray:
    """Fold times (seconds) into [0, duration]: forwards, then backwards, and so on."""
    if duration <= 0:
        return np.zeros_like(times)
    period = 2 * duration
    u = np.mod(times, period)
    return np.where(u <= duration, u, period - u)


def _leg_length(points: Mapping[str, np.ndarray]) -> float:
    total = 0.0
    for s in ("l", "r"):
        total += np.linalg.norm(points[f"knee_{s}"] - points[f"hip_{s}"])
        total += np.linalg.norm(points[f"ankle_{s}"] - points[f"knee_{s}"])
    return total / 2


def _our_points(skeleton: Skeleton) -> tuple[list[str], np.ndarray, np.ndarray, dict]:
    H = stature(skeleton)
    names, joints, ref_list = [], [], []
    for name, joint, where, _ in _POINTS:
        j = skeleton.index[joint]
        if where == "joint":
            ref = skeleton.positions[j]
        elif where == "tip":
            ref = skeleton.joints[j].tip
        else:
            ref = skeleton.positions[j] + H * np.array(
                [0.0, FACE_FORWARD_FRACTION, FACE_UP_FRACTION]
            )
        names.append(name)
        joints.append(j)
        ref_list.append(np.asarray(ref, dtype=np.float64))
    refs = np.array(ref_list)
    return names, np.array(joints), refs, dict(zip(names, refs, strict=True))


def source_leg_length(motion: BvhMotion, joint_map: Mapping | None = None, up: str = "y") -> float:
    """Mean hip-knee-ankle length of the BVH skeleton, file units."""
    src = _Source(motion, up, SECONDLIFE_JOINT_MAP if joint_map is None else joint_map)
    return _leg_length({k: src.rest_positions[c] for k, c in src.columns.items()})


def estimate_source_height(
    motion: BvhMotion, skeleton: Skeleton, joint_map: Mapping | None = None, up: str = "y"
) -> float:
    """Stature of the performer (file units), assuming our skeleton's leg-to-stature ratio."""
    _, _, _, ref = _our_points(skeleton)
    return source_leg_length(motion, joint_map, up) * stature(skeleton) / _leg_length(ref)


# --------------------------------------------------------------------------- fitting
def fit_retarget(
    motion: BvhMotion,
    skeleton: Skeleton,
    *,
    target_height_m: float | None = None,
    fps: float,
    up: str = "y",
    joint_map: Mapping | None = None,
    world_offset: np.ndarray | None = None,
    source_height: float | None = None,
    pivot: np.ndarray | None = None,
    placement_scale: float | None = None,
    start_s: float = 0.0,
    n_frames: int | None = None,
) -> RetargetResult:
    """Retarget ``motion`` onto ``skeleton`` (see the module doc for the method).

    target_height_m: stature the performer is scaled to, metres (default: the skeleton's).
    fps: output frame rate, frames per second. start_s: source time of output frame 0.
    n_frames: output frames (default: to the end of the take, no ping-pong).
    source_height: performer's stature in file units (default: from the leg length).
    pivot: (2,) or (3,) source point (our axes, file units; only x, y used) about which the
        root path is scaled (default: the root at ``start_s``); it lands at ``world_offset``
        (3,) metres (default: the origin). placement_scale: metres per file unit for the root
        path (default: the body scale).
    Returns a :class:`RetargetResult`; ``.theta`` is (n_frames, D).
    """
    joint_map = SECONDLIFE_JOINT_MAP if joint_map is None else dict(joint_map)
    if fps <= 0:
        raise RetargetError(f"fps must be positive, got {fps}")
    src = _Source(motion, up, joint_map)
    names, joints, refs, ref = _our_points(skeleton)
    H = stature(skeleton)
    target_height_m = H if target_height_m is None else float(target_height_m)
    if source_height is None:
        source_height = estimate_source_height(motion, skeleton, joint_map, up)
    scale = target_height_m / float(source_height)
    placement_scale = scale if placement_scale is None else float(placement_scale)

    if n_frames is None:
        n_frames = int(np.floor((motion.duration_s - start_s) * fps + 1e-9)) + 1
    if n_frames < 1:
        raise RetargetError(f"no frames to retarget (start {start_s} s, fps {fps})")
    times = ping_pong_times(start_s + np.arange(n_frames) / fps, motion.duration_s)
    pos, root, rots = src.sample(times)
    _, root0, _ = src.sample(np.array([ping_pong_times(np.array([start_s]), motion.duration_s)[0]]))
    pivot = root0[0] if pivot is None else np.asarray(pivot, dtype=np.float64)
    world = _scaled_positions(pos, root, pivot, world_offset, scale, placement_scale)
    Y, targets, R_pelvis = _bone_targets(src, world, rots, ref, names)
    theta, errors = _solve_frames(skeleton, joints, refs, Y, R_pelvis[0], targets["pelvis"][0])

    col = src.columns
    raw_names = [n for n in names if n in col and n in skeleton.index]
    P = skeleton.joint_positions(theta)
    raw = np.stack(
        [np.linalg.norm(P[:, skeleton.index[n]] - world[:, col[n]], axis=1) for n in raw_names], 1
    )
    return RetargetResult(theta, times, names, Y, errors, raw_names, raw, scale)


def _scaled_positions(
    pos: np.ndarray,
    root: np.ndarray,
    pivot: np.ndarray,
    world_offset: np.ndarray | None,
    scale: float,
    placement_scale: float,
) -> np.ndarray:
    """Step 3: the source positions pos (N, P', 3) file units scaled to metres about the root
    (N, 3), the root's horizontal path scaled by placement_scale about pivot and moved to
    world_offset (3,) metres. Returns (N, P', 3) metres."""
    pivot_h = np.array([pivot[0], pivot[1], 0.0])
    offset = np.zeros(3) if world_offset is None else np.asarray(world_offset, dtype=np.float64)
    root_h = root * [1.0, 1.0, 0.0]
    world = (
        scale * (pos - root_h[:, None]) + (placement_scale * (root_h - pivot_h) + offset)[:, None]
    )
    return world


def _bone_targets(
    src: _Source,
    world: np.ndarray,
    rots: dict[str, np.ndarray],
    ref: dict[str, np.ndarray],
    names: list[str],
) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """Step 4: IK targets along the performer's bone directions with our bone lengths; the
    pelvis and head groups follow the performer's pelvis and head rotations.

    world: (N, P', 3) scaled source positions, metres; ref: our reference points, metres.
    Returns (Y (N, P, 3) metres in the order of names, the targets by name, the pelvis body
    axes (N, 3, 3) in the world).
    """
    col = src.columns

    def w(key: str) -> np.ndarray:
        return world[:, col[key]]

    rest_frame = src.rest_body_frame()
    R_pelvis = rots["pelvis"] @ rest_frame  # (N, 3, 3) body axes in the world
    R_head = rots["head"] @ rest_frame
    hips_ref = 0.5 * (ref["hip_l"] + ref["hip_r"])
    hips = 0.5 * (w("hip_l") + w("hip_r"))
    targets: dict[str, np.ndarray] = {}
    for name in _PELVIS_GROUP:
        targets[name] = hips + np.einsum("nab,b->na", R_pelvis, ref[name] - hips_ref)
    for name, _, _, parent in _POINTS:
        if parent is None and name in _HEAD_GROUP:
            targets[name] = targets["neck"] + np.einsum(
                "nab,b->na", R_head, ref[name] - ref["neck"]
            )
        elif parent is not None:
            d = w(name) - w(parent)
            d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
            targets[name] = targets[parent] + np.linalg.norm(ref[name] - ref[parent]) * d
    Y = np.stack([targets[n] for n in names], axis=1)  # (N, P, 3)
    return Y, targets, R_pelvis


def _solve_frames(
    skeleton: Skeleton,
    joints: np.ndarray,
    refs: np.ndarray,
    Y: np.ndarray,
    R_pelvis0: np.ndarray,
    pelvis0: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Step 5: per-frame IK of the targets Y (N, P, 3) metres, each frame warm-started from
    the previous one (frame 0 from the pelvis rotation R_pelvis0 (3, 3) and position pelvis0
    (3,) metres). Returns (theta (N, D), errors (N, P) metres)."""
    n_frames = Y.shape[0]
    ik = PointIK(skeleton, joints, refs)
    theta = np.zeros((n_frames, skeleton.n_dof))
    errors = np.zeros((n_frames, Y.shape[1]))
    prev = skeleton.zero_pose()
    prev[:6] = root_twist(skeleton, R_pelvis0, pelvis0)
    for i in range(n_frames):
        res = ik.solve(
            Y[i],
            prev,
            prior=prev if i else skeleton.zero_pose(),
            prior_weight=RETARGET_PRIOR_WEIGHT_M_PER_RAD,
            max_evaluations=NEXT_FRAME_EVALUATIONS if i else FIRST_FRAME_EVALUATIONS,
        )
        theta[i], errors[i] = res.theta, res.errors
        prev = res.theta
    return theta, errors


def retarget_bvh(
    motion: BvhMotion,
    skeleton: Skeleton,
    *,
    target_height_m: float | None = None,
    fps: float,
    up: str = "y",
    joint_map: Mapping | None = None,
    world_offset: np.ndarray | None = None,
    source_height: float | None = None,
    **options,
) -> np.ndarray:
    """Poses (F', D) of ``skeleton`` that replay ``motion`` at ``fps``: :func:`fit_retarget`."""
    return fit_retarget(
        motion,
        skeleton,
        target_height_m=target_height_m,
        fps=fps,
        up=up,
        joint_map=joint_map,
        world_offset=world_offset,
        source_height=source_height,
        **options,
    ).theta


def retarget_bvh_group(
    motions: Sequence[BvhMotion],
    skeletons: Sequence[Skeleton],
    *,
    fps: float,
    n_frames: int | None = None,
    start_s: float = 0.0,
    up: str = "y",
    joint_map: Mapping | None = None,
    world_offset: np.ndarray | None = None,
) -> list[RetargetResult]:
    """Retarget performers of one take (one shared BVH world) together.

    Each body is scaled to its skeleton's stature; the root paths all by the mean of those
    scales about the midpoint of the performers' roots at ``start_s``, which lands at
    ``world_offset`` (default: the origin), so their relative placement is kept.
    """
    if len(motions) != len(skeletons) or not motions:
        raise RetargetError(f"{len(motions)} motions for {len(skeletons)} skeletons")
    joint_map = SECONDLIFE_JOINT_MAP if joint_map is None else joint_map
    scales, roots = [], []
    for m, sk in zip(motions, skeletons, strict=True):
        scales.append(stature(sk) / estimate_source_height(m, sk, joint_map, up))
        src = _Source(m, up, joint_map)
        t0 = ping_pong_times(np.array([start_s]), m.duration_s)
        roots.append(src.sample(t0)[1][0])
    pivot = np.mean(roots, axis=0)
    placement = float(np.mean(scales))
    if n_frames is None:
        n_frames = min(int(np.floor((m.duration_s - start_s) * fps + 1e-9)) + 1 for m in motions)
    return [
        fit_retarget(
            m,
            sk,
            fps=fps,
            up=up,
            joint_map=joint_map,
            world_offset=world_offset,
            pivot=pivot,
            placement_scale=placement,
            start_s=start_s,
            n_frames=n_frames,
        )
        for m, sk in zip(motions, skeletons, strict=True)
    ]
