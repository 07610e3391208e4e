"""Persons on the Mixamo Xbot rig: the model's own 67 joints, mesh and skin, dancing the salsa take.

For ``troupe synth --rig xbot`` the performers are the Xbot model (a rigged glTF,
:data:`XBOT_FILE`, read by worker.vision.body.gltf_template) and the motion is the CMU salsa
take of worker.vision.synth.motions, carried over from the take's 43-joint SecondLife skeleton
(worker.vision.synth.bvh_rig) to the Mixamo one. The Xbot skeleton is kept as it is: no joint
is added, removed or moved.

1. Template (:func:`xbot_template`): the file's reference pose (its T-pose, which is also its
   bind pose), glTF's y-up world turned into ours (z up) by the proper rotation
   A = worker.vision.synth.retarget.AXES_TO_Z_UP["y"], scaled by one factor and stood with its
   lowest vertex on z = 0. Joint frames O_j = A times the rig's own joint rotations; every
   non-root joint has the three axes of its frame (x, y, z) as DoF, except the leaves that
   carry no skin weight (the eyes, ``HeadTop_End``, the fourth finger joints, ``Toe_End``),
   whose rotation moves nothing and which have none. Vertices, faces and weights are the
   file's; parts: the human template's BODY_PARTS by each vertex's dominant bone
   (:data:`PART_OF_MIXAMO_JOINT`), so the clothing palettes apply.
2. Joint map (:data:`BONE_MATCHES`): hip -> Hips, abdomen -> Spine, chest -> Spine1 and Spine2,
   neck -> Neck, head -> Head, l/rCollar -> Left/RightShoulder, Shldr -> Arm,
   ForeArm -> ForeArm, Hand -> Hand, Thigh -> UpLeg, Shin -> Leg, Foot -> Foot. Each match
   names the joints whose (mean) position ends the bone in each rig, so that a bone is the
   same body segment in both: e.g. the hand from the wrist to the mean of the four finger roots
   (thumb left out), the foot from the ankle to the toe base (Mixamo) or the foot's end site
   (BVH). Hips and Head have no bone end: their rotation is carried over as it is. The others
   (fingers, toes, eyes, the end joints) are not mapped.
3. Motion by bone directions, with the rest poses aligned (the intermediate-skeleton scheme of
   Monzani, Baerlocher, Boulic & Thalmann, "Using an intermediate skeleton and inverse
   kinematics for motion retargeting", Eurographics 2000; here without the IK stage). Let
   dR_b(t) be the BVH joint b's world rotation relative to its rest pose (the SecondLife rest
   pose has every joint frame equal to the world's, so dR_b(t) is the rotation of
   T_b(Theta(t)) of worker.vision.synth.bvh_rig), u_j the Xbot bone's rest direction and v_b
   the BVH bone's (both in our axes). C_j is the shortest rotation taking u_j to v_b (the
   rest-pose alignment: both rigs stand in a T-pose facing -y, so C_j is a few degrees). The
   Xbot joint's world rotation relative to its rest pose is

       D_j(t) = dR_b(t) C_j          (mapped joint with a bone end)
       D_j(t) = dR_b(t)              (Hips, Head)
       D_j(t) = D_parent(j)(t)       (unmapped: the rest local rotation)

   so that D_j(t) u_j = dR_b(t) v_b: every mapped bone points exactly where the BVH bone points,
   and its twist about the bone follows the BVH joint's. Theta: the root twist
   log([D_Hips(t), p(t) - D_Hips(t) q_Hips]), every other joint's angles the intrinsic x-y-z
   Euler angles of O_j^T D_parent^T D_j O_j (prod_k exp(theta_k xi_k) about the frame's axes,
   worker.vision.body.skeleton).
4. Root path: the Hips follow the BVH hip's displacement from its rest position, scaled by
   the leg length ratio s = (Xbot thigh + shin) / (BVH thigh + shin); the vertical by each
   person's own s, the horizontal by the leader's for both, so the partners keep their relative
   placement (worker.vision.synth.retarget, step 3). The pair's mean Hips at the first frame is
   put over the origin, and every person's median lowest foot point (the lowest vertex of
   the feet) on z = 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from worker.vision.body.human_skeleton import BODY_PARTS
from worker.vision.body.skeleton import ROOT_DOF, Joint, Skeleton
from worker.vision.body.template import BodyTemplate
from worker.vision.body.twists import log_twist, rigid_transform
from worker.vision.synth.bvh import BvhMotion
from worker.vision.synth.bvh_rig import (
    RIG_SALSA_START_S,
    RIG_STATURE_M,
    bvh_skeleton,
    bvh_thetas,
    take_times,
)
from worker.vision.synth.retarget import AXES_TO_Z_UP

#: The Xbot model under the test-data folder (no redistribution licence: ../shared/testdata).
XBOT_FILE = "beemsoft__webxr-handtracking-playground/public/src/demo/dance/models/gltf/Xbot.glb"
#: Name prefix of the Mixamo joints.
MIXAMO_PREFIX = "mixamorig:"
#: Size of the follower relative to the leader (the same model, scaled).
XBOT_FOLLOWER_SCALE = 0.93
#: A leaf joint whose skin weights sum (over all vertices) to less than this has no DoF.
DEAD_LEAF_WEIGHT = 1e-9
#: Bones shorter than this (metres or file units) have no direction.
MIN_BONE = 1e-9

#: Body part (worker.vision.body.human_skeleton.BODY_PARTS) of the Mixamo bones, by name
#: without prefix and side, first matching prefix wins.
PART_OF_MIXAMO_JOINT: tuple[tuple[str, str], ...] = (
    ("Hips", "pelvis"),
    ("Spine", "torso"),
    ("Shoulder", "torso"),
    ("Neck", "head"),
    ("Head", "head"),
    ("Eye", "head"),
    ("Hand", "hand"),
    ("ForeArm", "lower_arm"),
    ("Arm", "upper_arm"),
    ("UpLeg", "thigh"),
    ("Leg", "shank"),
    ("Foot", "foot"),
    ("Toe", "foot"),
)


@dataclass(frozen=True)
class BoneMatch:
    """One Xbot joint driven by one BVH joint (module docstring, 2).

    xbot, bvh: joint names (Mixamo without MIXAMO_PREFIX; SecondLife).
    xbot_end, bvh_end: joints whose mean position ends the bone ("name:end" = the BVH joint's
        end site); both empty: the rotation is carried over without alignment.
    """

    xbot: str
    bvh: str
    xbot_end: tuple[str, ...] = ()
    bvh_end: tuple[str, ...] = ()


def _sided() -> list[BoneMatch]:
    """The matches of the arms and legs, left then right (Mixamo Left/Right, SecondLife l/r)."""
    out = []
    for X, b in (("Left", "l"), ("Right", "r")):
        fingers_x = tuple(f"{X}Hand{f}1" for f in ("Index", "Middle", "Ring", "Pinky"))
        fingers_b = tuple(f"{b}{f}1" for f in ("Index", "Mid", "Ring", "Pinky"))
        out += [
            BoneMatch(f"{X}Shoulder", f"{b}Collar", (f"{X}Arm",), (f"{b}Shldr",)),
            BoneMatch(f"{X}Arm", f"{b}Shldr", (f"{X}ForeArm",), (f"{b}ForeArm",)),
            BoneMatch(f"{X}ForeArm", f"{b}ForeArm", (f"{X}Hand",), (f"{b}Hand",)),
            BoneMatch(f"{X}Hand", f"{b}Hand", fingers_x, fingers_b),
            BoneMatch(f"{X}UpLeg", f"{b}Thigh", (f"{X}Leg",), (f"{b}Shin",)),
            BoneMatch(f"{X}Leg", f"{b}Shin", (f"{X}Foot",), (f"{b}Foot",)),
            BoneMatch(f"{X}Foot", f"{b}Foot", (f"{X}ToeBase",), (f"{b}Foot:end",)),
        ]
    return out


#: The joint map of the module docstring (2). Order does not matter: each match sets a world
#: rotation.
BONE_MATCHES: tuple[BoneMatch, ...] = (
    BoneMatch("Hips", "hip"),
    BoneMatch("Spine", "abdomen", ("Spine1",), ("chest",)),
    BoneMatch("Spine1", "chest", ("Spine2",), ("neck",)),
    BoneMatch("Spine2", "chest", ("Neck",), ("neck",)),
    BoneMatch("Neck", "neck", ("Head",), ("head",)),
    BoneMatch("Head", "head"),
    *_sided(),
)


class XbotError(ValueError):
    """The Xbot file is missing, or a skeleton lacks a joint of the map."""


def xbot_path() -> Path:
    """The Xbot glTF file: under TROUPE_TESTDATA when set, else tests/data, else
    ../shared/testdata beside the repository. Raises XbotError naming where it looked."""
    from worker.vision.synth.motions import TESTDATA_ENV, testdata_roots

    roots = testdata_roots()
    for root in roots:
        if (root / XBOT_FILE).is_file():
            return root / XBOT_FILE
    raise XbotError(
        f"rig xbot needs {XBOT_FILE}, not found under {', '.join(str(r) for r in roots)} "
        f"(set {TESTDATA_ENV} to the test-data folder)"
    )


def _bare(name: str) -> str:
    return name[len(MIXAMO_PREFIX) :] if name.startswith(MIXAMO_PREFIX) else name


def part_of_mixamo_joint(name: str) -> str:
    """BODY_PARTS name of a Mixamo joint ("mixamorig:LeftForeArm" -> "lower_arm_l")."""
    key = _bare(name)
    side = ""
    for prefix, s in (("Left", "_l"), ("Right", "_r")):
        if key.startswith(prefix):
            key, side = key[len(prefix) :], s
    base = next((p for k, p in PART_OF_MIXAMO_JOINT if key.startswith(k)), "torso")
    return base if base in ("pelvis", "torso", "head") else base + (side or "_l")


def xbot_template(name: str, *, scale: float = 1.0, path: str | Path | None = None) -> BodyTemplate:
    """The Xbot model as a template (module docstring, 1), ``scale`` times the file's size
    (metres), reference pose = the file's T-pose, standing on z = 0."""
    from worker.vision.body.gltf_template import load_template

    return _scaled_xbot(load_template(path or xbot_path(), name=name), name, scale)


