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


def joint_kind(name: str) -> str | None:
    """The kind of joint ``name`` (a key of JOINT_KINDS), or None for a body joint."""
    for kind, pattern in _PATTERNS.items():
        if pattern.search(name):
            return kind
    return None


def is_scored(name: str) -> bool:
    """Whether joint ``name`` counts in the headline joint error (not a finger or an eye)."""
    return joint_kind(name) not in UNSCORED_KINDS
