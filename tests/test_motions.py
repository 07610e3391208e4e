"""Motions for synthetic bundles: BVH retargeting, procedural and close-contact motions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from worker.vision.body.human_skeleton import human_skeleton
from worker.vision.synth.bvh import read_bvh
from worker.vision.synth.motions import MOTIONS, MotionError, make_motion
from worker.vision.synth.motions_contact import (
    Timeline,
    arc_blend,
    partner_frame,
    to_frame,
    torso_clearance,
)
from worker.vision.synth.motions_ik import PointIK, joint_point_specs
from worker.vision.synth.motions_plot import stick_figure_strip
from worker.vision.synth.motions_pose import (
    lowest_foot_height,
    root_pose,
    root_twist,
    torso_centres,
    turn_about_origin,
    yaw_rotation,
)
from worker.vision.synth.retarget import fit_retarget, retarget_bvh, retarget_bvh_group

BVH_DIR = Path("beemsoft__webxr-handtracking-playground/public/shared/bvh")

# Tolerances and thresholds (metres, seconds, radians unless stated).
RETARGET_FIT_TOL_M = 0.030  # mean |our point - target|; measured ~7 mm
RETARGET_RAW_TOL_M = 0.060  # mean |our joint - rescaled BVH joint|, includes the skeletons'
#                             different proportions (BVH shoulders are ~4 cm narrower); ~45 mm
HIP_RAW_TOL_M = 0.010  # our hip_l vs the BVH lThigh: left stays left
FLOOR_TOL_M = 0.03  # lowest heel / toe point of a standing motion vs z = 0
SALSA_FLOOR_TOL_M = 0.03  # median lowest foot point of the retargeted mocap
MAX_JOINT_SPEED_M_S = 10.0
MIN_TORSO_DISTANCE_M = 0.2
MIN_ARM_CLEARANCE_M = -0.03  # arms may touch the partner's trunk, not go through it
HUG_TORSO_DISTANCE_M = (0.22, 0.38)
LIMIT_TOL_RAD = 1e-9
IK_TOL_M = 1e-6
JACOBIAN_TOL = 1e-5
POSE_TOL = 1e-10
MAX_RADIUS_M = 1.5

FPS = 15.0
N_FRAMES = 45  # 3 s: the contact scripts play at up to 2x speed to fit
HEIGHTS_M = (1.80, 1.65, 1.72, 1.58)
SEED = 11
PROCEDURAL = ("walk", "dance", "hug", "push", "wrestle", "arms_crossing")


@pytest.fixture(scope="module")
def skeletons():
    return [human_skeleton(h) for h in HEIGHTS_M]


@pytest.fixture(scope="module")
def pair_motions(skeletons):
    return {name: make_motion(name, skeletons[:2], N_FRAMES, FPS, SEED) for name in PROCEDURAL}


@pytest.fixture(scope="module")
def lead(testdata):
    return read_bvh(testdata(BVH_DIR / "60/60_10_scaled.bvh"))


@pytest.fixture(scope="module")
def follow(testdata):
    return read_bvh(testdata(BVH_DIR / "61/61_10_scaled.bvh"))


def _speed(sk, theta, fps):
    P = sk.joint_positions(theta)
    return np.linalg.norm(np.diff(P, axis=0), axis=2).max() * fps


# --------------------------------------------------------------------------- helpers
def test_root_twist_round_trip():
    sk = human_skeleton(1.7)
    rng = np.random.default_rng(0)
    for angle in (0.0, 1.0, np.pi - 1e-9, 4.0):  # 4 rad: a continuous rotation vector past pi
        axis = rng.normal(size=3)
        rotvec = angle * axis / np.linalg.norm(axis)
        R = Rotation.from_rotvec(rotvec).as_matrix()
        p = rng.normal(size=3)
        theta = sk.zero_pose()
        theta[:6] = root_twist(sk, R, p, rotvec)
        R2, p2 = root_pose(sk, theta)
        np.testing.assert_allclose(R2, R, atol=POSE_TOL)
        np.testing.assert_allclose(p2, p, atol=POSE_TOL)
        np.testing.assert_allclose(sk.joint_positions(theta)[0], p, atol=POSE_TOL)


def test_turn_about_origin_turns_joints():
    sk = human_skeleton(1.7)
    theta = np.zeros((1, sk.n_dof))
    theta[0, 6:] = sk.clamp(np.full(sk.n_dof, 0.3))[6:]
    turned = turn_about_origin(sk, theta, 0.7, np.array([0.1, 0.2, 0.0]))
    expected = sk.joint_positions(theta)[0] @ yaw_rotation(0.7).T + [0.1, 0.2, 0.0]
    np.testing.assert_allclose(sk.joint_positions(turned)[0], expected, atol=POSE_TOL)


def test_point_ik_recovers_pose_and_jacobian_is_exact():
    sk = human_skeleton(1.75)
    rng = np.random.default_rng(1)
    truth = sk.zero_pose()
    truth[6:] = 0.4 * rng.uniform(sk.lower_limits[6:], sk.upper_limits[6:])
    truth[:6] = root_twist(sk, yaw_rotation(2.0), np.array([0.2, -0.1, 0.95]))
    joints, points = joint_point_specs(sk, sk.names)
    ik = PointIK(sk, joints, points)
    # The one-pass kinematics equal the skeleton's own.
    T, axes, origins = ik.kinematics(truth)
    np.testing.assert_allclose(T, sk.forward_kinematics(truth), atol=POSE_TOL)
    ax2, or2 = sk.posed_dof_lines(truth)
    np.testing.assert_allclose(axes, ax2, atol=POSE_TOL)
    np.testing.assert_allclose(origins, or2, atol=POSE_TOL)
    # Joint DoF columns of the Jacobian against central differences.
    X0 = ik.posed_points(truth)
    h = 1e-6
    for k in rng.choice(np.arange(6, sk.n_dof), size=6, replace=False):
        d = np.zeros(sk.n_dof)
        d[k] = h
        numeric = (ik.posed_points(truth + d) - ik.posed_points(truth - d)) / (2 * h)
        kk = k - 6
        analytic = np.cross(axes[kk], X0 - origins[kk]) * ik.influence[:, kk, None]
        np.testing.assert_allclose(analytic, numeric, atol=JACOBIAN_TOL)
    start = sk.zero_pose()
    start[:6] = root_twist(sk, yaw_rotation(1.6), np.array([0.25, -0.15, 0.9]))
    res = ik.solve(X0, start, prior_weight=0.0)
    assert res.errors.max() < IK_TOL_M


def test_timeline_fits_clip():
    phases = [("a", 1.0, False), ("b", 2.0, True), ("c", 1.0, False)]
    long = Timeline(phases, n=121, fps=20.0)  # 6 s: the stretchable phase takes the extra
    np.testing.assert_allclose(long.durations, [1.0, 4.0, 1.0])
    fast = Timeline(phases, n=61, fps=20.0)  # 3 s: played faster
    np.testing.assert_allclose(fast.durations, [0.75, 1.5, 0.75])
    short = Timeline(phases, n=11, fps=20.0, key="b")  # 0.5 s: a window ending with "b"
    assert short.t[-1] == pytest.approx(1.5)
    ramp = long.ramp("b")
    assert ramp[0] == 0.0 and ramp[-1] == 1.0 and np.all(np.diff(ramp) >= 0)


def test_arc_blend_goes_round_the_side():
    front = np.array([[[0.0, 0.5, 0.0]]])
    back = np.array([[[0.0, -0.2, 0.0]]])
    w = np.linspace(0, 1, 11)
    path = arc_blend(np.repeat(front, 11, 0), np.repeat(back, 11, 0), w)[:, 0]
    radius = np.hypot(path[:, 0], path[:, 1])
    assert radius.min() >= 0.2 - 1e-12  # never closer to the axis than the end points
    np.testing.assert_allclose(path[0], front[0, 0], atol=1e-12)
    np.testing.assert_allclose(path[-1], back[0, 0], atol=1e-12)


# --------------------------------------------------------------------------- retargeting
def test_retarget_residual_and_sides(lead, skeletons):
    sk = skeletons[0]
    res = fit_retarget(lead, sk, fps=30.0, start_s=0.5, n_frames=60)
    assert res.theta.shape == (60, sk.n_dof)
    np.testing.assert_allclose(np.diff(res.times_s), 1 / 30.0, atol=1e-12)
    print(
        f"retarget fit residual {1000 * res.mean_fit_error_m:.1f} mm mean, "
        f"{1000 * res.fit_errors.max():.1f} mm max; raw {1000 * res.mean_raw_error_m:.1f} mm"
    )
    assert res.mean_fit_error_m < RETARGET_FIT_TOL_M
    assert res.mean_raw_error_m < RETARGET_RAW_TOL_M
    for side in ("hip_l", "hip_r"):
        k = res.raw_joints.index(side)
        assert res.raw_errors[:, k].mean() < HIP_RAW_TOL_M
    lo, hi = sk.lower_limits[6:] - LIMIT_TOL_RAD, sk.upper_limits[6:] + LIMIT_TOL_RAD
    assert np.all((res.theta[:, 6:] >= lo) & (res.theta[:, 6:] <= hi))
    np.testing.assert_array_equal(
        retarget_bvh(lead, sk, fps=30.0, start_s=0.5, n_frames=60), res.theta
    )


def test_retarget_pair_keeps_shared_frame(lead, follow, skeletons):
    sks = skeletons[:2]
    results = retarget_bvh_group([lead, follow], sks, fps=10.0, n_frames=8, start_s=0.5)
    P = [sk.joint_positions(r.theta) for sk, r in zip(sks, results, strict=True)]
    hips = [
        0.5 * (p[:, sk.index["hip_l"]] + p[:, sk.index["hip_r"]])
        for sk, p in zip(sks, P, strict=True)
    ]
    # The midpoint of the two performers starts at the origin ...
    mid = 0.5 * (hips[0][0] + hips[1][0])
    assert np.linalg.norm(mid[:2]) < 0.05
    # ... and their separation is the BVH one times the common scale.
    Ga = lead.global_positions()[60]
    Gb = follow.global_positions()[60]
    bvh_gap = np.linalg.norm((Ga[0] - Gb[0])[[0, 2]])
    scale = np.mean([r.scale for r in results])
    gap = np.linalg.norm((hips[0][0] - hips[1][0])[:2])
    assert gap == pytest.approx(scale * bvh_gap, abs=0.05)
    for r in results:
        assert r.mean_fit_error_m < RETARGET_FIT_TOL_M


def test_salsa_motion(skeletons, artifacts, testdata, monkeypatch):
    # make_motion reads the CMU take from one folder, named by TROUPE_TESTDATA (the motions
    # module's TESTDATA_ENV): the folder that holds the test data's copy of it.
    rels = [BVH_DIR / "60/60_10_scaled.bvh", BVH_DIR / "61/61_10_scaled.bvh"]
    roots = {testdata(rel).parents[len(rel.parts) - 1] for rel in rels}
    assert len(roots) == 1, roots
    monkeypatch.setenv("TROUPE_TESTDATA", str(roots.pop()))
    sks = skeletons[:2]
    thetas = make_motion("salsa", sks, 20, 10.0, SEED)
    assert [t.shape for t in thetas] == [(20, sks[0].n_dof), (20, sks[1].n_dof)]
    for sk, th in zip(sks, thetas, strict=True):
        assert abs(np.median(lowest_foot_height(sk, th))) < SALSA_FLOOR_TOL_M
    stick_figure_strip(sks, thetas, range(0, 20, 3), artifacts / "motion_salsa.png", title="salsa")


# --------------------------------------------------------------------------- procedural
def test_unknown_and_impossible_requests(skeletons):
    with pytest.raises(MotionError, match="unknown motion"):
        make_motion("tango", skeletons[:2], 5, 10.0, 0)
    with pytest.raises(MotionError, match="at least 2"):
        make_motion("hug", skeletons[:1], 5, 10.0, 0)
    with pytest.raises(MotionError, match="1 to 4"):
        make_motion("walk", skeletons + skeletons[:1], 5, 10.0, 0)
    assert set(PROCEDURAL) | {"salsa", "crossing"} == set(MOTIONS)  # crossing: own test file


@pytest.mark.parametrize("name", PROCEDURAL)
def test_procedural_motion_is_plausible(name, pair_motions, skeletons, artifacts):
    sks = skeletons[:2]
    thetas = pair_motions[name]
    assert len(thetas) == 2
    for sk, th in zip(sks, thetas, strict=True):
        assert th.shape == (N_FRAMES, sk.n_dof)
        assert np.all(np.isfinite(th))
        lo, hi = sk.lower_limits[6:] - LIMIT_TOL_RAD, sk.upper_limits[6:] + LIMIT_TOL_RAD
        assert np.all((th[:, 6:] >= lo) & (th[:, 6:] <= hi)), "joint limits"
        low = lowest_foot_height(sk, th)
        assert np.abs(low).max() < FLOOR_TOL_M, f"feet off the floor by {np.abs(low).max():.3f} m"
        assert _speed(sk, th, FPS) < MAX_JOINT_SPEED_M_S
        centre = torso_centres(sk, th)
        assert np.linalg.norm(centre[:, :2], axis=1).max() < MAX_RADIUS_M
    c0, c1 = (torso_centres(sk, th) for sk, th in zip(sks, thetas, strict=True))
    assert np.linalg.norm(c0 - c1, axis=1).min() > MIN_TORSO_DISTANCE_M
    for k in (0, 1):
        clearance = torso_clearance(sks[k], thetas[k], sks[1 - k], thetas[1 - k])
        assert clearance.min() > MIN_ARM_CLEARANCE_M
    stick_figure_strip(
        sks,
        thetas,
        np.linspace(0, N_FRAMES - 1, 6).astype(int),
        artifacts / f"motion_{name}.png",
        title=name,
    )


@pytest.mark.parametrize("name", ("walk", "hug"))
def test_deterministic_by_seed(name, pair_motions, skeletons):
    again = make_motion(name, skeletons[:2], N_FRAMES, FPS, SEED)
    for a, b in zip(pair_motions[name], again, strict=True):
        np.testing.assert_array_equal(a, b)
    other = make_motion(name, skeletons[:2], N_FRAMES, FPS, SEED + 1)
    assert not np.allclose(other[0], pair_motions[name][0])


def test_walk_moves_along_a_path(pair_motions, skeletons):
    for sk, th in zip(skeletons[:2], pair_motions["walk"], strict=True):
        pelvis = sk.joint_positions(th)[:, 0, :2]
        travelled = np.linalg.norm(np.diff(pelvis, axis=0), axis=1).sum()
        assert travelled > 0.5 * 0.8 * (N_FRAMES - 1) / FPS  # at least half of 0.8 m/s
        # Legs alternate: each knee bends well beyond the other at some time.
        kl = th[:, sk.dof_slices[sk.index["knee_l"]].start]
        kr = th[:, sk.dof_slices[sk.index["knee_r"]].start]
        assert (kl - kr).max() > 0.4 and (kr - kl).max() > 0.4


def test_dance_differs_per_person(pair_motions):
    a, b = pair_motions["dance"]
    assert np.abs(a[:, 6:] - b[:, 6:]).max() > 0.3


def test_hug_arms_go_round_the_partner(pair_motions, skeletons):
    sks = skeletons[:2]
    thetas = pair_motions["hug"]
    c0, c1 = (torso_centres(sk, th) for sk, th in zip(sks, thetas, strict=True))
    dist = np.linalg.norm(c0 - c1, axis=1)
    f = int(dist.argmin())
    assert HUG_TORSO_DISTANCE_M[0] < dist[f] < HUG_TORSO_DISTANCE_M[1]
    assert dist[0] > 1.0  # they start apart
    for k in (0, 1):
        me, other = sks[k], sks[1 - k]
        R, o = partner_frame(other, thetas[1 - k][f : f + 1])
        T = me.forward_kinematics(thetas[k][f])
        for side in ("l", "r"):
            w = me.index[f"wrist_{side}"]
            tip = T[w, :3, :3] @ me.joints[w].tip + T[w, :3, 3]
            local = to_frame(R, o, tip[None, None])[0, 0]
            assert local[1] < 0.0, "hand behind the partner's chest"
            assert abs(local[0]) < 0.25, "hand across the partner's back"


def test_push_moves_the_partner_back(pair_motions, skeletons):
    sks = skeletons[:2]
    a, b = pair_motions["push"]
    pa = sks[0].joint_positions(a)
    pb = sks[1].joint_positions(b)
    gap = np.linalg.norm(pa[:, 0, :2] - pb[:, 0, :2], axis=1)
    assert gap[-1] - gap[0] > 0.25
    # A's hands reach B's shoulders at some frame.
    hand = np.stack([pa[:, sks[0].index["wrist_l"]], pa[:, sks[0].index["wrist_r"]]], 1)
    shoulders = np.stack([pb[:, sks[1].index["shoulder_r"]], pb[:, sks[1].index["shoulder_l"]]], 1)
    assert np.linalg.norm(hand - shoulders, axis=2).max(axis=1).min() < 0.2


def test_wrestle_is_bent_and_in_contact(pair_motions, skeletons):
    sks = skeletons[:2]
    for k, (sk, th) in enumerate(zip(sks, pair_motions["wrestle"], strict=True)):
        P = sk.joint_positions(th)
        trunk = P[:, sk.index["neck"]] - P[:, sk.index["pelvis"]]
        tilt = np.arccos(trunk[:, 2] / np.linalg.norm(trunk, axis=1))
        assert np.median(tilt[N_FRAMES // 2 :]) > np.deg2rad(15)
        Q = sks[1 - k].joint_positions(pair_motions["wrestle"][1 - k])
        upper = [
            sks[1 - k].index[n] for n in ("neck", "shoulder_l", "shoulder_r", "elbow_l", "elbow_r")
        ]
        for side in ("l", "r"):
            wr = P[:, sk.index[f"wrist_{side}"]]
            near = np.linalg.norm(Q[:, upper] - wr[:, None], axis=2).min(axis=1)
            assert np.median(near[N_FRAMES // 2 :]) < 0.2


def test_arms_cross_in_front(pair_motions, skeletons):
    sks = skeletons[:2]
    a, b = pair_motions["arms_crossing"]
    pa, pb = sks[0].joint_positions(a), sks[1].joint_positions(b)
    # A reaches with the right hand, B with the left; both hands end up past the other person.
    ha, hb = pa[:, sks[0].index["wrist_r"]], pb[:, sks[1].index["wrist_l"]]
    ca, cb = torso_centres(sks[0], a), torso_centres(sks[1], b)
    axis = (cb - ca) / np.linalg.norm(cb - ca, axis=1, keepdims=True)
    along_a = np.einsum("nk,nk->n", ha - ca, axis) / np.linalg.norm(cb - ca, axis=1)
    along_b = np.einsum("nk,nk->n", hb - ca, axis) / np.linalg.norm(cb - ca, axis=1)
    crossed = (along_a > 0.6) & (along_b < 0.4)
    assert crossed.any()


def test_more_persons_walk_past(skeletons, artifacts):
    thetas = make_motion("hug", skeletons, N_FRAMES, FPS, SEED)
    assert len(thetas) == 4
    centres = [torso_centres(sk, th) for sk, th in zip(skeletons, thetas, strict=True)]
    for i in range(4):
        for j in range(i + 1, 4):
            assert np.linalg.norm(centres[i] - centres[j], axis=1).min() > MIN_TORSO_DISTANCE_M
    for c in centres[2:]:
        assert np.linalg.norm(np.diff(c[:, :2], axis=0), axis=1).sum() > 0.5
        assert np.linalg.norm(c[:, :2], axis=1).max() < MAX_RADIUS_M
    for sk, th in zip(skeletons, thetas, strict=True):
        assert np.abs(lowest_foot_height(sk, th)).max() < FLOOR_TOL_M
        assert _speed(sk, th, FPS) < MAX_JOINT_SPEED_M_S
    stick_figure_strip(
        skeletons,
        thetas,
        np.linspace(0, N_FRAMES - 1, 6).astype(int),
        artifacts / "motion_hug_4.png",
        title="hug, 4 persons",
    )