def _scaled_xbot(src: BodyTemplate, name: str, scale: float) -> BodyTemplate:
    """:func:`xbot_template` from the file as loaded (``src``, glTF axes)."""
    sk = src.skeleton
    if list(src.metadata.get("rig_joint_of", range(sk.n_joints))) != list(range(sk.n_joints)):
        raise XbotError("the Xbot skin's joints are expected in topological order")
    A = AXES_TO_Z_UP["y"]
    vertices = scale * src.vertices @ A.T
    lift = np.array([0.0, 0.0, -vertices[:, 2].min()])
    vertices = vertices + lift
    positions = scale * sk.positions @ A.T + lift
    subtree_weight = src.weights.sum(axis=0)
    for j in range(sk.n_joints - 1, 0, -1):
        subtree_weight[sk.parents[j]] += subtree_weight[j]
    joints = []
    for j, joint in enumerate(sk.joints):
        dead = not sk.children[j] and subtree_weight[j] < DEAD_LEAF_WEIGHT
        axes = np.zeros((0, 3)) if joint.parent < 0 or dead else np.eye(3)
        joints.append(Joint(joint.name, joint.parent, positions[j], A @ sk.orientations[j], axes))
    skeleton = Skeleton(joints)
    part_of = np.array([BODY_PARTS.index(part_of_mixamo_joint(n)) for n in skeleton.names])
    return BodyTemplate(
        name=name,
        skeleton=skeleton,
        vertices=vertices,
        faces=src.faces,
        weights=src.weights,
        part_names=BODY_PARTS,
        vertex_parts=part_of[np.argmax(src.weights, axis=1)].astype(np.int64),
        metadata={"rig": "xbot", "height_m": float(np.ptp(vertices[:, 2]))},
    )


