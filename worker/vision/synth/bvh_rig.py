"""Persons on a BVH file's own skeleton: a studio rig, not Troupe's 39-DoF human.

For ``troupe synth --rig bvh`` the performers keep the take's skeleton unretargeted (the 43
joints of the CMU SecondLife conversion for the salsa clips), and their body is a mesh built
from that skeleton's bone lengths, not the parametric human of worker.vision.body.human_mesh:

1. Skeleton (:func:`bvh_skeleton`): one Joint per BVH joint at its rest-pose position (all
   rotations zero), BVH world axes turned into ours (z up) by the proper rotation A of
   worker.vision.synth.retarget.AXES_TO_Z_UP; joint frames are the world's; every non-root joint
   has its rotation channels as axes, in file order (A @ e_z, A @ e_x, A @ e_y for ``Zrotation
   Xrotation Yrotation``), so that prod_k exp(theta_k xi_k) is exactly the file's intrinsic
   Euler rotation A R_bvh A^T about the joint; the root (0 DoF) moves by the root twist.
2. Motion (:func:`bvh_thetas`): the take resampled at the bundle's frame rate (slerp of each
   joint's local rotation, linear root position); theta = the file's Euler angles (radians) and
   the root twist log(G_root(t) G_root(rest)^-1). Joint positions are those of the file (metres,
   as in the ``*_scaled.bvh`` clips), exactly.
3. Body (:func:`bone_body_mesh`): a smooth union (polynomial smooth minimum, Quilez) of tapered
   capsules along the bones and ellipsoids for pelvis, chest and head, sized by the bone lengths,
   meshed by marching cubes (scikit-image) at ``MESH_CELL_M``; skinned by bone heat
   (worker.vision.body.bone_heat). Parts: the human template's BODY_PARTS, by each vertex's
   dominant bone (:data:`PART_OF_BVH_JOINT`), so the clothing palettes apply.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from worker.vision.body.human_skeleton import BODY_PARTS
from worker.vision.body.skeleton import ROOT_DOF, Joint, Skeleton
from worker.vision.body.template import BodyTemplate
from worker.vision.body.twists import log_twist, rigid_transform
from worker.vision.synth.bvh import BvhMotion
from worker.vision.synth.retarget import AXES_TO_Z_UP, ping_pong_times

#: Marching-cubes cell of the bone body mesh, metres (about 6-7k vertices for an adult).
MESH_CELL_M = 0.02
#: Blend radius of the smooth union of the body's primitives, metres.
BLEND_M = 0.035
#: Head top above the head joint, as a fraction of the head joint's height.
HEAD_TOP = 0.09
#: Rotation channel name -> axis letter (BVH).
_AXIS = {"Xrotation": 0, "Yrotation": 1, "Zrotation": 2}

#: Body part (worker.vision.body.human_skeleton.BODY_PARTS) of the bones of the SecondLife /
#: Poser skeleton, by name without its side prefix; others are "torso".
PART_OF_BVH_JOINT: dict[str, str] = {
    "hip": "pelvis",
    "Buttock": "pelvis",
    "abdomen": "torso",
    "chest": "torso",
    "Collar": "torso",
    "neck": "head",
    "head": "head",
    "Eye": "head",
    "Shldr": "upper_arm",
    "ForeArm": "lower_arm",
    "Hand": "hand",
    "Thumb": "hand",
    "Index": "hand",
    "Mid": "hand",
    "Ring": "hand",
    "Pinky": "hand",
    "Thigh": "thigh",
    "Shin": "shank",
    "Foot": "foot",
}

#: Capsule radii (start, end) along the bone of each joint, metres, by name without side.
_BONE_RADII: dict[str, tuple[float, float]] = {
    "Shldr": (0.050, 0.042),
    "ForeArm": (0.040, 0.030),
    "Hand": (0.030, 0.024),
    "Thumb1": (0.014, 0.012),
    "Thumb2": (0.012, 0.010),
    "Thigh": (0.082, 0.056),
    "Shin": (0.054, 0.040),
    "Foot": (0.038, 0.032),
    "neck": (0.050, 0.048),
    "Collar": (0.060, 0.055),
}


def _part_key(name: str) -> str:
    """Joint name without its side prefix ("lShldr" -> "Shldr", "leftEye" -> "Eye")."""
    for prefix in ("left", "right", "l", "r"):
        if name.startswith(prefix) and len(name) > len(prefix) and name[len(prefix)].isupper():
            return name[len(prefix) :]
    return name


def part_of_joint(name: str) -> str:
    """BODY_PARTS name of a SecondLife joint, with its side ("lShldr" -> "upper_arm_l")."""
    key = _part_key(name)
    base = next((p for k, p in PART_OF_BVH_JOINT.items() if key.startswith(k)), "torso")
    if base in ("pelvis", "torso", "head"):
        return base
    side = "l" if name.startswith(("l", "left")) else "r"
    return f"{base}_{side}"


def bvh_skeleton(motion: BvhMotion, up: str = "y", scale: float = 1.0) -> Skeleton:
    """The file's skeleton in its rest pose (all channels zero except the root's height: the
    lowest rest joint or end site on z = 0), z up, file units times ``scale`` (metres); see the
    module docstring (1)."""
    sk = motion.skeleton
    A = AXES_TO_Z_UP[up]
    pos = np.zeros((sk.n_joints, 3))
    for j, p in enumerate(sk.parents):
        pos[j] = scale * sk.offsets[j] if p < 0 else pos[p] + scale * sk.offsets[j]
    tips = {j: pos[j] + scale * off for j, off in sk.end_sites.items()}
    world = pos @ A.T
    lowest = min(world[:, 2].min(), min((A @ t)[2] for t in tips.values()) if tips else 0.0)
    shift = np.array([0.0, 0.0, -lowest])
    joints = []
    for j, name in enumerate(sk.names):
        axes = (
            np.zeros((0, 3))
            if sk.parents[j] < 0
            else np.array([A[:, _AXIS[c]] for c in sk.channels[j] if c in _AXIS]).reshape(-1, 3)
        )
        tip = A @ tips[j] + shift if j in tips else None
        joints.append(Joint(name, int(sk.parents[j]), world[j] + shift, np.eye(3), axes, tip=tip))
    return Skeleton(joints)


def bvh_thetas(
    motion: BvhMotion,
    skeleton: Skeleton,
    times_s: np.ndarray,
    up: str = "y",
    offset_m: np.ndarray | None = None,
    scale: float = 1.0,
) -> np.ndarray:
    """Theta (N, D) of ``skeleton`` (from :func:`bvh_skeleton` of the same file and ``scale``)
    at the take's times ``times_s`` (seconds, within the take), the root's file position times
    ``scale`` and moved by ``offset_m`` (3,), metres, in our frame; see the module docstring
    (2)."""
    sk = motion.skeleton
    A = AXES_TO_Z_UP[up]
    local = motion.local_transforms()  # (F, J, 4, 4), file frame
    t_file = np.arange(motion.n_frames) * motion.frame_time_s
    times_s = np.clip(np.asarray(times_s, dtype=np.float64), 0.0, t_file[-1])
    out = np.zeros((len(times_s), skeleton.n_dof))
    for j in range(sk.n_joints):
        rot = Slerp(t_file, Rotation.from_matrix(local[:, j, :3, :3]))(times_s)
        if sk.parents[j] < 0:
            p = np.stack([np.interp(times_s, t_file, local[:, j, k, 3]) for k in range(3)], 1)
            R = A @ rot.as_matrix() @ A.T
            p_ours = scale * p @ A.T + (0.0 if offset_m is None else offset_m)
            rest = skeleton.positions[j]
            # T = [R, p] o [I, -rest]: carries the rest root to its posed frame.
            T = rigid_transform(R, p_ours - np.einsum("nab,b->na", R, rest))
            out[:, :ROOT_DOF] = log_twist(T)
            continue
        letters = "".join("XYZ"[_AXIS[c]] for c in sk.channels[j] if c in _AXIS)
        if letters:
            out[:, skeleton.dof_slices[j]] = rot.as_euler(letters, degrees=False)
    return out


def take_times(motion: BvhMotion, n_frames: int, fps: float, start_s: float) -> np.ndarray:
    """(n_frames,) take times, seconds, from ``start_s`` at ``fps``, played backwards past the
    take's end (ping-pong, as worker.vision.synth.retarget)."""
    return ping_pong_times(start_s + np.arange(n_frames) / fps, motion.duration_s)


