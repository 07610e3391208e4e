"""Which rig joint a BlazePose landmark stands for: shoulders, elbows, wrists, hips, knees, ankles.

BlazePose's 33 landmarks (``landmarks.LANDMARK_NAMES``) are surface points the model was
trained to place (its hip landmark sits on the hip's outline, not at the joint centre), so only
the twelve limb landmarks have a joint of a rig near them. "left" is the person's own left, in
BlazePose and in every rig named here. A rig's joints are found by name, case-insensitively,
in the three conventions Troupe meets:

* Troupe's built-in template (``worker.vision.body.human_skeleton``): ``shoulder_l``,
  ``elbow_l``, ``wrist_l``, ``hip_l``, ``knee_l``, ``ankle_l``;
* the CMU / SecondLife BVH skeleton: ``lShldr``, ``lForeArm``, ``lHand``, ``lThigh``,
  ``lShin``, ``lFoot`` (the BVH joint carries the bone below it: ``lForeArm`` is the elbow);
* Mixamo (``mixamorig:`` prefix optional): ``LeftArm``, ``LeftForeArm``, ``LeftHand``,
  ``LeftUpLeg``, ``LeftLeg``, ``LeftFoot``.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from worker.vision.learned.landmarks import LANDMARK_INDEX

#: Body joint -> the joint-name stems of the three conventions (module docstring), side
#: written as ``{s}`` (built-in ``l``/``r``), ``{S}`` (SecondLife ``l``/``r`` prefix) and
#: ``{Side}`` (Mixamo ``Left``/``Right``).
_JOINT_NAMES: dict[str, tuple[str, ...]] = {
    "shoulder": ("shoulder_{s}", "{S}Shldr", "{Side}Arm"),
    "elbow": ("elbow_{s}", "{S}ForeArm", "{Side}ForeArm"),
    "wrist": ("wrist_{s}", "{S}Hand", "{Side}Hand"),
    "hip": ("hip_{s}", "{S}Thigh", "{Side}UpLeg"),
    "knee": ("knee_{s}", "{S}Shin", "{Side}Leg"),
    "ankle": ("ankle_{s}", "{S}Foot", "{Side}Foot"),
}
_SIDES = {"left": ("l", "Left"), "right": ("r", "Right")}


def _pattern(stem: str, short: str, long: str) -> re.Pattern[str]:
    name = stem.format(s=short, S=short, Side=long)
    return re.compile(rf"^(mixamorig\d*:)?{re.escape(name)}$", re.IGNORECASE)


def landmark_joints(joint_names: Sequence[str]) -> dict[int, int]:
    """BlazePose landmark index -> joint index of the rig with ``joint_names``, for the limb
    landmarks whose joint the rig has (at most 12 entries; an unknown rig gives fewer)."""
    out: dict[int, int] = {}
    for side, (short, long) in _SIDES.items():
        for body_joint, stems in _JOINT_NAMES.items():
            landmark = LANDMARK_INDEX[f"{side}_{body_joint}"]
            patterns = [_pattern(stem, short, long) for stem in stems]
            for j, name in enumerate(joint_names):
                if any(p.match(name) for p in patterns):
                    out[landmark] = j
                    break
    return out
