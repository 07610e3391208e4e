"""Kinds of rig joints a body barely moves on its own: fingers, eyes, toes, collars, buttocks.

A studio's rig (the CMU SecondLife skeleton of 43 joints, a Mixamo rig of 65-67) carries many
joints that the silhouettes and SIFT features of Sec. 4.1 cannot see move: each finger
phalanx, the eyes, the toes; and joints that duplicate a neighbour's motion: the collars
(clavicles) under the shoulder, a SecondLife "Buttock" 2 cm above its thigh joint. Matching is
by joint name, case-insensitive, with the side and "mixamorig:" prefixes left in place.

Troupe's built-in human template (worker.vision.body.human_skeleton: pelvis, spine, chest,
neck, clavicle_*, shoulder_*, elbow_*, wrist_*, hip_*, knee_*, ankle_*) has none of these
names: its ``clavicle_*`` joints are body joints of the paper's model, not collars of a rig.
"""

from __future__ import annotations

import re

#: Joint kinds and the name patterns (regular expressions, searched case-insensitively).
JOINT_KINDS: dict[str, str] = {
    "fingers": r"thumb|index|mid\d|middle|ring\d|pinky|finger",
    "eyes": r"eye",
    "toes": r"toe",
    "collars": r"collar|^(mixamorig\d*:)?(left|right)shoulder$",
    "buttocks": r"buttock",
}
#: Kinds left out of the headline joint error of an evaluation (too small to score).
UNSCORED_KINDS = ("fingers", "eyes")

_PATTERNS = {kind: re.compile(p, re.IGNORECASE) for kind, p in JOINT_KINDS.items()}

#: Rig joints the body moves with fewer axes than a rig's ball joint gives them, and that
#: number: the elbow and the knee are hinges, the wrist and the ankle have two axes (Troupe's
#: built-in human, worker.vision.body.human_skeleton, has exactly these DoF). SecondLife
#: lForeArm / lShin / lHand / lFoot, Mixamo LeftForeArm / LeftLeg (not LeftUpLeg) / LeftHand /
#: LeftFoot; regular expressions, searched case-insensitively.
BODY_DOF: tuple[tuple[str, int], ...] = (
    (r"forearm$|lowerarm$|elbow", 1),
    (r"shin$|(?<!up)leg$|calf$|knee", 1),
    (r"hand$|wrist", 2),
    (r"foot$|ankle", 2),
)
_BODY_DOF = tuple((re.compile(p, re.IGNORECASE), n) for p, n in BODY_DOF)


def joint_kind(name: str) -> str | None:
    """The kind of joint ``name`` (a key of JOINT_KINDS), or None for a body joint."""
    for kind, pattern in _PATTERNS.items():
        if pattern.search(name):
            return kind
    return None


def is_scored(name: str) -> bool:
    """Whether joint ``name`` counts in the headline joint error (not a finger or an eye)."""
    return joint_kind(name) not in UNSCORED_KINDS


def body_dof(name: str) -> int | None:
    """The DoF the body moves joint ``name`` with where BODY_DOF names it, else None."""
    for pattern, n in _BODY_DOF:
        if pattern.search(name):
            return n
    return None
