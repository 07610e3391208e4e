"""The wide initial diffusion of one labelled joint per particle (``global.joint_diffusion_rad``):
a diffused particle differs from its start on the angles of exactly one joint, never on the
root, and the share of diffused particles is the setting's."""

from __future__ import annotations

import numpy as np
import pytest

from worker.vision.body.human_template import human_template
from worker.vision.body.skeleton import ROOT_DOF
from worker.vision.tracking.global_optimisation import _diffuse_one_joint

N_PARTICLES = 101
FRACTION = 0.5
STD_RAD = 0.8


@pytest.fixture(scope="module")
def skeleton():
    return human_template().skeleton


def _labelled(skeleton, names):
    dofs = list(range(ROOT_DOF))
    for name in names:
        sl = skeleton.dof_slices[skeleton.index[name]]
        dofs += list(range(sl.start, sl.stop))
    return np.array(dofs)


def test_each_diffused_particle_moves_one_joint(skeleton):
    dofs = _labelled(skeleton, ["shoulder_r", "elbow_r", "wrist_r", "hip_l"])
    low = np.full(dofs.size, -10.0)
    high = np.full(dofs.size, 10.0)
    start = np.zeros((N_PARTICLES, dofs.size))
    x = start.copy()
    _diffuse_one_joint(
        x, None, skeleton, dofs, STD_RAD, FRACTION, low, high, np.random.default_rng(0)
    )
    moved = np.flatnonzero(np.any(x != start, axis=1))
    assert len(moved) == round(FRACTION * (N_PARTICLES - 2))
    assert 0 not in moved and N_PARTICLES - 1 not in moved  # the two hypotheses stay
    owner = np.array([-1] * ROOT_DOF + [skeleton.dof_joint[d - ROOT_DOF] for d in dofs[ROOT_DOF:]])
    for row in moved:
        joints = set(owner[x[row] != start[row]].tolist())
        assert len(joints) == 1 and -1 not in joints
    spread = x[moved][:, ROOT_DOF:][x[moved][:, ROOT_DOF:] != 0]
    assert 0.6 * STD_RAD < spread.std() < 1.4 * STD_RAD


def test_the_joint_limits_hold_and_hypotheses_skip_it(skeleton):
    dofs = _labelled(skeleton, ["elbow_r"])
    low, high = np.full(dofs.size, -0.1), np.full(dofs.size, 0.1)
    x = np.zeros((N_PARTICLES, dofs.size))
    _diffuse_one_joint(x, None, skeleton, dofs, STD_RAD, 1.0, low, high, np.random.default_rng(1))
    assert np.all(x >= low) and np.all(x <= high) and np.any(x != 0)
    y = np.zeros((N_PARTICLES, dofs.size))
    hypotheses = np.ones((2, dofs.size))
    _diffuse_one_joint(
        y, hypotheses, skeleton, dofs, STD_RAD, 1.0, low, high, np.random.default_rng(1)
    )
    assert not np.any(y)  # the reaching poses already start particles far away