# --------------------------------------------------------------------------- body mesh
def _capsule_sdf(points: np.ndarray, a: np.ndarray, b: np.ndarray, ra: float, rb: float):
    """Signed distance (metres) of ``points`` (N, 3) to a capsule from a (radius ra) to b (rb),
    the radius interpolated along the segment (a cone-ish capsule, exact enough for meshing)."""
    ab = b - a
    L2 = float(ab @ ab)
    t = np.zeros(len(points)) if L2 < 1e-12 else np.clip((points - a) @ ab / L2, 0.0, 1.0)
    d = np.linalg.norm(points - (a + t[:, None] * ab), axis=1)
    return d - (ra + (rb - ra) * t)


def _ellipsoid_sdf(points: np.ndarray, centre: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Approximate signed distance (metres) to an axis-aligned ellipsoid (Quilez's bound)."""
    q = (points - centre) / radii
    k0 = np.linalg.norm(q, axis=1)
    k1 = np.linalg.norm(q / radii, axis=1)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-9)


def _smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum of two distances with blend radius k (metres)."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def _primitives(skeleton: Skeleton, girth: float) -> list:
    """The body's primitives: ("capsule", a, b, ra, rb) and ("ellipsoid", centre, radii)."""
    P = skeleton.positions
    idx = skeleton.index
    out: list = []
    seg = skeleton.bone_segments()
    for j, joint in enumerate(skeleton.joints):
        key = _part_key(joint.name)
        if key in _BONE_RADII:
            ra, rb = _BONE_RADII[key]
            out.append(("capsule", seg[j, 0], seg[j, 1], ra * girth, rb * girth))
        elif key.endswith(("1", "2")) and part_of_joint(joint.name).startswith("hand"):
            out.append(("capsule", seg[j, 0], seg[j, 1], 0.011 * girth, 0.009 * girth))
    # Hands: a palm between the wrist and the finger roots.
    for side in ("l", "r"):
        hand = idx.get(f"{side}Hand")
        kids = (
            [c for c in skeleton.children[hand] if "Thumb" not in skeleton.names[c]]
            if hand is not None
            else []
        )
        if kids:
            out.append(("capsule", P[hand], P[kids].mean(axis=0), 0.030 * girth, 0.026 * girth))
    hip, chest, neck, head = (idx.get(n) for n in ("hip", "chest", "neck", "head"))
    if hip is not None and chest is not None:
        buttocks = [c for c in skeleton.children[hip] if "Buttock" in skeleton.names[c]]
        width = np.ptp(P[buttocks, 0]) if len(buttocks) == 2 else 0.14
        pelvis_c = P[hip] + np.array([0.0, 0.0, -0.03])
        out.append(("ellipsoid", pelvis_c, np.array([width / 2 + 0.08, 0.11, 0.13]) * girth))
        abdomen = idx.get("abdomen", hip)
        out.append(("ellipsoid", P[abdomen], np.array([0.15, 0.105, 0.14]) * girth))
        top = P[neck] if neck is not None else P[chest] + [0.0, 0.0, 0.2]
        chest_c = 0.5 * (P[chest] + top) + np.array([0.0, 0.0, -0.02])
        out.append(("ellipsoid", chest_c, np.array([0.175, 0.115, 0.16]) * girth))
    if head is not None:
        eyes = [c for c in skeleton.children[head] if "Eye" in skeleton.names[c]]
        centre = P[eyes].mean(axis=0) if eyes else P[head] + [0.0, 0.0, 0.08]
        centre = np.array([P[head, 0], 0.5 * (P[head, 1] + centre[1]), centre[2]])
        out.append(("ellipsoid", centre, np.array([0.078, 0.095, 0.11])))
    return out


def bone_body_mesh(skeleton: Skeleton, girth: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A closed body surface around ``skeleton``'s rest pose (module docstring, 3).

    girth: scale of the limb and trunk radii (1 = the sizes above). Returns vertices (V, 3)
    float64 metres and faces (F, 3) int64, counter-clockwise seen from outside.
    """
    from skimage.measure import marching_cubes

    prims = _primitives(skeleton, girth)
    pts = np.concatenate(
        [skeleton.positions] + [np.stack([p[1], p[2]]) for p in prims if p[0] == "capsule"]
    )
    lo, hi = pts.min(axis=0) - 0.25, pts.max(axis=0) + 0.25
    axes = [np.arange(lo[k], hi[k] + MESH_CELL_M, MESH_CELL_M) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    field = np.full(len(grid), np.inf)
    for p in prims:
        d = _capsule_sdf(grid, *p[1:]) if p[0] == "capsule" else _ellipsoid_sdf(grid, *p[1:])
        field = (
            np.minimum(field, d) if not np.isfinite(field).any() else _smooth_min(field, d, BLEND_M)
        )
    volume = field.reshape(*(len(a) for a in axes))
    verts, faces, _, _ = marching_cubes(volume, 0.0, spacing=(MESH_CELL_M,) * 3)
    verts = verts + lo
    faces = faces.astype(np.int64)  # counter-clockwise from outside: the field is < 0 inside
    # Keep the largest connected component (a finger tip may come off as an island).
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(verts)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    _, comp = connected_components(coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), (n, n)))
    keep = comp == np.bincount(comp).argmax()
    remap = np.cumsum(keep) - 1
    faces = remap[faces[keep[faces].all(axis=1)]]
    return np.asarray(verts[keep], np.float64), faces.astype(np.int64)


def rest_height_m(motion: BvhMotion, up: str = "y") -> float:
    """Stature of the file's rest skeleton, file units: the head joint's height above the
    lowest joint or end site plus a head of HEAD_TOP (a fraction of it)."""
    sk = bvh_skeleton(motion, up)
    head = sk.index.get("head", int(np.argmax(sk.positions[:, 2])))
    return float(sk.positions[head, 2]) * (1.0 + HEAD_TOP)


def bvh_template(
    motion: BvhMotion, name: str, *, scale: float = 1.0, girth: float = 1.0
) -> BodyTemplate:
    """A person on the file's own skeleton (module docstring) scaled by ``scale``: reference
    pose = the rest pose, weights by bone heat (rows sum to 1), parts = BODY_PARTS by dominant
    bone."""
    from worker.vision.body.bone_heat import bone_heat_weights

    skeleton = bvh_skeleton(motion, scale=scale)
    vertices, faces = bone_body_mesh(skeleton, girth)
    weights = np.asarray(
        bone_heat_weights(vertices, faces, skeleton.bone_segments(), as_dense=True), np.float64
    )
    part_of = np.array([BODY_PARTS.index(part_of_joint(n)) for n in skeleton.names], np.int64)
    return BodyTemplate(
        name=name,
        skeleton=skeleton,
        vertices=vertices,
        faces=faces,
        weights=weights,
        part_names=BODY_PARTS,
        vertex_parts=part_of[np.argmax(weights, axis=1)],
        metadata={"rig": "bvh", "height_m": float(np.ptp(vertices[:, 2]))},
    )


# --------------------------------------------------------------------------- the salsa pair
#: Where the rig bundles' playback of the salsa take starts, seconds: the partners hold
#: hands (wrists 8-25 cm apart) for about the first 8 frames at 25 fps, then turn apart.
RIG_SALSA_START_S = 4.6
#: Stature the take is scaled to (the leader's; the follower keeps its size relative to him).
RIG_STATURE_M = 1.76


def salsa_rig_persons(
    names: Sequence[str], n_frames: int, fps: float, girths: Sequence[float]
) -> tuple[list[BodyTemplate], list[np.ndarray]]:
    """The CMU salsa pair (worker.vision.synth.motions.SALSA_FILES; the leader alone for one
    name) on its own skeleton: templates (rest pose) and Theta (n_frames, D) per person. One
    scale for both (the leader to RIG_STATURE_M) keeps their contacts; the pair's mean root at
    the first frame is put over the origin and every person's median lowest foot point
    (joints and end sites) on z = 0."""
    from worker.vision.synth.motions import salsa_takes

    motions = salsa_takes(len(names))
    scale = RIG_STATURE_M / rest_height_m(motions[0])
    templates = [
        bvh_template(m, n, scale=scale, girth=g)
        for m, n, g in zip(motions, names, girths, strict=True)
    ]
    times = [take_times(m, n_frames, fps, RIG_SALSA_START_S) for m in motions]
    raw = [
        bvh_thetas(m, t.skeleton, ts, scale=scale)
        for m, t, ts in zip(motions, templates, times, strict=True)
    ]
    centre = np.mean(
        [t.skeleton.joint_positions(th[0])[0] for t, th in zip(templates, raw, strict=True)], axis=0
    )
    thetas = []
    for m, t, ts, th in zip(motions, templates, times, raw, strict=True):
        feet = [j for j, n in enumerate(t.skeleton.names) if "Foot" in n]
        low = np.median(t.skeleton.joint_positions(th)[:, feet, 2].min(axis=1))
        tips = _tip_heights(t.skeleton, th, feet)
        low = min(low, float(np.median(tips))) if tips.size else low
        offset = np.array([-centre[0], -centre[1], -low])
        thetas.append(bvh_thetas(m, t.skeleton, ts, scale=scale, offset_m=offset))
    return templates, thetas


def _tip_heights(skeleton: Skeleton, theta: np.ndarray, joints: list[int]) -> np.ndarray:
    """(N,) lowest posed end-site height (metres) of ``joints`` per frame, or empty."""
    with_tip = [j for j in joints if skeleton.joints[j].tip is not None]
    if not with_tip:
        return np.zeros(0)
    T = skeleton.forward_kinematics(theta)[:, with_tip]  # (N, k, 4, 4)
    tips = np.array([skeleton.joints[j].tip for j in with_tip])
    z = np.einsum("nkb,kb->nk", T[:, :, 2, :3], tips) + T[:, :, 2, 3]
    return z.min(axis=1)
