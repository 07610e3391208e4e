"""Bundle loader: happy paths (png, jpg, mp4) and every refusal, with its message."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from worker.vision.bundle import BundleError, load_bundle
from worker.vision.calibration import read_calibration
from worker.vision.cameras import Camera

WIDTH, HEIGHT = 32, 24
"""Frame size of the test bundles, pixels."""

FOCAL_PX = 30.0
"""Focal length of the test cameras, pixels."""

JPEG_MAX_MEAN_ABS_ERROR = 6.0
"""Mean absolute difference (grey levels, 0..255) allowed between a JPEG-compressed smooth
frame and the original."""

VIDEO_MAX_MEAN_ABS_ERROR = 6.0
"""Mean absolute difference (grey levels) allowed between an mp4v-decoded uniform frame and
the level written."""

VIDEO_LEVEL_STEP = 30
"""Grey level step between consecutive frames of the test videos (so frames are told apart)."""


# ---------------------------------------------------------------------- builders
def _cameras(names: list[str], width: int = WIDTH, height: int = HEIGHT) -> list[Camera]:
    """Cameras on a circle of radius 3 m at 1.5 m height, looking at the origin."""
    K = np.array([[FOCAL_PX, 0, (width - 1) / 2], [0, FOCAL_PX, (height - 1) / 2], [0, 0, 1]])
    cams = []
    for i, name in enumerate(names):
        angle = 2 * np.pi * i / len(names)
        eye = np.array([3 * np.cos(angle), 3 * np.sin(angle), 1.5])
        cams.append(Camera.look_at(name, width, height, K, eye, np.zeros(3)))
    return cams


def _write_calibration(path: Path, cams: list[Camera]) -> None:
    """Write calibration.json by hand, in DESIGN.md's format."""
    data = {
        "units": "m",
        "up": [0, 0, 1],
        "cameras": [
            {
                "name": c.name,
                "width": c.width,
                "height": c.height,
                "K": c.K.tolist(),
                "dist": c.dist.tolist(),
                "R": c.R.tolist(),
                "t": c.t.tolist(),
            }
            for c in cams
        ],
    }
    path.write_text(json.dumps(data))


def _frame(cam_index: int, frame_index: int) -> np.ndarray:
    """A distinct random (H, W, 3) uint8 RGB frame per camera and frame."""
    rng = np.random.default_rng(1000 * cam_index + frame_index)
    return rng.integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8)


def _smooth_frame(cam_index: int, frame_index: int) -> np.ndarray:
    """A smooth gradient frame (JPEG keeps it close): (H, W, 3) uint8 RGB."""
    y, x = np.mgrid[0:HEIGHT, 0:WIDTH]
    r = (x * 255 / (WIDTH - 1)).astype(np.uint8)
    g = (y * 255 / (HEIGHT - 1)).astype(np.uint8)
    b = np.full_like(r, (40 * cam_index + 20 * frame_index) % 256)
    return np.stack([r, g, b], axis=-1)


def _make_bundle(
    root: Path,
    names: tuple[str, ...] = ("cam0", "cam1", "cam2"),
    n_frames: int = 4,
    suffix: str = ".png",
    calibration: bool = True,
) -> Path:
    """cameras/<cam>/<frame><suffix> for every camera and frame, plus calibration.json."""
    for ci, name in enumerate(names):
        folder = root / "cameras" / name
        folder.mkdir(parents=True)
        for fi in range(n_frames):
            pixels = _frame(ci, fi) if suffix == ".png" else _smooth_frame(ci, fi)
            Image.fromarray(pixels).save(folder / f"{fi:06d}{suffix}")
    if calibration:
        _write_calibration(root / "calibration.json", _cameras(list(names)))
    return root


