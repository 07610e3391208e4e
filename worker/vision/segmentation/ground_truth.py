"""Person states of a synthetic bundle's frame from its ground truth (tests, benchmarks, eval).

A synthetic bundle (worker.vision.synth.bundle_writer) stores per person the exact surfaces
(``ground_truth/vertices.npz``: (F, V, 3)) and the poses relative to the REST skeleton
``human_skeleton(height)`` (``ground_truth/poses.npz``: (F, D)), while its template
``templates/<pid>.glb`` has frame 0 as reference pose (Theta = 0 there). The pose of frame f in
the loaded template's own parameters is found per joint: the rest skeleton's transforms give
T_j(f) = T_j^rest(theta_f) T_j^rest(theta_0)^-1, the rigid motion of bone j from frame 0 to
frame f, and ``rig_pose_to_theta`` splits each joint's rotation relative to its parent into the
template joint's axes (exact for the bundle's templates: their axes are the rest axes carried
to frame 0). ``pose_residual_m`` of the result is ~1e-9 m on the bundles tried, and the template
posed with it lies within 1.2 mm of the true surface (float32 weights and bind data in the
file). The PersonStates carry the true surfaces themselves.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from worker.vision.body.gltf_template import load_template, rig_pose_to_theta
from worker.vision.body.human_skeleton import human_skeleton
from worker.vision.body.template import BodyTemplate
from worker.vision.segmentation.state import PersonState, SegmentationError


def load_bundle_templates(root: str | Path) -> dict[str, BodyTemplate]:
    """Person name -> template of ``templates/<pid>.glb``, in person order p1, p2, ..."""
    root = Path(root)
    paths = sorted((root / "templates").glob("*.glb"), key=lambda p: (len(p.stem), p.stem))
    if not paths:
        raise SegmentationError(f"{root}: no templates/*.glb")
    return {p.stem: load_template(p) for p in paths}


def theta_from_rest_poses(
    template: BodyTemplate, rest_theta_0: np.ndarray, rest_theta_f: np.ndarray, height_m: float
) -> np.ndarray:
    """Pose (D,) of frame f in the parameters of a template posed at frame 0 (module doc).

    rest_theta_0, rest_theta_f: (D,) poses of frames 0 and f relative to
    ``human_skeleton(height_m)`` (metres / radians).
    """
    rest = human_skeleton(height_m)
    T0 = rest.forward_kinematics(rest_theta_0)
    Tf = rest.forward_kinematics(rest_theta_f)
    motion = Tf @ np.linalg.inv(T0)  # (J, 4, 4) frame 0 -> frame f, per rest joint
    skeleton = template.skeleton
    rig_of = list(template.metadata.get("rig_joint_of", range(skeleton.n_joints)))
    n_rig = int(template.metadata.get("n_rig_joints", skeleton.n_joints))
    reference = np.asarray(template.metadata["reference_globals"], dtype=np.float64)
    globals_ = np.repeat(np.eye(4)[None], n_rig, axis=0)
    for i, name in enumerate(skeleton.names):
        if rig_of[i] < 0:
            continue
        if name not in rest.index:
            raise SegmentationError(f"template joint {name!r} is not a human_skeleton joint")
        globals_[rig_of[i]] = motion[rest.index[name]] @ reference[i]
    return rig_pose_to_theta(template, globals_)


def ground_truth_person_states(
    root: str | Path,
    frame_index: int,
    templates: dict[str, BodyTemplate] | None = None,
) -> list[PersonState]:
    """PersonState of every person of a synthetic bundle at ``frame_index``, exact surfaces.

    root: the bundle folder (with ground_truth/ and synth.json). templates: from
    ``load_bundle_templates(root)`` (loaded here when None; pass them to reuse the objects,
    which keeps their render proxies cached). Person k (label k) is ``p<k>``.
    """
    root = Path(root)
    templates = load_bundle_templates(root) if templates is None else templates
    heights = json.loads((root / "synth.json").read_text())["person_heights_m"]
    with (
        np.load(root / "ground_truth" / "vertices.npz") as v,
        np.load(root / "ground_truth" / "poses.npz") as p,
    ):
        states = []
        for k, (pid, template) in enumerate(templates.items()):
            poses = p[pid]
            if not 0 <= frame_index < len(poses):
                raise SegmentationError(f"frame {frame_index} out of range 0..{len(poses) - 1}")
            theta = theta_from_rest_poses(template, poses[0], poses[frame_index], heights[k])
            surface = v[pid][frame_index].astype(np.float64)
            states.append(PersonState(int(pid.lstrip("p")), template, theta, surface))
    return states
