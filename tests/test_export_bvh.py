"""person_<id>.bvh: parsing the written file back reproduces the joint positions (1 mm)."""

from __future__ import annotations

import numpy as np
import pytest

from worker.vision.export.bvh_export import (
    bvh_world_positions,
    depth_first_order,
    person_bvh_motion,
    write_person_bvh,
)
from worker.vision.export.tracks_io import TracksError, person_arrays
from worker.vision.synth.bvh import read_bvh

#: Joint positions parsed back vs tracks.json, metres (issue 6: 1 mm).
JOINT_TOL_M = 1e-3
#: Tighter bound the 6-decimal file actually meets, metres.
JOINT_TIGHT_TOL_M = 2e-5
#: Random poses: joint angle range, radians; seeds.
RANDOM_ANGLE_RAD = 1.2
SEED = 7
BUNDLE = dict(persons=2, cameras=4, frames=5, width=96, height=72, motion="hug")


@pytest.fixture(scope="module")
def gt(tmp_path_factory):
    from worker.vision.export.ground_truth_tracks import ground_truth_tracks
    from worker.vision.synth.bundle_writer import SynthOptions, synthesize

    bundle = tmp_path_factory.mktemp("bvh") / "bundle"
    synthesize(bundle, SynthOptions(**BUNDLE))
    return ground_truth_tracks(bundle)


def test_bvh_round_trip_reproduces_joint_positions(gt, tmp_path):
    tracks, _, templates = gt
    for pid in tracks.persons:
        path = write_person_bvh(tmp_path / f"person_{pid}.bvh", tracks, pid, templates[pid])
        motion = read_bvh(path)
        order = depth_first_order(templates[pid].skeleton.parents)
        assert motion.skeleton.names == [templates[pid].skeleton.names[j] for j in order]
        assert motion.n_frames == len(tracks.frames)
        assert motion.fps == pytest.approx(tracks.fps)
        got = bvh_world_positions(motion, order, tracks.up)
        _, expected, _ = person_arrays(tracks, pid)
        err = np.abs(got - expected).max()
        assert err < JOINT_TOL_M
        assert err < JOINT_TIGHT_TOL_M


def test_bvh_of_random_poses_round_trips(gt, tmp_path):
    """Large joint angles (near gimbal lock for some) still reproduce the joints."""
    from worker.vision.synth.bvh import write_bvh

    tracks, _, templates = gt
    template = templates["p1"]
    sk = template.skeleton
    rng = np.random.default_rng(SEED)
    theta = rng.uniform(-RANDOM_ANGLE_RAD, RANDOM_ANGLE_RAD, size=(8, sk.n_dof))
    theta[:, :6] *= 0.5
    theta[0, 6:] = 0.0
    theta[1, 6:] = np.pi / 2  # 90 degree angles everywhere
    motion, order = person_bvh_motion(theta, template, [0.0, 0.0, 1.0], fps=30.0)
    write_bvh(motion, tmp_path / "random.bvh")
    got = bvh_world_positions(read_bvh(tmp_path / "random.bvh"), order, [0.0, 0.0, 1.0])
    assert np.abs(got - sk.joint_positions(theta)).max() < JOINT_TIGHT_TOL_M


def test_bvh_is_y_up_and_has_end_sites(gt):
    tracks, _, templates = gt
    theta, _, _ = person_arrays(tracks, "p1")
    motion, order = person_bvh_motion(theta, templates["p1"], tracks.up)
    pos = motion.global_positions()
    names = motion.skeleton.names
    assert pos[0, names.index("neck"), 1] - pos[0, names.index("ankle_l"), 1] > 1.0
    children = motion.skeleton.children
    leaves = [k for k in range(len(names)) if not children[k]]
    assert sorted(motion.skeleton.end_sites) == leaves
    assert motion.skeleton.channels[0][:3] == ("Xposition", "Yposition", "Zposition")


def test_depth_first_order_and_bad_theta(gt):
    assert depth_first_order(np.array([-1, 0, 0, 1, 2])) == [0, 1, 3, 2, 4]
    with pytest.raises(TracksError, match="several roots"):
        depth_first_order(np.array([-1, -1]))
    _, _, templates = gt
    with pytest.raises(TracksError, match="theta"):
        person_bvh_motion(np.zeros((3, 5)), templates["p1"], [0, 0, 1])
