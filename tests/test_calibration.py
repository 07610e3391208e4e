"""Tests of worker.vision.calibration: real EasyMocap / Pose2Sim TOML / Qualisys files, round trips
through every writer, refusal of bad calibrations, and the synthetic camera ring."""

from __future__ import annotations

import itertools
import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import tomli_w
from PIL import Image

from worker.vision.calibration import (
    Calibration,
    CalibrationError,
    read_calibration,
    read_easymocap,
    synthetic_ring,
    validate_camera,
    write_calibration_json,
    write_easymocap,
    write_toml,
)
from worker.vision.calibration.easymocap import estimate_image_size
from worker.vision.calibration.json_format import calibration_from_dict, calibration_to_dict
from worker.vision.cameras import Camera, CameraError

ROUND_TRIP_TOL = 1e-9
"""Every array of a calibration after write -> read (absolute)."""
ORTHONORMAL_TOL = 1e-12
"""max |R^T R - I| of every stored rotation."""
RIG_DISTANCE_REL_TOL = 0.05
"""Qualisys vs TOML calibration of one rig: relative difference of camera-to-camera
distances."""
FOCAL_REL_TOL = 0.02
"""Qualisys vs TOML calibration of one rig: relative difference of focal lengths."""
K1_ABS_TOL = 0.03
"""Qualisys vs TOML calibration of one rig: absolute difference of k1."""
AXES_MEET_TOL_M = 0.3
"""Distance of each real rig camera's optical axis from the point nearest to all axes, m."""
RING_CENTRE_TOL_PX = 1e-6
"""How far from the image centre a ring camera sees its look_at point."""
REPROJECT_TOL_PX = 1e-6

EASYMOCAP = "zhu-lebin__trackmesh_gui"
POSE2SIM = Path("perfanalytics__pose2sim/Pose2Sim")
QCA = POSE2SIM / "Demo_MultiPerson/calibration/Calib.qca.txt"
TOML = POSE2SIM / "Demo_SinglePerson/calibration/Calib_scene.toml"

GOOD_K = [[800.0, 0.0, 319.5], [0.0, 800.0, 239.5], [0.0, 0.0, 1.0]]


def assert_valid_rotations(cal: Calibration) -> None:
    for cam in cal:
        assert np.abs(cam.R.T @ cam.R - np.eye(3)).max() <= ORTHONORMAL_TOL, cam.name
        assert np.linalg.det(cam.R) == pytest.approx(1.0, abs=ORTHONORMAL_TOL), cam.name


def random_calibration(seed: int, n: int = 5) -> Calibration:
    rng = np.random.default_rng(seed)
    ring = synthetic_ring(n, 640, 480, seed=seed)
    cams = []
    for cam in ring:
        dist = np.array(
            [
                rng.uniform(-0.2, 0.2),
                rng.uniform(-0.05, 0.05),
                1e-3,
                -1e-3,
                rng.uniform(-0.01, 0.01),
            ]
        )
        K = cam.K.copy()
        K[0, 0] *= rng.uniform(0.9, 1.1)
        K[0, 2] += rng.uniform(-5, 5)
        cams.append(Camera(cam.name, cam.width, cam.height, K, dist, cam.R, cam.t))
    return Calibration(tuple(cams), up=(0.0, 0.0, 1.0))


# ----------------------------------------------------------------------------- real files


def test_easymocap_real_studio(testdata):
    cal = read_calibration(testdata(EASYMOCAP))
    assert len(cal) == 11
    assert len(cal.skipped) == 21
    assert set(cal.names) == {"11", "12", "13", "15", "17", "19", "25", "27", "31", "7", "9"}
    assert set(cal.names).isdisjoint(cal.skipped)
    assert_valid_rotations(cal)
    # no image size in the file: estimated, and said so
    assert all(cam.size == (1920, 1080) for cam in cal)
    assert any("estimated 1920x1080" in w for w in cal.warnings)
    # the stored rotation is the file's Rot_ matrix, to its 6 printed decimals
    fs = cv2.FileStorage(str(testdata(EASYMOCAP) / "extri.yml"), cv2.FILE_STORAGE_READ)
    np.testing.assert_allclose(cal.camera("11").R, fs.getNode("Rot_11").mat(), atol=2e-6)
    np.testing.assert_allclose(cal.camera("11").t, fs.getNode("T_11").mat().ravel(), atol=1e-12)
    fs.release()


