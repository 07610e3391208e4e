"""The skeleton of Troupe's parametric human template: 6 root + 33 joint DoF, like the paper's
39-DoF model (Sec. 6).

Body frame of the reference pose (written once, here): x = the person's right, y = forward,
z = up, metres; the person stands on z = 0 facing +y, arms in an A-pose 45 degrees below the
horizontal. All joint frames are aligned with the world in the reference pose (orientation = I),
so the DoF axes below are world axes.

Joint centres are placed from the person's height with segment proportions after Drillis &
Contini (1966) anthropometric tables (fractions of stature).
"""

from __future__ import annotations

import numpy as np

from worker.vision.body.skeleton import Joint, Skeleton

#: Default stature of the template, metres.
DEFAULT_HEIGHT_M = 1.75
#: Arm angle below the horizontal in the reference (A-) pose, radians.
A_POSE_ARM_ANGLE_RAD = np.deg2rad(45.0)

#: Body parts with their own appearance model (paper Sec. 5.2, eq. 16), and the joint whose
#: bone carries each part.
BODY_PARTS: tuple[str, ...] = (
    "head",
    "torso",
    "pelvis",
    "upper_arm_l",
    "upper_arm_r",
    "lower_arm_l",
    "lower_arm_r",
    "hand_l",
    "hand_r",
    "thigh_l",
    "thigh_r",
    "shank_l",
    "shank_r",
    "foot_l",
    "foot_r",
)
PART_OF_JOINT: dict[str, str] = {
    "pelvis": "pelvis",
    "spine": "torso",
    "chest": "torso",
    "clavicle_l": "torso",
    "clavicle_r": "torso",
    "neck": "head",
    "shoulder_l": "upper_arm_l",
    "shoulder_r": "upper_arm_r",
    "elbow_l": "lower_arm_l",
    "elbow_r": "lower_arm_r",
    "wrist_l": "hand_l",
    "wrist_r": "hand_r",
    "hip_l": "thigh_l",
    "hip_r": "thigh_r",
    "knee_l": "shank_l",
    "knee_r": "shank_r",
    "ankle_l": "foot_l",
    "ankle_r": "foot_r",
}

# Stature fractions (Drillis & Contini): heights of joint centres above the floor.
_Z = {
    "pelvis": 0.560,
    "spine": 0.620,
    "chest": 0.720,
    "neck": 0.870,
    "head_top": 1.000,
    "shoulder": 0.818,
    "hip": 0.530,
    "knee": 0.285,
    "ankle": 0.039,
}
_HALF_SHOULDER = 0.110  # shoulder joint centres at +-0.110 H from the midline
_HALF_CLAVICLE = 0.020
_HALF_HIP = 0.052
_UPPER_ARM = 0.186
_FOREARM = 0.146
_HAND = 0.108
_FOOT_FORWARD = 0.120  # ankle to toe tip along +y

_X, _Y, _Z_AXIS = np.eye(3)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _lim(*pairs_deg: tuple[float, float]) -> np.ndarray:
    return np.deg2rad(np.array(pairs_deg, dtype=np.float64))


class _JointList:
    """Joints in the order they are added (parents first), each parent named."""

    def __init__(self) -> None:
        self.joints: list[Joint] = []

    def add(self, name, parent, pos, axes=(), limits=None, tip=None) -> int:
        """Append joint ``name`` under joint ``parent`` (None: the root) at ``pos`` (3,)
        metres, with DoF axes (K, 3), limits (K, 2) radians and bone tip (3,) metres."""
        joints = self.joints
        parent_index = -1 if parent is None else [j.name for j in joints].index(parent)
        joints.append(
            Joint(
                name=name,
                parent=parent_index,
                position=np.asarray(pos, dtype=np.float64),
                axes=np.asarray(axes, dtype=np.float64).reshape(-1, 3),
                limits=None if limits is None else np.asarray(limits, dtype=np.float64),
                tip=None if tip is None else np.asarray(tip, dtype=np.float64),
            )
        )
        return len(joints) - 1


def human_skeleton(height: float = DEFAULT_HEIGHT_M) -> Skeleton:
    """Skeleton of the parametric human, reference pose, sized by stature ``height`` (metres).

    Joint order (parents first): pelvis (root, 6 DoF), spine (3), chest (1), neck (3),
    clavicle_l/r (1 each), shoulder_l/r (3), elbow_l/r (1), wrist_l/r (2), hip_l/r (3),
    knee_l/r (1), ankle_l/r (2): 6 + 33 = 39 DoF.
    """
    H = float(height)
    joints = _JointList()
    _add_trunk(joints, H)
    for side, sx in (("l", -1.0), ("r", 1.0)):
        _add_arm(joints, side, sx, H)
    for side, sx in (("l", -1.0), ("r", 1.0)):
        _add_leg(joints, side, sx, H)
    # Reorder so that parents precede children is already true by construction.
    return Skeleton(joints.joints)


