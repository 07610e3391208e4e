"""The ``crossing`` motion: three persons on crossing lines, apart, occluding in the views."""

from __future__ import annotations

import numpy as np
import pytest

from worker.vision.body.human_skeleton import human_skeleton
from worker.vision.calibration.ring import synthetic_ring
from worker.vision.synth.bundle_writer import RING_HEIGHTS_M, RING_LOOK_AT_M, RING_RADIUS_M
from worker.vision.synth.motions import MOTIONS, make_motion
from worker.vision.synth.motions_crossing import (
    CROSSING_HALF_PERIOD_S,
    CrossingError,
    crossing_lines,
    crossing_phases,
)
from worker.vision.synth.motions_plot import stick_figure_strip
from worker.vision.synth.motions_pose import lowest_foot_height, torso_centres

FPS = 10.0
N_FRAMES = 100  # 10 s: more than the motion's period (2 x CROSSING_HALF_PERIOD_S = 9.6 s)
HEIGHTS_M = (1.80, 1.65, 1.72)
SEED = 5
MIN_TORSO_DISTANCE_M = 0.35
FLOOR_TOL_M = 0.03
LIMIT_TOL_RAD = 1e-9
MAX_JOINT_SPEED_M_S = 10.0
MAX_RADIUS_M = 1.2
#: Lines cross within this distance of the origin, metres, at least this angle apart.
CROSSING_NEAR_M = 0.3
MIN_LINE_ANGLE_RAD = np.deg2rad(30.0)
#: Two torsos "occlude" in a view when their directions from the camera differ by less than
#: this (about a torso's half width at the ring's distance), radians.
OCCLUSION_RAD = 0.2 / RING_RADIUS_M
MIN_OCCLUDING_CAMERAS = 4
N_CAMERAS = 8


@pytest.fixture(scope="module")
def skeletons():
    return [human_skeleton(h) for h in HEIGHTS_M]


@pytest.fixture(scope="module")
def motion(skeletons):
    return make_motion("crossing", skeletons, N_FRAMES, FPS, SEED)


@pytest.fixture(scope="module")
def centres(skeletons, motion):
    return [torso_centres(sk, th) for sk, th in zip(skeletons, motion, strict=True)]


def test_listed_and_plausible(skeletons, motion, centres):
    assert "crossing" in MOTIONS
    assert len(motion) == 3
    for sk, th, c in zip(skeletons, motion, centres, strict=True):
        assert th.shape == (N_FRAMES, sk.n_dof) and np.all(np.isfinite(th))
        lo, hi = sk.lower_limits[6:] - LIMIT_TOL_RAD, sk.upper_limits[6:] + LIMIT_TOL_RAD
        assert np.all((th[:, 6:] >= lo) & (th[:, 6:] <= hi)), "joint limits"
        assert np.abs(lowest_foot_height(sk, th)).max() < FLOOR_TOL_M
        P = sk.joint_positions(th)
        assert np.linalg.norm(np.diff(P, axis=0), axis=2).max() * FPS < MAX_JOINT_SPEED_M_S
        assert np.linalg.norm(c[:, :2], axis=1).max() < MAX_RADIUS_M
        # Everyone walks: at least 2 m in the clip (to and fro on a 1.8-2 m line).
        assert np.linalg.norm(np.diff(c[:, :2], axis=0), axis=1).sum() > 2.0


def test_torsos_never_interpenetrate(centres):
    for i in range(3):
        for j in range(i + 1, 3):
            d = np.linalg.norm(centres[i][:, :2] - centres[j][:, :2], axis=1)
            assert d.min() >= MIN_TORSO_DISTANCE_M, f"persons {i}, {j}: {d.min():.3f} m"


def test_paths_cross_near_the_centre_at_different_headings_and_speeds(centres):
    directions, speeds = [], []
    for c in centres:
        xy = c[:, :2]
        # The main axis of a person's positions is its line; fit it through their mean.
        mean = xy.mean(axis=0)
        _, _, vt = np.linalg.svd(xy - mean)
        directions.append((mean, vt[0]))
        speeds.append(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum() / (N_FRAMES / FPS))
    for i in range(3):
        for j in range(i + 1, 3):
            (pa, da), (pb, db) = directions[i], directions[j]
            angle = np.arccos(min(1.0, abs(float(da @ db))))
            assert angle > MIN_LINE_ANGLE_RAD
            s = np.linalg.solve(np.stack([da, -db], 1), pb - pa)
            assert np.linalg.norm(pa + s[0] * da) < CROSSING_NEAR_M
    assert np.ptp(speeds) > 0.03  # m/s: they walk at different speeds


def test_persons_pass_behind_each_other_in_several_views(centres):
    ring = synthetic_ring(
        N_CAMERAS, 64, 64, radius=RING_RADIUS_M, heights=RING_HEIGHTS_M, look_at=RING_LOOK_AT_M
    )
    occluding = set()
    for cam in ring.cameras:
        o = cam.center[:2]
        bearings = [np.arctan2(c[:, 1] - o[1], c[:, 0] - o[0]) for c in centres]
        for i in range(3):
            for j in range(i + 1, 3):
                diff = np.abs(np.angle(np.exp(1j * (bearings[i] - bearings[j]))))
                if diff.min() < OCCLUSION_RAD:
                    occluding.add(cam.name)
    assert len(occluding) >= MIN_OCCLUDING_CAMERAS, sorted(occluding)


def test_deterministic_and_seeded(skeletons):
    a = make_motion("crossing", skeletons, 12, FPS, SEED)
    b = make_motion("crossing", skeletons, 12, FPS, SEED)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    lines = crossing_lines(3, np.random.default_rng(1))
    other = crossing_lines(3, np.random.default_rng(2))
    assert not np.allclose(lines[0], other[0])


def test_phases_keep_the_clearance_over_a_period():
    for seed in range(2):
        rng = np.random.default_rng(seed)
        a, b, speed = crossing_lines(3, rng)
        starts = crossing_phases(a, b, speed, rng)
        assert starts.shape == (3,) and np.all((starts >= 0) & (starts < 1))
    assert 2 * CROSSING_HALF_PERIOD_S < N_FRAMES / FPS


def test_four_persons_are_refused(skeletons):
    with pytest.raises(CrossingError, match="1 to 3 persons"):
        make_motion("crossing", skeletons + skeletons[:1], 5, FPS, SEED)


def test_stick_figures(skeletons, motion, artifacts):
    stick_figure_strip(
        skeletons,
        motion,
        np.linspace(0, N_FRAMES - 1, 8).astype(int),
        artifacts / "motion_crossing.png",
        title="crossing",
    )
    assert (artifacts / "motion_crossing.png").is_file()
