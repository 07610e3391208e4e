"""BVH reading, writing and forward kinematics, on the CMU salsa pair (SecondLife skeleton)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from testdata_files import FindTestdata

from worker.vision.synth.bvh import BvhError, BvhMotion, read_bvh, write_bvh
from worker.vision.synth.retarget import source_leg_length

BVH_DIR = Path("beemsoft__webxr-handtracking-playground/public/shared/bvh")
LEAD = BVH_DIR / "60/60_10_scaled.bvh"
FOLLOW = BVH_DIR / "61/61_10_scaled.bvh"

#: SOURCES.md: 43 joints (End Sites not counted), 132 channels, 1197 frames at 120 Hz.
EXPECTED_JOINTS = 43
EXPECTED_END_SITES = 14
EXPECTED_CHANNELS = 132
EXPECTED_FRAMES = 1197
FRAME_TIME_S = 1.0 / 120.0
FRAME_TIME_TOL_S = 1e-6  # the file says 0.008333
ROUND_TRIP_TOL = 1e-6  # file units and degrees
FK_TOL = 1e-9
#: The uploader scaled the figures to about 1.3 units tall; eye level is lower than that.
STATURE_UNITS = (1.2, 1.4)
EYE_LEVEL_UNITS = (1.05, 1.3)
#: Our skeleton's hip-to-ankle length as a fraction of stature (0.530 - 0.039, Drillis-Contini).
LEG_FRACTION = 0.491


@pytest.fixture(scope="module")
def lead(testdata: FindTestdata) -> BvhMotion:
    return read_bvh(testdata(LEAD))


@pytest.fixture(scope="module")
def follow(testdata: FindTestdata) -> BvhMotion:
    return read_bvh(testdata(FOLLOW))


def test_parse_counts(lead: BvhMotion, follow: BvhMotion) -> None:
    for m in (lead, follow):
        sk = m.skeleton
        assert sk.n_joints == EXPECTED_JOINTS  # End Sites excluded
        assert len(sk.end_sites) == EXPECTED_END_SITES
        assert sk.n_channels == EXPECTED_CHANNELS
        assert m.values.shape == (EXPECTED_FRAMES, EXPECTED_CHANNELS)
        assert abs(m.frame_time_s - FRAME_TIME_S) < FRAME_TIME_TOL_S
        assert sk.names[0] == "hip" and sk.parents[0] == -1
        assert sk.channels[0] == (
            "Xposition",
            "Yposition",
            "Zposition",
            "Zrotation",
            "Yrotation",
            "Xrotation",
        )
        assert all(c == ("Zrotation", "Xrotation", "Yrotation") for c in sk.channels[1:])
        for name in ("lThigh", "rThigh", "lShldr", "rHand", "lFoot", "head"):
            sk.index(name)
    assert lead.skeleton.names == follow.skeleton.names


def test_write_read_round_trip(lead: BvhMotion, tmp_path: Path) -> None:
    path = tmp_path / "lead.bvh"
    write_bvh(lead, path)
    again = read_bvh(path)
    sk, sk2 = lead.skeleton, again.skeleton
    assert sk2.names == sk.names
    np.testing.assert_array_equal(sk2.parents, sk.parents)
    assert sk2.channels == sk.channels
    np.testing.assert_allclose(sk2.offsets, sk.offsets, atol=ROUND_TRIP_TOL, rtol=0)
    assert sorted(sk2.end_sites) == sorted(sk.end_sites)
    for j, off in sk.end_sites.items():
        np.testing.assert_allclose(sk2.end_sites[j], off, atol=ROUND_TRIP_TOL, rtol=0)
    assert abs(again.frame_time_s - lead.frame_time_s) < ROUND_TRIP_TOL
    np.testing.assert_allclose(again.values, lead.values, atol=ROUND_TRIP_TOL, rtol=0)


def test_round_trip_of_arbitrary_values(lead: BvhMotion, tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    values = rng.uniform(-180, 180, size=(5, lead.skeleton.n_channels))
    motion = BvhMotion(lead.skeleton, 1.0 / 30.0, values)
    write_bvh(motion, tmp_path / "r.bvh")
    again = read_bvh(tmp_path / "r.bvh")
    np.testing.assert_allclose(again.values, values, atol=ROUND_TRIP_TOL, rtol=0)
    assert abs(again.frame_time_s - 1.0 / 30.0) < 1e-9


def test_forward_kinematics_matches_explicit_chain(lead: BvhMotion) -> None:
    """lHand's position at a few frames by composing Trans(offset) Rz Rx Ry by hand."""
    sk = lead.skeleton
    starts = sk.channel_starts
    G = lead.global_positions()
    R = lead.global_rotations()
    target = sk.index("lHand")
    chain = [target]
    while sk.parents[chain[-1]] >= 0:
        chain.append(int(sk.parents[chain[-1]]))
    chain.reverse()
    for f in (0, 400, 1196):
        M = np.eye(4)
        for j in chain:
            vals = lead.values[f, starts[j] : starts[j + 1]]
            local = np.eye(4)
            local[:3, 3] = sk.offsets[j]
            if j == 0:
                local[:3, 3] += vals[:3]
                rot = Rotation.from_euler("ZYX", vals[3:], degrees=True)
            else:
                rot = Rotation.from_euler("ZXY", vals, degrees=True)
            local[:3, :3] = rot.as_matrix()
            M = M @ local
        np.testing.assert_allclose(G[f, target], M[:3, 3], atol=FK_TOL)
        np.testing.assert_allclose(R[f, target], M[:3, :3], atol=FK_TOL)


def test_figure_size(lead: BvhMotion, follow: BvhMotion) -> None:
    """About 1.3 units tall (SOURCES.md), Y up, floor at 0."""
    for m in (lead, follow):
        stature = source_leg_length(m) / LEG_FRACTION
        assert STATURE_UNITS[0] < stature < STATURE_UNITS[1]
        P = m.global_positions()
        _, ends = m.end_site_positions()
        pts = np.concatenate([P[0], ends[0]])
        eye_level = pts[:, 1].max() - pts[:, 1].min()
        assert EYE_LEVEL_UNITS[0] < eye_level < EYE_LEVEL_UNITS[1]
        assert abs(pts[:, 1].min()) < 0.1  # the toes are near y = 0


def test_malformed_files_are_refused(lead: BvhMotion, tmp_path: Path) -> None:
    path = tmp_path / "good.bvh"
    write_bvh(lead, path)
    text = path.read_text()
    (tmp_path / "short.bvh").write_text(text.rsplit("\n", 3)[0] + "\n")
    with pytest.raises(BvhError, match="values expected"):
        read_bvh(tmp_path / "short.bvh")
    (tmp_path / "chan.bvh").write_text(text.replace("Zrotation", "Wrotation", 1))
    with pytest.raises(BvhError, match="unknown channel"):
        read_bvh(tmp_path / "chan.bvh")
    (tmp_path / "nomotion.bvh").write_text(text.split("MOTION")[0])
    with pytest.raises(BvhError, match="no MOTION"):
        read_bvh(tmp_path / "nomotion.bvh")
    with pytest.raises(BvhError, match="expected shape"):
        BvhMotion(lead.skeleton, 0.01, np.zeros((2, 5)))