def _add_trunk(joints: _JointList, H: float) -> None:
    """Pelvis (the root), spine, chest and neck with the head's tip, for stature H metres."""
    add = joints.add
    xyz = (_X, _Y, _Z_AXIS)
    # Rotation about +x tips the trunk and head backwards: forward bending is negative.
    add("pelvis", None, [0, 0, _Z["pelvis"] * H])
    add("spine", "pelvis", [0, 0, _Z["spine"] * H], xyz, _lim((-90, 40), (-35, 35), (-45, 45)))
    add("chest", "spine", [0, 0, _Z["chest"] * H], [_Z_AXIS], _lim((-30, 30)))
    add(
        "neck",
        "chest",
        [0, 0, _Z["neck"] * H],
        xyz,
        _lim((-70, 50), (-40, 40), (-70, 70)),
        tip=[0, 0, _Z["head_top"] * H],
    )


def _add_arm(joints: _JointList, side: str, sx: float, H: float) -> None:
    """Clavicle, shoulder, elbow and wrist of one side (sx: -1 left, +1 right), the arm
    hanging in the A pose at A_POSE_ARM_ANGLE_RAD below the horizontal."""
    add = joints.add
    xyz = (_X, _Y, _Z_AXIS)
    arm = _unit(np.array([sx * np.cos(A_POSE_ARM_ANGLE_RAD), 0.0, -np.sin(A_POSE_ARM_ANGLE_RAD)]))
    # Elbow flexion turns the forearm towards +y (forward): axis = arm x forward.
    flex = _unit(np.cross(arm, _Y))
    shoulder = np.array([sx * _HALF_SHOULDER * H, 0.0, _Z["shoulder"] * H])
    elbow = shoulder + _UPPER_ARM * H * arm
    wrist = elbow + _FOREARM * H * arm
    # Clavicle elevation: rotation about the forward axis, sign so that + lifts the shoulder.
    add(
        f"clavicle_{side}",
        "chest",
        [sx * _HALF_CLAVICLE * H, 0.0, _Z["shoulder"] * H],
        [-sx * _Y],
        _lim((-15, 30)),
    )
    add(
        f"shoulder_{side}",
        f"clavicle_{side}",
        shoulder,
        xyz,
        _lim((-90, 180), (-120, 120), (-90, 90)),
    )
    add(f"elbow_{side}", f"shoulder_{side}", elbow, [flex], _lim((0, 150)))
    add(
        f"wrist_{side}",
        f"elbow_{side}",
        wrist,
        [flex, _Y],
        _lim((-70, 80), (-30, 30)),
        tip=wrist + _HAND * H * arm,
    )


def _add_leg(joints: _JointList, side: str, sx: float, H: float) -> None:
    """Hip, knee and ankle of one side (sx: -1 left, +1 right), with the foot's tip."""
    add = joints.add
    xyz = (_X, _Y, _Z_AXIS)
    hip = np.array([sx * _HALF_HIP * H, 0.0, _Z["hip"] * H])
    knee = np.array([sx * _HALF_HIP * H, 0.0, _Z["knee"] * H])
    ankle = np.array([sx * _HALF_HIP * H, 0.0, _Z["ankle"] * H])
    add(f"hip_{side}", "pelvis", hip, xyz, _lim((-30, 120), (-45, 45), (-45, 45)))
    # Knee flexion moves the shank backwards (-y): axis -x, positive angle = flexion.
    add(f"knee_{side}", f"hip_{side}", knee, [-_X], _lim((0, 150)))
    add(
        f"ankle_{side}",
        f"knee_{side}",
        ankle,
        [_X, _Y],
        _lim((-45, 30), (-25, 25)),
        tip=ankle + np.array([0.0, _FOOT_FORWARD * H, -_Z["ankle"] * H]),
    )


def part_of_joint_indices(skeleton: Skeleton) -> np.ndarray:
    """(J,) body-part index (into BODY_PARTS) of every joint's bone."""
    return np.array([BODY_PARTS.index(PART_OF_JOINT[n]) for n in skeleton.names], dtype=np.int64)