# --------------------------------------------------------------------------- bones
def _end_point(skeleton: Skeleton, names: tuple[str, ...], T: np.ndarray | None) -> np.ndarray:
    """Mean position of ``names`` (joints, or "joint:end" for a joint's tip), rest pose when
    T is None, else posed by the joint transforms T (N, J, 4, 4). Returns (3,) or (N, 3)."""
    pts = []
    for n in names:
        at_tip = n.endswith(":end")
        j = skeleton.index[n.removesuffix(":end")]
        tip = skeleton.joints[j].tip
        if at_tip and tip is None:
            raise XbotError(f"joint {skeleton.names[j]!r} has no end site")
        p = tip if at_tip and tip is not None else skeleton.positions[j]
        pts.append(p if T is None else np.einsum("nab,b->na", T[:, j, :3, :3], p) + T[:, j, :3, 3])
    return np.mean(pts, axis=0)


def bone_direction(
    skeleton: Skeleton, joint: str, ends: tuple[str, ...], T: np.ndarray | None = None
) -> np.ndarray:
    """Unit direction from ``joint`` to the mean of ``ends`` (see BoneMatch), at rest (3,) or
    posed by T (N, J, 4, 4): (N, 3)."""
    j = skeleton.index[joint]
    start = (
        skeleton.positions[j]
        if T is None
        else np.einsum("nab,b->na", T[:, j, :3, :3], skeleton.positions[j]) + T[:, j, :3, 3]
    )
    d = _end_point(skeleton, ends, T) - start
    norm = np.linalg.norm(d, axis=-1, keepdims=True)
    if np.any(norm < MIN_BONE):
        raise XbotError(f"bone {joint!r} -> {ends} has no length")
    return d / norm


