"""A TracksDocument and surfaces from a synthetic bundle's ``ground_truth/`` (no tracker needed).

The bundle (worker.vision.synth.bundle_writer) stores poses relative to the REST skeleton
(``ground_truth/poses.npz``), while ``templates/<pid>.glb`` is the body re-referenced at frame 0.
With G_j^0 the template's reference joint frames (the rest body posed at theta_0) and
R_j(a) = prod_k exp(a_k [axis_k]) the joint rotation in its own frame (axes in joint-frame
coordinates, the same for rest and frame-0 skeletons), the rest FK (paper eq. (2)) gives the
posed joint frames at frame f without the rest skeleton:

    G_j(f) = G_p(f) @ inv(G_p^0) @ G_j^0 @ inv(R_j(theta0_j)) @ R_j(thetaf_j),
    G_root(f) = exp(xi_f) @ inv(exp(xi_0)) @ G_root^0 @ inv(R_root(theta0)) @ R_root(thetaf),

(xi = root twist), and worker.vision.body.gltf_template.rig_pose_to_theta turns them into the frame-0
template's Theta. Joint positions are checked against ``ground_truth/joints.json``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from api.tracks import FrameTracks, PersonFrame, PersonInfo, TracksDocument
from worker.vision.body.gltf_template import load_template, reference_globals, rig_pose_to_theta
from worker.vision.body.skeleton import ROOT_DOF
from worker.vision.body.template import BodyTemplate
from worker.vision.body.twists import exp_twist
from worker.vision.export.tracks_io import TracksError

#: Largest allowed distance between re-derived and stored ground-truth joints, metres.
JOINT_MATCH_TOL_M = 1e-6
#: Software version recorded for ground-truth documents.
GROUND_TRUTH_VERSION = "ground-truth"
#: Frame rate used when the bundle does not state one, frames per second.
DEFAULT_FPS = 25.0


def _joint_rotation(angles: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """4x4 R_j(a) = prod_k exp(a_k [axis_k]) (axes (n, 3) in the joint frame, radians)."""
    from scipy.spatial.transform import Rotation

    M = np.eye(4)
    for a, ax in zip(angles, axes, strict=True):
        M[:3, :3] = M[:3, :3] @ Rotation.from_rotvec(a * np.asarray(ax)).as_matrix()
    return M


def rest_pose_globals(
    template0: BodyTemplate, theta_rest_0: np.ndarray, theta_rest_f: np.ndarray
) -> np.ndarray:
    """(J, 4, 4) posed joint world frames G_j(f) (module docstring) of the frame-0 template.

    template0: the body re-referenced at the rest pose theta_rest_0 (D,); theta_rest_f (D,):
    the rest-skeleton pose of frame f, radians / metres.
    """
    sk = template0.skeleton
    for name, th in (("theta_rest_0", theta_rest_0), ("theta_rest_f", theta_rest_f)):
        if np.shape(th) != (sk.n_dof,):
            raise TracksError(f"{name}: expected shape ({sk.n_dof},), got {np.shape(th)}")
    G0 = reference_globals(template0)
    out = np.empty_like(G0)
    root = exp_twist(np.asarray(theta_rest_f[:ROOT_DOF])) @ np.linalg.inv(
        exp_twist(np.asarray(theta_rest_0[:ROOT_DOF]))
    )
    for i, joint in enumerate(sk.joints):
        sl = sk.dof_slices[i]
        change = np.linalg.inv(_joint_rotation(theta_rest_0[sl], joint.axes)) @ _joint_rotation(
            theta_rest_f[sl], joint.axes
        )
        if joint.parent < 0:
            out[i] = root @ G0[i] @ change
        else:
            p = joint.parent
            out[i] = out[p] @ np.linalg.inv(G0[p]) @ G0[i] @ change
    return out


def ground_truth_tracks(
    bundle_dir: str | Path,
) -> tuple[TracksDocument, dict[str, np.ndarray], dict[str, BodyTemplate]]:
    """tracks (TracksDocument), surfaces {pid: (F, V, 3) float32 m} and frame-0 templates
    {pid: BodyTemplate} of a synthetic bundle's ground truth.

    theta per frame: the frame-0 template's pose vector (module docstring); joints: those of
    ground_truth/joints.json, which the template's FK at theta matches within
    JOINT_MATCH_TOL_M (TracksError otherwise); no limb residuals (no tracker ran);
    global_optimisation: False.
    """
    bundle = Path(bundle_dir)
    gt = bundle / "ground_truth"
    joints_doc = json.loads((gt / "joints.json").read_text(encoding="utf-8"))
    calibration = json.loads((bundle / "calibration.json").read_text(encoding="utf-8"))
    fps = float(joints_doc.get("fps") or DEFAULT_FPS)
    n_frames = int(joints_doc["frames"])
    with np.load(gt / "poses.npz", allow_pickle=False) as poses:
        rest_thetas = {k: poses[k] for k in poses.files if not k.endswith("_faces")}
    with np.load(gt / "vertices.npz", allow_pickle=False) as data:
        surfaces = {k: np.asarray(data[k], dtype=np.float32) for k in data.files}

    pids = sorted(joints_doc["persons"])
    templates: dict[str, BodyTemplate] = {}
    infos: dict[str, PersonInfo] = {}
    per_frame: dict[str, list[PersonFrame]] = {}
    for pid in pids:
        template = load_template(bundle / "templates" / f"{pid}.glb", name=pid)
        sk = template.skeleton
        templates[pid] = template
        stored = np.asarray(joints_doc["persons"][pid]["positions"], dtype=np.float64)
        names = joints_doc["persons"][pid]["joint_names"]
        if list(names) != list(sk.names):
            raise TracksError(f"person {pid!r}: joints.json names differ from the template's")
        rest = np.asarray(rest_thetas[pid], dtype=np.float64)
        frames = []
        for f in range(n_frames):
            G = rest_pose_globals(template, rest[0], rest[f])
            theta = rig_pose_to_theta(template, G)
            joints = sk.joint_positions(theta)
            err = np.linalg.norm(joints - stored[f], axis=1)
            if err.max() > JOINT_MATCH_TOL_M:
                raise TracksError(
                    f"person {pid!r} frame {f}: joints differ from joints.json by {err.max():.3g} m"
                )
            frames.append(
                PersonFrame(
                    theta=theta.tolist(),
                    joints={n: stored[f, j].tolist() for j, n in enumerate(sk.names)},
                )
            )
        per_frame[pid] = frames
        infos[pid] = PersonInfo(
            template=f"templates/{pid}.glb",
            joint_names=list(sk.names),
            joint_parents=[int(p) for p in sk.parents],
            dof_names=list(sk.dof_names),
            n_vertices=template.n_vertices,
        )
    tracks = TracksDocument(
        software_version=GROUND_TRUTH_VERSION,
        fps=fps,
        up=[float(v) for v in calibration.get("up", [0.0, 0.0, 1.0])],
        settings={"source": "ground_truth"},
        persons=infos,
        frames=[
            FrameTracks(index=f, frame=f"{f:06d}", persons={pid: per_frame[pid][f] for pid in pids})
            for f in range(n_frames)
        ],
    )
    return tracks, surfaces, templates