def test_easymocap_paths_and_image_sizes(testdata):
    folder = testdata(EASYMOCAP)
    by_folder = read_calibration(folder)
    for path in (folder / "intri.yml", folder / "extri.yml"):
        assert read_calibration(path).isclose(by_folder, atol=0.0)
    sizes = {n: (1923, 1080) for n in by_folder.names}
    cal = read_easymocap(folder, image_sizes=sizes)
    assert all(cam.size == (1923, 1080) for cam in cal)
    assert cal.warnings == ()


def test_real_distortion_corners_are_not_invertible(testdata):
    """Camera '9' of the studio has k2 = -1.6: its radial profile turns over inside the
    image, so corner pixels have no ray. pixel_rays marks them NaN; the rest round-trip."""
    cam = read_calibration(testdata(EASYMOCAP)).camera("9")
    rays = cam.pixel_rays(scale=0.1)
    finite = np.isfinite(rays).all(axis=-1)
    assert finite[rays.shape[0] // 2, rays.shape[1] // 2]
    assert not finite[0, 0]
    grid = cam.pixel_grid(scale=0.1)
    reproj = cam.project(cam.center + rays[finite])
    assert np.abs(reproj - grid[finite]).max() <= REPROJECT_TOL_PX
    with pytest.raises(CameraError, match="not invertible"):
        cam.backproject(np.array([[0.0, 0.0]]))


def test_qualisys_and_toml_describe_the_same_rig(testdata):
    qca = read_calibration(testdata(QCA))
    toml = read_calibration(testdata(TOML))
    assert qca.names == ["cam01", "cam02", "cam03", "cam04"]
    assert len(toml) == 4
    assert_valid_rotations(qca)
    assert_valid_rotations(toml)
    for a, b in zip(qca, toml, strict=True):
        assert a.size == b.size == (1088, 1920)
        assert a.K[0, 0] == pytest.approx(b.K[0, 0], rel=FOCAL_REL_TOL)
        assert abs(a.dist[0] - b.dist[0]) <= K1_ABS_TOL
    cq, ct = qca.centers, toml.centers
    for i, j in itertools.combinations(range(4), 2):
        dq, dt = np.linalg.norm(cq[i] - cq[j]), np.linalg.norm(ct[i] - ct[j])
        assert abs(dq - dt) / dt <= RIG_DISTANCE_REL_TOL, (i, j, dq, dt)


@pytest.mark.parametrize("path", [QCA, TOML])
def test_rig_cameras_look_at_the_capture_volume(testdata, path):
    """The optical axes of a rig nearly meet at one point in front of every camera, and that
    point appears inside every image (a sign conversion error would break all three)."""
    cal = read_calibration(testdata(path))
    normal_matrix, rhs = np.zeros((3, 3)), np.zeros(3)
    for cam in cal:  # least-squares point nearest to all optical axes
        proj = np.eye(3) - np.outer(cam.R[2], cam.R[2])
        normal_matrix += proj
        rhs += proj @ cam.center
    meet = np.linalg.solve(normal_matrix, rhs)
    for cam in cal:
        v = meet - cam.center
        assert v @ cam.R[2] > 1.0, cam.name  # in front, metres
        assert np.linalg.norm(v - (v @ cam.R[2]) * cam.R[2]) <= AXES_MEET_TOL_M, cam.name
        px = cam.project(meet[None])[0]
        assert 0 <= px[0] < cam.width and 0 <= px[1] < cam.height, cam.name


def test_qualisys_is_z_up_with_image_y_down(testdata):
    """Qualisys worlds are z up: each camera's image "down" axis points down in the world."""
    cal = read_calibration(testdata(QCA))
    for cam in cal:
        assert cam.R[1] @ cal.up < -0.5, cam.name
        assert cam.center[2] > 1.0, cam.name  # cameras on tripods, ~1.7-2.1 m


# ----------------------------------------------------------------------------- round trips


def test_json_round_trip(tmp_path):
    cal = random_calibration(1)
    path = write_calibration_json(cal, tmp_path / "calibration.json")
    back = read_calibration(path)
    assert back.isclose(cal, atol=ROUND_TRIP_TOL)
    again = read_calibration(write_calibration_json(back, tmp_path / "again.json"))
    assert again.isclose(cal, atol=ROUND_TRIP_TOL)
    # a folder holding calibration.json reads too
    assert read_calibration(tmp_path).isclose(cal, atol=ROUND_TRIP_TOL)


def test_json_units_and_optional_dist():
    data = calibration_to_dict(random_calibration(2, n=2))
    data["units"] = "mm"
    for cam in data["cameras"]:
        cam["t"] = [1000.0 * v for v in cam["t"]]
        del cam["dist"]
    cal = calibration_from_dict(data)
    ref = random_calibration(2, n=2)
    for a, b in zip(cal, ref, strict=True):
        np.testing.assert_allclose(a.t, b.t, atol=1e-12)
        assert not np.any(a.dist)
    assert cal.units == "m"


def test_easymocap_round_trip(tmp_path):
    cal = random_calibration(3)
    write_easymocap(cal, tmp_path)
    assert (tmp_path / "intri.yml").is_file() and (tmp_path / "extri.yml").is_file()
    back = read_calibration(tmp_path)
    assert back.isclose(cal, atol=ROUND_TRIP_TOL)
    assert back.skipped == () and back.warnings == ()


def test_easymocap_real_file_round_trip(testdata, tmp_path):
    cal = read_calibration(testdata(EASYMOCAP))
    write_easymocap(cal, tmp_path)
    assert read_calibration(tmp_path / "intri.yml").isclose(cal, atol=ROUND_TRIP_TOL)


def test_toml_round_trip(tmp_path, testdata):
    for cal in (random_calibration(4), read_calibration(testdata(TOML))):
        path = write_toml(cal, tmp_path / "calibration.toml")
        assert read_calibration(path).isclose(cal, atol=ROUND_TRIP_TOL)


def test_qualisys_to_json_round_trip(tmp_path, testdata):
    cal = read_calibration(testdata(QCA))
    back = read_calibration(write_calibration_json(cal, tmp_path / "c.json"))
    assert back.isclose(cal, atol=ROUND_TRIP_TOL)


# ----------------------------------------------------------------------------- EasyMocap details


def _write_yaml(path: Path, names: list[str], entries: dict[str, object]) -> None:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.startWriteStruct("names", cv2.FileNode_SEQ)
    for n in names:
        fs.write("", n)
    fs.endWriteStruct()
    for key, value in entries.items():
        fs.write(key, value)
    fs.release()


def _easymocap_pair(folder: Path, intri_names, extri_names, rot=None, with_size=False):
    folder.mkdir(parents=True, exist_ok=True)
    intri = {}
    for n in intri_names:
        intri[f"K_{n}"] = np.array(GOOD_K)
        intri[f"dist_{n}"] = np.zeros((1, 5))
        if with_size:
            intri[f"H_{n}"] = 480
            intri[f"W_{n}"] = 640
    extri = {}
    for n in extri_names:
        extri[f"R_{n}"] = np.array([[0.1], [0.2], [0.3]])
        if rot is not None:
            extri[f"Rot_{n}"] = rot
        extri[f"T_{n}"] = np.array([[0.0], [0.0], [3.0]])
    _write_yaml(folder / "intri.yml", intri_names, intri)
    _write_yaml(folder / "extri.yml", extri_names, extri)


def test_easymocap_skips_cameras_without_both_files(tmp_path):
    _easymocap_pair(tmp_path, ["a", "b", "c"], ["b", "c", "d"], with_size=True)
    cal = read_calibration(tmp_path)
    assert cal.names == ["b", "c"]
    assert cal.skipped == ("a", "d")


def test_easymocap_image_size_from_images_next_to_files(tmp_path):
    _easymocap_pair(tmp_path, ["a", "b"], ["a", "b"])
    (tmp_path / "images" / "a").mkdir(parents=True)
    Image.new("RGB", (320, 200)).save(tmp_path / "images" / "a" / "000000.png")
    cal = read_calibration(tmp_path)
    assert cal.camera("a").size == (320, 200)
    assert cal.camera("b").size == (640, 480)  # estimated from cx = 319.5, cy = 239.5
    assert any("'a'" in w and "media" in w for w in cal.warnings)
    assert any("['b']" in w and "estimated 640x480" in w for w in cal.warnings)


def test_estimate_image_size_snaps_or_rounds():
    assert estimate_image_size(np.array([[1000.0, 530.0], [960.0, 545.0]])) == (1920, 1080)
    assert estimate_image_size(np.array([[539.5, 959.5]])) == (1080, 1920)
    assert estimate_image_size(np.array([[99.5, 49.5]])) == (200, 100)


def test_easymocap_refuses_rotation_mismatch(tmp_path):
    _easymocap_pair(tmp_path, ["a"], ["a"], rot=np.eye(3), with_size=True)
    with pytest.raises(CalibrationError, match=r"camera 'a', field 'Rot_a': disagrees") as exc:
        read_calibration(tmp_path)
    assert exc.value.camera == "a" and exc.value.field == "Rot_a"
    assert "extri.yml" in str(exc.value)


def test_easymocap_refuses_missing_intrinsics(tmp_path):
    _easymocap_pair(tmp_path, ["a"], ["a"], with_size=True)
    _write_yaml(tmp_path / "intri.yml", ["a"], {"dist_a": np.zeros((1, 5))})
    with pytest.raises(CalibrationError, match=r"camera 'a', field 'K_a': missing"):
        read_calibration(tmp_path)


# ----------------------------------------------------------------------------- refusals


def _camera_dict(**overrides):
    cam = {
        "name": "cam7",
        "width": 640,
        "height": 480,
        "K": GOOD_K,
        "dist": [0.01, 0.0, 0.0, 0.0, 0.0],
        "R": np.eye(3).tolist(),
        "t": [0.0, 0.0, 3.0],
    }
    cam.update(overrides)
    return {k: v for k, v in cam.items() if v is not None}


REFUSALS = [
    ("R", {"R": [[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}, "not orthonormal"),
    ("R", {"R": np.diag([1.0, 1.0, -1.0]).tolist()}, r"det\(R\)"),
    ("R", {"R": [[1.0, 0.0], [0.0, 1.0]]}, r"expected shape \(3, 3\)"),
    ("K", {"K": [[800.0, 0.0], [0.0, 800.0]]}, r"expected shape \(3, 3\), got \(2, 2\)"),
    ("K", {"K": [[-800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]]}, "focal lengths must be positive"),
    ("K", {"K": [[800.0, 0, 320], [0, 0.0, 240], [0, 0, 1]]}, "focal lengths must be positive"),
    ("K", {"K": [[800.0, 0, 320], [0, 800.0, 240], [0, 1, 1]]}, "last row"),
    ("K", {"K": [[np.nan, 0, 320], [0, 800.0, 240], [0, 0, 1]]}, "NaN"),
    ("R", {"R": [[np.nan, 0, 0], [0, 1.0, 0], [0, 0, 1]]}, "NaN"),
    ("t", {"t": [0.0, float("inf"), 3.0]}, "NaN or inf"),
    ("t", {"t": [0.0, 3.0]}, r"expected shape \(3,\)"),
    ("dist", {"dist": [0.1, 0.0, np.nan, 0.0, 0.0]}, "NaN"),
    ("dist", {"dist": [0.1, 0.0, 0.0]}, "3 coefficients; expected 4"),
    ("dist", {"dist": [0.1, 0.0, 0.0, 0.0, 0.0, 0.0]}, "6 coefficients"),
    ("dist", {"dist": [0.1, 0.0, 0.0, 0.0, 0.0, 0.2, 0.0, 0.0]}, "rational model"),
    ("width", {"width": None}, "image size missing"),
    ("height", {"height": None}, "image size missing"),
    ("width", {"width": 0}, "positive integer"),
    ("height", {"height": -480}, "positive integer"),
    ("width", {"width": 640.5}, "positive integer"),
    ("height", {"height": float("nan")}, "NaN"),
]


@pytest.mark.parametrize(("field", "override", "detail"), REFUSALS)
def test_refusals_name_camera_and_field(field, override, detail):
    data = {"cameras": [_camera_dict(name="cam0"), _camera_dict(**override)]}
    with pytest.raises(CalibrationError) as exc:
        calibration_from_dict(data)
    message = str(exc.value)
    assert f"camera 'cam7', field '{field}'" in message
    assert re.search(detail, message), message
    assert exc.value.camera == "cam7" and exc.value.field == field


def test_refusal_in_a_file_names_the_file(tmp_path):
    data = {"cameras": [_camera_dict(R=np.diag([1.0, -1.0, 1.0]).tolist())]}
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match=r"calibration\.json: camera 'cam7', field 'R'"):
        read_calibration(path)


def test_refuses_duplicate_camera_names():
    data = {"cameras": [_camera_dict(), _camera_dict()]}
    with pytest.raises(CalibrationError, match=r"camera 'cam7', field 'name': duplicate"):
        calibration_from_dict(data)


def test_refuses_missing_fields():
    cam = _camera_dict()
    del cam["R"]
    with pytest.raises(CalibrationError, match=r"camera 'cam7', field 'R': missing"):
        calibration_from_dict({"cameras": [cam]})
    with pytest.raises(CalibrationError, match=r"field 'cameras'"):
        calibration_from_dict({"cameras": []})


def test_accepts_four_coefficients_and_near_rotations():
    rot = np.round(cv2.Rodrigues(np.array([0.3, -0.2, 0.1]))[0], 6)  # 6 printed decimals
    cam = validate_camera("c", 640, 480, GOOD_K, [0.1, 0.01, 1e-3, 2e-3], rot, [0, 0, 1])
    np.testing.assert_array_equal(cam.dist, [0.1, 0.01, 1e-3, 2e-3, 0.0])
    assert np.abs(cam.R.T @ cam.R - np.eye(3)).max() <= ORTHONORMAL_TOL
    np.testing.assert_allclose(cam.R, rot, atol=1e-5)
    cam8 = validate_camera("c", 640, 480, GOOD_K, [0.1, 0, 0, 0, 0.02, 0, 0, 0], rot, [0, 0, 1])
    np.testing.assert_array_equal(cam8.dist, [0.1, 0, 0, 0, 0.02])


def _toml_cam(**overrides):
    table = {
        "name": "cam3",
        "size": [640.0, 480.0],
        "matrix": GOOD_K,
        "distortions": [0.0, 0.0, 0.0, 0.0],
        "rotation": [0.1, 0.2, 0.3],
        "translation": [0.0, 0.0, 3.0],
        "fisheye": False,
    }
    table.update(overrides)
    return table


def test_toml_refusals(tmp_path):
    path = tmp_path / "calibration.toml"
    cases = [
        ({"fisheye": True}, "field 'fisheye': fisheye = true is not supported"),
        ({"distortions": [0.1, 0.2]}, "field 'distortions': 2 coefficients"),
        ({"matrix": [[1.0, 0.0], [0.0, 1.0]]}, r"field 'matrix': expected shape \(3, 3\)"),
        ({"size": [640.0]}, r"field 'size': expected \[width, height\]"),
        ({"size": [0.0, 480.0]}, "field 'width': must be a positive integer"),
        ({"rotation": [0.1, 0.2]}, "field 'rotation'"),
    ]
    for override, expected in cases:
        path.write_text(tomli_w.dumps({"cam_1": _toml_cam(**override)}))
        with pytest.raises(CalibrationError) as exc:
            read_calibration(path)
        assert "camera 'cam3'" in str(exc.value), str(exc.value)
        assert re.search(expected, str(exc.value)), str(exc.value)


def test_toml_duplicate_names(tmp_path):
    path = tmp_path / "calibration.toml"
    path.write_text(tomli_w.dumps({"cam_1": _toml_cam(), "cam_2": _toml_cam()}))
    with pytest.raises(CalibrationError, match=r"camera 'cam3', field 'name': duplicate"):
        read_calibration(path)


def test_qualisys_refusals(testdata, tmp_path):
    text = testdata(QCA).read_text()
    bad = tmp_path / "bad.qca.txt"
    bad.write_text(text.replace('focalLengthU="107599.671875"', 'focalLengthU="-5"', 1))
    with pytest.raises(CalibrationError, match=r"camera 'cam01', field 'K': focal lengths"):
        read_calibration(bad)
    bad.write_text(text.replace('r11="0.5536380477336265"', 'r11="nan"', 1))
    with pytest.raises(CalibrationError, match=r"camera 'cam01', field 'transform.r11': NaN"):
        read_calibration(bad)
    bad.write_text(text.replace('viewrotation="0"', 'viewrotation="90"', 1))
    with pytest.raises(CalibrationError, match=r"camera 'cam01', field 'viewrotation'"):
        read_calibration(bad)
    bad.write_text(text.replace('serial="cam02"', 'serial="cam01"', 1))
    with pytest.raises(CalibrationError, match=r"camera 'cam01', field 'name': duplicate"):
        read_calibration(bad)
    inactive = tmp_path / "inactive.qca.txt"
    inactive.write_text(text.replace('active="1"', 'active="0"', 1))
    cal = read_calibration(inactive)
    assert cal.names == ["cam02", "cam03", "cam04"] and cal.skipped == ("cam01",)


def test_unknown_format_and_missing_file(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(CalibrationError, match="unknown calibration format"):
        read_calibration(tmp_path / "notes.txt")
    with pytest.raises(CalibrationError, match="file not found"):
        read_calibration(tmp_path / "missing.json")
    with pytest.raises(CalibrationError, match="no calibration found"):
        read_calibration(tmp_path)


def test_camera_lookup_lists_known_names():
    cal = synthetic_ring(3)
    assert cal.camera("cam01").name == "cam01"
    with pytest.raises(KeyError, match=r"known cameras: \['cam00', 'cam01', 'cam02'\]"):
        cal.camera("nope")


# ----------------------------------------------------------------------------- synthetic ring


def test_ring_sees_look_at_at_image_centre():
    look_at = (0.3, -0.2, 0.9)
    cal = synthetic_ring(8, 800, 600, radius=3.5, heights=(1.0, 2.5), look_at=look_at, seed=5)
    assert len(cal) == 8 and len(set(cal.names)) == 8
    assert_valid_rotations(cal)
    centre = np.array([(800 - 1) / 2, (600 - 1) / 2])
    for cam in cal:
        px, depth = cam.project_with_depth(np.array([look_at]))
        assert np.abs(px[0] - centre).max() <= RING_CENTRE_TOL_PX
        assert depth[0] > 0
        horizontal = np.linalg.norm(cam.center[:2] - np.array(look_at[:2]))
        assert horizontal == pytest.approx(3.5, abs=1e-9)
        # world up is up in the image
        above = cam.project(np.array([look_at]) + [0.0, 0.0, 0.5])[0]
        assert above[1] < px[0, 1]
    heights = cal.centers[:, 2]
    assert heights.max() - heights.min() > 1.0


def test_ring_is_deterministic_and_covers_the_volume():
    a, b = synthetic_ring(seed=3), synthetic_ring(seed=3)
    assert a.isclose(b, atol=0.0)
    assert not synthetic_ring(seed=4).isclose(a, atol=1e-3)
    # a 2 m tall, 0.8 m radius cylinder around the default look_at is inside every image
    theta = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    ring_pts = np.stack([0.8 * np.cos(theta), 0.8 * np.sin(theta), np.zeros_like(theta)], 1)
    cylinder = np.concatenate([ring_pts, ring_pts + [0, 0, 2.0]])
    for cam in a:
        px, depth = cam.project_with_depth(cylinder)
        assert np.all(depth > 0)
        assert np.all((px >= 0) & (px <= [cam.width - 1, cam.height - 1])), cam.name


def test_ring_azimuths_are_spread():
    cal = synthetic_ring(6, seed=None)
    az = np.sort(np.arctan2(cal.centers[:, 1], cal.centers[:, 0]) % (2 * np.pi))
    np.testing.assert_allclose(np.diff(az), 2 * np.pi / 6, atol=1e-9)