def _write_video(path: Path, n_frames: int, width: int = WIDTH, height: int = HEIGHT) -> None:
    """An mp4v video whose frame i is uniform grey level i * VIDEO_LEVEL_STEP."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (width, height))
    assert writer.isOpened()
    for i in range(n_frames):
        writer.write(np.full((height, width, 3), i * VIDEO_LEVEL_STEP, dtype=np.uint8))
    writer.release()


def _problems(excinfo: pytest.ExceptionInfo[BundleError]) -> str:
    return "\n".join(excinfo.value.problems)


# ---------------------------------------------------------------------- happy paths
def test_png_bundle_reads_frames_masks_plates_and_ground_truth(tmp_path: Path) -> None:
    # calibration order (cam2, cam0, cam1) is kept, not the alphabetical folder order.
    root = _make_bundle(tmp_path / "b", names=("cam0", "cam1", "cam2"))
    _write_calibration(root / "calibration.json", _cameras(["cam2", "cam0", "cam1"]))
    (root / "masks" / "cam1").mkdir(parents=True)
    mask = np.zeros((HEIGHT, WIDTH), dtype=np.uint8)
    mask[5:15, 10:20] = 255
    Image.fromarray(mask).save(root / "masks" / "cam1" / "000002.png")
    (root / "backgrounds").mkdir()
    Image.fromarray(_frame(9, 9)).save(root / "backgrounds" / "cam0.png")
    (root / "templates").mkdir()
    (root / "templates" / "alice.glb").write_bytes(b"glTF")
    (root / "initial_poses.json").write_text("{}")
    labels = np.zeros((HEIGHT, WIDTH), dtype=np.uint8)
    labels[2:10, 3:8] = 1
    labels[12:20, 20:30] = 2
    (root / "ground_truth" / "labels" / "cam2").mkdir(parents=True)
    Image.fromarray(labels).save(root / "ground_truth" / "labels" / "cam2" / "000001.png")

    bundle = load_bundle(root, check_images="all")

    assert bundle.cameras == ["cam2", "cam0", "cam1"]
    assert bundle.frames == ["000000", "000001", "000002", "000003"]
    assert bundle.n_frames == 4
    assert bundle.calibration.names == ["cam2", "cam0", "cam1"]
    for ci, name in enumerate(("cam0", "cam1", "cam2")):
        for fi in range(4):
            image = bundle.image(name, fi)
            assert image.dtype == np.uint8 and image.shape == (HEIGHT, WIDTH, 3)
            np.testing.assert_array_equal(image, _frame(ci, fi))  # RGB order, lossless
    got_mask = bundle.mask("cam1", 2)
    assert got_mask is not None and got_mask.dtype == bool
    np.testing.assert_array_equal(got_mask, mask > 0)
    assert bundle.mask("cam1", 0) is None
    assert bundle.mask("cam0", 2) is None
    np.testing.assert_array_equal(bundle.background("cam0"), _frame(9, 9))
    assert bundle.background("cam1") is None
    assert bundle.templates == {"alice": root.resolve() / "templates" / "alice.glb"}
    assert bundle.initial_poses == root.resolve() / "initial_poses.json"
    assert bundle.has_ground_truth
    got_labels = bundle.ground_truth_labels("cam2", 1)
    assert got_labels is not None and got_labels.dtype == np.uint8
    np.testing.assert_array_equal(got_labels, labels)
    assert bundle.ground_truth_labels("cam2", 0) is None


def test_bare_bundle_has_no_optional_parts(tmp_path: Path) -> None:
    bundle = load_bundle(_make_bundle(tmp_path / "b", n_frames=2))
    assert bundle.templates == {}
    assert bundle.initial_poses is None
    assert not bundle.has_ground_truth
    assert bundle.ground_truth_labels("cam0", 0) is None
    assert bundle.background("cam0") is None
    assert bundle.mask("cam0", 1) is None


def test_jpg_bundle(tmp_path: Path) -> None:
    bundle = load_bundle(_make_bundle(tmp_path / "b", suffix=".jpg"), check_images="all")
    assert bundle.n_frames == 4
    for ci, name in enumerate(bundle.cameras):
        image = bundle.image(name, 3)
        assert image.shape == (HEIGHT, WIDTH, 3) and image.dtype == np.uint8
        error = np.abs(image.astype(float) - _smooth_frame(ci, 3).astype(float)).mean()
        assert error < JPEG_MAX_MEAN_ABS_ERROR


def test_frame_ids_sort_numerically(tmp_path: Path) -> None:
    root = tmp_path / "b"
    for name in ("cam0", "cam1"):
        (root / "cameras" / name).mkdir(parents=True)
        for fid in ("9", "10", "100"):
            Image.fromarray(_frame(0, 0)).save(root / "cameras" / name / f"{fid}.png")
    _write_calibration(root / "calibration.json", _cameras(["cam0", "cam1"]))
    assert load_bundle(root).frames == ["9", "10", "100"]


def test_mp4_bundle_counts_and_decodes_frames(tmp_path: Path) -> None:
    root = tmp_path / "b"
    (root / "cameras").mkdir(parents=True)
    names = ["cam0", "cam1", "cam2"]
    for name in names:
        _write_video(root / "cameras" / f"{name}.mp4", n_frames=7)
    _write_calibration(root / "calibration.json", _cameras(names))

    for mode in ("first", "all", "none"):
        bundle = load_bundle(root, check_images=mode)
        assert bundle.cameras == names
        assert bundle.n_frames == 7
        assert bundle.frames == [f"{i:06d}" for i in range(7)]

    bundle = load_bundle(root)
    order = [0, 1, 2, 5, 5, 3, 6, 0, 4]  # sequential, repeated, back and forward jumps
    for index in order:
        image = bundle.image("cam1", index)
        assert image.shape == (HEIGHT, WIDTH, 3) and image.dtype == np.uint8
        level = index * VIDEO_LEVEL_STEP
        assert abs(image.astype(float).mean() - level) < VIDEO_MAX_MEAN_ABS_ERROR

    copy = pickle.loads(pickle.dumps(bundle))  # e.g. sent to a worker process
    level = 4 * VIDEO_LEVEL_STEP
    assert abs(copy.image("cam2", 4).astype(float).mean() - level) < VIDEO_MAX_MEAN_ABS_ERROR
    bundle.close()
    copy.close()


def test_calibration_given_separately(tmp_path: Path) -> None:
    _write_calibration(tmp_path / "separate.json", _cameras(["cam0", "cam1"]))
    cal = read_calibration(tmp_path / "separate.json")
    root = _make_bundle(tmp_path / "b", names=("cam0", "cam1"), calibration=False)
    bundle = load_bundle(root, cal)
    assert bundle.calibration is cal
    assert bundle.cameras == ["cam0", "cam1"]


def test_given_calibration_wins_over_the_bundles(tmp_path: Path) -> None:
    root = _make_bundle(tmp_path / "b", names=("cam0", "cam1"))
    _write_calibration(root / "calibration.json", _cameras(["cam0", "cam1"], 64, 48))
    _write_calibration(tmp_path / "right.json", _cameras(["cam0", "cam1"]))
    with pytest.raises(BundleError):
        load_bundle(root)
    bundle = load_bundle(root, read_calibration(tmp_path / "right.json"))
    assert bundle.n_frames == 4


def test_bad_arguments_to_accessors(tmp_path: Path) -> None:
    bundle = load_bundle(_make_bundle(tmp_path / "b", n_frames=2))
    with pytest.raises(KeyError, match="cam9"):
        bundle.image("cam9", 0)
    with pytest.raises(IndexError, match="frame index 2 out of range for 2 frames"):
        bundle.image("cam0", 2)
    with pytest.raises(IndexError):
        bundle.mask("cam0", -1)
    with pytest.raises(ValueError, match="check_images"):
        load_bundle(tmp_path / "b", check_images="some")


# ---------------------------------------------------------------------- refusals
def test_refuses_missing_calibration(tmp_path: Path) -> None:
    root = _make_bundle(tmp_path / "b", calibration=False)
    with pytest.raises(BundleError, match="no calibration") as excinfo:
        load_bundle(root)
    assert excinfo.value.problems == [
        "no calibration: calibration.json is not in the bundle and none was given"
    ]


def test_refuses_broken_calibration_json(tmp_path: Path) -> None:
    root = _make_bundle(tmp_path / "b")
    (root / "calibration.json").write_text(json.dumps({"cameras": []}))
    with pytest.raises(BundleError) as excinfo:
        load_bundle(root)
    assert excinfo.value.problems[0].startswith("calibration.json: ")


def test_refuses_uncalibrated_camera_and_camera_without_frames(tmp_path: Path) -> None:
    root = _make_bundle(tmp_path / "b", names=("cam0", "cam1", "extra"))
    _write_calibration(root / "calibration.json", _cameras(["cam0", "cam1", "cam3"]))
    with pytest.raises(BundleError) as excinfo:
        load_bundle(root)
    text = _problems(excinfo)
    assert "camera extra: has frames under cameras/ but no calibration entry" in text
    assert "camera cam3: calibrated but has no frames" in text
    assert len(excinfo.value.problems) == 2
    assert "extra" in str(excinfo.value) and "cam3" in str(excinfo.value)


def test_refuses_empty_camera_folder(tmp_path: Path) -> None:
    root = _make_bundle(tmp_path / "b", names=("cam0", "cam1"))
    for path in (root / "cameras" / "cam1").iterdir():
        path.unlink()
    with pytest.raises(BundleError, match=r"camera cam1: cameras/cam1/ has no frames"):
        load_bundle(root)


def test_refuses_frame_sets_that_differ(tmp_path: Path) -> None:
    root = _make_bundle(tmp_path / "b", names=("cam0", "cam1", "cam2"), n_frames=10)
    (root / "cameras" / "cam1" / "000004.png").unlink()
    Image.fromarray(_frame(0, 0)).save(root / "cameras" / "cam2" / "000042.png")
    with pytest.raises(BundleError) as excinfo:
        load_bundle(root)
    assert excinfo.value.problems == [
        "camera cam1: 1 frame missing that other cameras have: 000004",
        "camera cam2: 1 extra frame that other cameras lack: 000042",
    ]


def test_frame_difference_lists_a_few_examples_and_the_count(tmp_path: Path) -> None:
    root = _make_bundle(tmp_path / "b", names=("cam0", "cam1", "cam2"), n_frames=12)
    for fi in range(1, 10):
        (root / "cameras" / "cam0" / f"{fi:06d}.png").unlink()
    with pytest.raises(BundleError) as excinfo:
        load_bundle(root)
    assert excinfo.value.problems == [
        "camera cam0: 9 frames missing that other cameras have: "
        "000001, 000002, 000003, 000004, 000005, ... (9 in all)"
    ]


def test_refuses_video_frame_counts_that_differ(tmp_path: Path) -> None:
    root = tmp_path / "b"
    (root / "cameras").mkdir(parents=True)
    for name, count in (("cam0", 6), ("cam1", 6), ("cam2", 5)):
        _write_video(root / "cameras" / f"{name}.mp4", n_frames=count)
    _write_calibration(root / "calibration.json", _cameras(["cam0", "cam1", "cam2"]))
    for mode in ("first", "all"):
        with pytest.raises(BundleError) as excinfo:
            load_bundle(root, check_images=mode)
        assert excinfo.value.problems == [
            "video frame counts differ: expected 6 frames, cam2 has 5"
        ]


def test_refuses_corrupt_video(tmp_path: Path) -> None:
    root = tmp_path / "b"
    (root / "cameras").mkdir(parents=True)
    _write_video(root / "cameras" / "cam0.mp4", n_frames=3)
    (root / "cameras" / "cam1.mp4").write_bytes(b"\x00" * 64)
    _write_calibration(root / "calibration.json", _cameras(["cam0", "cam1"]))
    with pytest.raises(BundleError, match=r"cameras/cam1\.mp4: "):
        load_bundle(root)


def test_refuses_unreadable_and_truncated_images(tmp_path: Path) -> None:
    root = _make_bundle(tmp_path / "b", names=("cam0", "cam1"), n_frames=4)
    (root / "cameras" / "cam0" / "000000.png").write_bytes(b"not a png at all")
    truncated = root / "cameras" / "cam1" / "000002.png"
    truncated.write_bytes(truncated.read_bytes()[:60])

    # "first" decodes frame 0 only: the junk file is found, the truncated frame 2 is not.
    with pytest.raises(BundleError) as excinfo:
        load_bundle(root)
    assert len(excinfo.value.problems) == 1
    assert excinfo.value.problems[0].startswith(
        "cameras/cam0/000000.png: unreadable or corrupt image"
    )
    # "all" finds both.
    with pytest.raises(BundleError) as excinfo:
        load_bundle(root, check_images="all")
    assert [p.split(":")[0] for p in excinfo.value.problems] == [
        "cameras/cam0/000000.png",
        "cameras/cam1/000002.png",
    ]
    # "none" loads; reading the bad frame then raises, naming the file.
    bundle = load_bundle(root, check_images="none")
    with pytest.raises(BundleError, match=r"cameras/cam1/000002\.png: unreadable image"):
        bundle.image("cam1", 2)


def test_refuses_truncated_jpeg(tmp_path: Path) -> None:
    # OpenCV would decode this as a partly grey frame without an error.
    root = _make_bundle(tmp_path / "b", names=("cam0", "cam1"), n_frames=2, suffix=".jpg")
    path = root / "cameras" / "cam1" / "000000.jpg"
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(BundleError, match=r"cameras/cam1/000000\.jpg: unreadable or corrupt"):
        load_bundle(root)


def test_refuses_image_size_that_differs_from_calibration(tmp_path: Path) -> None:
    root = _make_bundle(tmp_path / "b", names=("cam0", "cam1"))
    cams = _cameras(["cam0", "cam1"])
    cams[1] = _cameras(["cam0", "cam1"], 64, 48)[1]
    _write_calibration(root / "calibration.json", cams)
    with pytest.raises(BundleError) as excinfo:
        load_bundle(root)
    assert excinfo.value.problems == [
        "cameras/cam1/000000.png: image is 32 x 24 (W x H) but the calibration of camera "
        "cam1 says 64 x 48"
    ]


def test_refuses_video_size_that_differs_from_calibration(tmp_path: Path) -> None:
    root = tmp_path / "b"
    (root / "cameras").mkdir(parents=True)
    _write_video(root / "cameras" / "cam0.mp4", n_frames=3)
    _write_video(root / "cameras" / "cam1.mp4", n_frames=3, width=48, height=32)
    _write_calibration(root / "calibration.json", _cameras(["cam0", "cam1"]))
    with pytest.raises(BundleError) as excinfo:
        load_bundle(root)
    assert excinfo.value.problems == [
        "cameras/cam1.mp4 frame 0: image is 48 x 32 (W x H) but the calibration of camera "
        "cam1 says 32 x 24"
    ]


def test_refuses_mask_and_background_of_wrong_size(tmp_path: Path) -> None:
    root = _make_bundle(tmp_path / "b", names=("cam0", "cam1"))
    (root / "masks" / "cam0").mkdir(parents=True)
    Image.fromarray(np.zeros((10, 12), np.uint8)).save(root / "masks" / "cam0" / "000001.png")
    (root / "backgrounds").mkdir()
    Image.fromarray(np.zeros((10, 12, 3), np.uint8)).save(root / "backgrounds" / "cam1.png")
    with pytest.raises(BundleError) as excinfo:
        load_bundle(root)
    assert excinfo.value.problems == [
        "masks/cam0/000001.png: mask is 12 x 10 (W x H) but the calibration of camera cam0 "
        "says 32 x 24",
        "backgrounds/cam1.png: background is 12 x 10 (W x H) but the calibration of camera "
        "cam1 says 32 x 24",
    ]


def test_refuses_masks_for_unknown_cameras_and_frames(tmp_path: Path) -> None:
    root = _make_bundle(tmp_path / "b", names=("cam0", "cam1"), n_frames=2)
    mask = np.zeros((HEIGHT, WIDTH), np.uint8)
    (root / "masks" / "cam7").mkdir(parents=True)
    Image.fromarray(mask).save(root / "masks" / "cam7" / "000000.png")
    (root / "masks" / "cam0").mkdir(parents=True)
    Image.fromarray(mask).save(root / "masks" / "cam0" / "000005.png")
    with pytest.raises(BundleError) as excinfo:
        load_bundle(root)
    assert excinfo.value.problems == [
        "masks/cam0: masks for frames not in the bundle: 000005",
        "masks/cam7: masks for camera cam7, which has no frames",
    ]


@pytest.mark.parametrize(
    ("make", "expected"),
    [
        (lambda p: p, "no such folder"),
        (lambda p: (p.write_bytes(b"PK"), p)[1], "not a bundle folder"),
        (lambda p: (p.mkdir(), p)[1], "not a bundle: no cameras/ folder"),
    ],
    ids=["missing", "file", "folder-without-cameras"],
)
def test_refuses_path_that_is_not_a_bundle(tmp_path: Path, make, expected: str) -> None:
    path = make(tmp_path / "thing")
    with pytest.raises(BundleError, match=expected):
        load_bundle(path)


def test_zip_gets_a_hint(tmp_path: Path) -> None:
    path = tmp_path / "seq.zip"
    path.write_bytes(b"PK\x03\x04")
    with pytest.raises(BundleError, match="a zip: unpack it first"):
        load_bundle(path)


def test_collects_every_problem_in_one_error(tmp_path: Path) -> None:
    root = _make_bundle(tmp_path / "b", names=("cam0", "cam1", "cam2", "stray"), n_frames=3)
    cams = _cameras(["cam0", "cam1", "cam2", "lost"])
    cams[2] = _cameras(["cam0", "cam1", "cam2", "lost"], 64, 48)[2]
    _write_calibration(root / "calibration.json", cams)
    (root / "cameras" / "cam1" / "000001.png").unlink()
    (root / "cameras" / "cam0" / "000000.png").write_bytes(b"junk")
    (root / "cameras" / "notes.txt").write_text("hello")

    with pytest.raises(BundleError) as excinfo:
        load_bundle(root)
    problems = excinfo.value.problems
    expected_starts = [
        "cameras/: neither a camera folder nor a video",
        "camera stray: has frames under cameras/ but no calibration entry",
        "camera lost: calibrated but has no frames",
        "camera cam1: 1 frame missing that other cameras have: 000001",
        "cameras/cam0/000000.png: unreadable or corrupt image",
        "cameras/cam2/000000.png: image is 32 x 24 (W x H) but the calibration",
    ]
    assert len(problems) == len(expected_starts)
    for problem, start in zip(problems, expected_starts, strict=True):
        assert problem.startswith(start), (problem, start)
    message = str(excinfo.value)
    assert message.startswith(f"bundle {root.resolve()}: 6 problems:")
    for problem in problems:
        assert f"  - {problem}" in message


def test_mixed_image_and_video_cameras(tmp_path: Path) -> None:
    root = _make_bundle(tmp_path / "b", names=("cam0",), n_frames=5, calibration=False)
    _write_video(root / "cameras" / "cam1.mp4", n_frames=5)
    _write_calibration(root / "calibration.json", _cameras(["cam0", "cam1"]))
    bundle = load_bundle(root, check_images="all")
    assert bundle.frames == [f"{i:06d}" for i in range(5)]
    assert bundle.image("cam1", 4).shape == (HEIGHT, WIDTH, 3)

    _write_video(root / "cameras" / "cam1.mp4", n_frames=4)
    with pytest.raises(BundleError) as excinfo:
        load_bundle(root)
    assert excinfo.value.problems == ["video frame counts differ: expected 5 frames, cam1 has 4"]


def test_refuses_camera_with_both_folder_and_video(tmp_path: Path) -> None:
    root = _make_bundle(tmp_path / "b", names=("cam0", "cam1"), n_frames=2)
    _write_video(root / "cameras" / "cam1.mp4", n_frames=2)
    with pytest.raises(BundleError, match="camera cam1: has both a frame folder and a video"):
        load_bundle(root)