def shortest_rotation(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of least angle taking unit vector u (3,) to unit vector v (3,)."""
    axis = np.cross(u, v)
    s, c = np.linalg.norm(axis), float(u @ v)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
        return Rotation.from_rotvec(np.pi * perp / np.linalg.norm(perp)).as_matrix()
    return Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()


def _xbot_index(skeleton: Skeleton, bare: str) -> int:
    for name in (MIXAMO_PREFIX + bare, bare):
        if name in skeleton.index:
            return skeleton.index[name]
    raise XbotError(f"the Xbot skeleton has no joint {bare!r}")


def rest_alignments(xbot: Skeleton, bvh: Skeleton) -> dict[int, tuple[int, np.ndarray]]:
    """{Xbot joint index: (BVH joint index, C_j (3, 3))} for BONE_MATCHES (module docstring, 3)."""
    out = {}
    for m in BONE_MATCHES:
        j = _xbot_index(xbot, m.xbot)
        if m.bvh not in bvh.index:
            raise XbotError(f"the BVH skeleton has no joint {m.bvh!r}")
        C = np.eye(3)
        if m.xbot_end:
            ends = tuple(xbot.names[_xbot_index(xbot, e)] for e in m.xbot_end)
            u = bone_direction(xbot, xbot.names[j], ends)
            v = bone_direction(bvh, m.bvh, m.bvh_end)
            C = shortest_rotation(u, v)
        out[j] = (bvh.index[m.bvh], C)
    return out


def world_rotations(xbot: Skeleton, bvh: Skeleton, bvh_T: np.ndarray) -> np.ndarray:
    """D_j(t) (N, J_xbot, 3, 3): the Xbot joints' world rotations relative to their rest pose
    for the BVH joint transforms bvh_T (N, J_bvh, 4, 4) (module docstring, 3)."""
    align = rest_alignments(xbot, bvh)
    if 0 not in align:
        raise XbotError("the Xbot root is not mapped")
    D = np.empty((len(bvh_T), xbot.n_joints, 3, 3))
    for j in range(xbot.n_joints):
        if j in align:
            b, C = align[j]
            D[:, j] = bvh_T[:, b, :3, :3] @ C
        else:
            D[:, j] = D[:, xbot.parents[j]]
    return D


def thetas_from_rotations(skeleton: Skeleton, D: np.ndarray, root: np.ndarray) -> np.ndarray:
    """Theta (N, D) of ``skeleton`` (each joint's axes its frame's x, y, z, or none) from world
    rotations relative to rest D (N, J, 3, 3) and root joint positions ``root`` (N, 3),
    metres (module docstring, 3). Joints without DoF must have D_j = D_parent."""
    n = len(D)
    out = np.zeros((n, skeleton.n_dof))
    R0, q0 = D[:, 0], skeleton.positions[0]
    out[:, :ROOT_DOF] = log_twist(rigid_transform(R0, root - np.einsum("nab,b->na", R0, q0)))
    for j, joint in enumerate(skeleton.joints):
        if not joint.n_dof:
            continue
        if not np.allclose(joint.axes, np.eye(3)):
            raise XbotError(f"joint {joint.name!r}: expected the frame's x, y, z axes")
        O = skeleton.orientations[j]
        local = O.T @ np.swapaxes(D[:, joint.parent], 1, 2) @ D[:, j] @ O
        out[:, skeleton.dof_slices[j]] = Rotation.from_matrix(local).as_euler("XYZ")
    return out


def leg_length(skeleton: Skeleton, hip: str, knee: str, ankle: str) -> float:
    """Thigh plus shin length at rest, the skeleton's units."""
    p = skeleton.positions
    i, k, a = (skeleton.index[n] for n in (hip, knee, ankle))
    return float(np.linalg.norm(p[k] - p[i]) + np.linalg.norm(p[a] - p[k]))


def _xbot_leg(sk: Skeleton) -> float:
    names = [sk.names[_xbot_index(sk, n)] for n in ("LeftUpLeg", "LeftLeg", "LeftFoot")]
    return leg_length(sk, *names)


def _lowest_foot_point(template: BodyTemplate, theta: np.ndarray) -> np.ndarray:
    """(N,) lowest posed height (metres) of the feet's vertices (parts foot_l, foot_r; DQS,
    as the bundle renders) for Theta (N, D)."""
    from worker.vision.body.skinning import skin

    feet = [BODY_PARTS.index("foot_l"), BODY_PARTS.index("foot_r")]
    sel = np.isin(template.vertex_parts, feet)
    v, w = template.vertices[sel], template.weights[sel]
    T = template.skeleton.forward_kinematics(theta)
    return np.array([skin(v, w, T[n])[:, 2].min() for n in range(len(theta))])


# --------------------------------------------------------------------------- the salsa pair
def salsa_xbot_persons(
    names: Sequence[str], n_frames: int, fps: float, *, path: str | Path | None = None
) -> tuple[list[BodyTemplate], list[np.ndarray]]:
    """The CMU salsa pair (the leader alone for one name) on the Xbot rig: templates (rest
    pose) and Theta (n_frames, D) per person. The leader is scaled to RIG_STATURE_M, the
    follower XBOT_FOLLOWER_SCALE times that; the take plays from RIG_SALSA_START_S (module
    docstring, 4)."""
    from worker.vision.body.gltf_template import load_template
    from worker.vision.synth.motions import salsa_takes

    motions = salsa_takes(len(names))
    src = load_template(path or xbot_path(), name=names[0])
    leader_scale = RIG_STATURE_M / _scaled_xbot(src, names[0], 1.0).metadata["height_m"]
    scales = [leader_scale * (1.0 if k == 0 else XBOT_FOLLOWER_SCALE) for k in range(len(names))]
    templates = [_scaled_xbot(src, n, s) for n, s in zip(names, scales, strict=True)]
    placements = [_bvh_hip_path(m, n_frames, fps) for m in motions]
    ratio = [
        _xbot_leg(t.skeleton) / leg_length(bsk, "lThigh", "lShin", "lFoot")
        for t, (bsk, _, _) in zip(templates, placements, strict=True)
    ]
    roots, rotations = [], []
    for t, s, (bsk, bT, hip) in zip(templates, ratio, placements, strict=True):
        move = hip - bsk.positions[0]
        move[:, :2] *= ratio[0]
        move[:, 2] *= s
        roots.append(t.skeleton.positions[0] + move)
        rotations.append(world_rotations(t.skeleton, bsk, bT))
    centre = np.mean([r[0] for r in roots], axis=0)
    thetas = []
    for t, r, D in zip(templates, roots, rotations, strict=True):
        sk = t.skeleton
        raw = thetas_from_rotations(sk, D, r - [centre[0], centre[1], 0.0])
        low = float(np.median(_lowest_foot_point(t, raw)))
        thetas.append(thetas_from_rotations(sk, D, r - [centre[0], centre[1], low]))
    return templates, thetas


def _bvh_hip_path(
    motion: BvhMotion, n_frames: int, fps: float
) -> tuple[Skeleton, np.ndarray, np.ndarray]:
    """The take's own skeleton (file units, z up), its joint transforms (n_frames, J, 4, 4)
    and its root positions (n_frames, 3) at the rig bundles' times."""
    bsk = bvh_skeleton(motion)
    theta = bvh_thetas(motion, bsk, take_times(motion, n_frames, fps, RIG_SALSA_START_S))
    T = bsk.forward_kinematics(theta)
    hip = np.einsum("nab,b->na", T[:, 0, :3, :3], bsk.positions[0]) + T[:, 0, :3, 3]
    return bsk, T, hip
