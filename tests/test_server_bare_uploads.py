"""Bare uploads: ``POST /v1/sequences`` with the bundle's files as multipart/form-data parts
(one mp4 per camera, or one image per camera and frame), each part's field name its path.
Good uploads are stored like unpacked zips; bad ones get the right 4xx, a fixed detail and
the problems (naming the camera or file), and nothing already stored changes."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest
from service_fixtures import (
    BUNDLE_HEIGHT,
    BUNDLE_WIDTH,
    LIVE_MAX_UPLOAD_BYTES,
    assert_error,
    make_bundle,
)
from typer.testing import CliRunner

from api import errors
from client.client import TroupeClient, Unprocessable, bare_files
from worker.vision.bundle import load_bundle

pytest_plugins = ["conftest_service"]

CAMERAS = ("cam00", "cam01", "cam02", "cam03")
FRAMES = 5
VIDEO_FPS = 25.0
#: Mean absolute difference between a decoded mp4v frame and the frame written, grey levels
#: (mp4v at 48 x 40 px on a noise texture is lossy).
VIDEO_TOLERANCE = 30.0


def _videos(folder: Path, frames: dict[str, int] | None = None) -> Path:
    """``folder`` with calibration.json and one mp4v video per camera (``frames[cam]``
    frames, default FRAMES), made from a make_bundle's images; returns ``folder``."""
    counts = {cam: (frames or {}).get(cam, FRAMES) for cam in CAMERAS}
    images = make_bundle(folder / "images", frames=max(counts.values()), with_backgrounds=False)
    (folder / "calibration.json").write_bytes((images / "calibration.json").read_bytes())
    for cam in CAMERAS:
        writer = cv2.VideoWriter(
            str(folder / f"{cam}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), VIDEO_FPS,
            (BUNDLE_WIDTH, BUNDLE_HEIGHT),
        )  # fmt: skip
        assert writer.isOpened()
        for f in range(counts[cam]):
            writer.write(cv2.imread(str(images / "cameras" / cam / f"{f:06d}.png")))
        writer.release()
    return folder


def _files(fields: dict[str, Path]) -> list[tuple[str, tuple[str, bytes, str]]]:
    """httpx ``files=`` for {field name: file}."""
    return [(k, (p.name, p.read_bytes(), "application/octet-stream")) for k, p in fields.items()]


def _image_fields(folder: Path) -> dict[str, Path]:
    """{``<cam>/<frame>.png``: file} of a make_bundle folder, plus calibration.json."""
    fields = {"calibration.json": folder / "calibration.json"}
    for path in sorted((folder / "cameras").rglob("*.png")):
        fields[f"{path.parent.name}/{path.name}"] = path
    return fields


def _video_fields(folder: Path) -> dict[str, Path]:
    return {"calibration.json": folder / "calibration.json"} | {
        f"{cam}.mp4": folder / f"{cam}.mp4" for cam in CAMERAS
    }


# ---------------------------------------------------------------------- accepted
def test_one_mp4_per_camera(http, live_api, tmp_path: Path) -> None:
    folder = _videos(tmp_path / "v")
    response = http.post("/v1/sequences", files=_files(_video_fields(folder)))
    assert response.status_code == 201, response.text
    seq = response.json()
    assert seq["cameras"] == list(CAMERAS) and seq["n_frames"] == FRAMES
    assert seq["frames"] == [f"{i:06d}" for i in range(FRAMES)]
    assert seq["has_calibration"] and seq["image_sizes"]["cam00"] == [BUNDLE_WIDTH, BUNDLE_HEIGHT]
    stored = live_api.layout.bundle_dir(seq["id"])
    assert sorted(p.name for p in (stored / "cameras").iterdir()) == [f"{c}.mp4" for c in CAMERAS]
    assert (stored / "cameras" / "cam02.mp4").read_bytes() == (folder / "cam02.mp4").read_bytes()
    with load_bundle(stored, check_images="all") as bundle:  # decoded with cv2.VideoCapture
        frame = bundle.image("cam01", 3).astype(float)
    assert frame.shape == (BUNDLE_HEIGHT, BUNDLE_WIDTH, 3)
    written = [
        cv2.imread(str(folder / "images/cameras/cam01" / f"{f:06d}.png"))[..., ::-1]
        for f in range(FRAMES)
    ]
    diffs = [np.abs(frame - w).mean() for w in written]
    assert int(np.argmin(diffs)) == 3 and diffs[3] < VIDEO_TOLERANCE, diffs  # lossy mp4v
    assert list(live_api.layout.tmp_dir.iterdir()) == []


def test_images_per_camera(http, live_api, tmp_path: Path) -> None:
    folder = make_bundle(tmp_path / "b", frames=3)
    fields = _image_fields(folder) | {"backgrounds/cam00.png": folder / "backgrounds/cam00.png"}
    response = http.post("/v1/sequences", params={"name": "bare"}, files=_files(fields))
    assert response.status_code == 201, response.text
    seq = response.json()
    assert (seq["name"], seq["n_frames"], seq["cameras"]) == ("bare", 3, list(CAMERAS))
    assert seq["has_backgrounds"] and seq["unpacked_bytes"] == sum(
        p.stat().st_size for p in fields.values()
    )
    stored = live_api.layout.bundle_dir(seq["id"])
    for rel in ("cameras/cam03/000002.png", "calibration.json", "backgrounds/cam00.png"):
        assert (stored / rel).read_bytes() == (folder / rel).read_bytes(), rel
    # The bundle layout's own paths are accepted as they are, too.
    again = {f"cameras/{k}" if "/" in k else k: p for k, p in _image_fields(folder).items()}
    assert http.post("/v1/sequences", files=_files(again)).status_code == 201


def test_client_uploads_a_folder_of_videos_and_a_list_of_images(
    live_api, api_key: str, tmp_path: Path
) -> None:
    folder = _videos(tmp_path / "v")
    shutil.rmtree(folder / "images")  # leave only calibration.json and the videos
    sent: list[int] = []
    with TroupeClient(live_api.url, api_key) as client:
        seq = client.upload_sequence(folder, on_bytes=sent.append)
        assert (seq.name, seq.n_frames, seq.cameras) == ("v", FRAMES, list(CAMERAS))
        assert sum(sent) == sum(p.stat().st_size for p in folder.iterdir())
        images = make_bundle(tmp_path / "b", frames=2)
        files = [images / "calibration.json", *sorted((images / "cameras").rglob("*.png"))]
        assert sorted(bare_files(files)) == sorted(_image_fields(images))
        seq = client.upload_sequence(files, name="listed")
        assert (seq.name, seq.n_frames) == ("listed", 2)
        (images / "cameras" / "cam01" / "000001.png").unlink()
        with pytest.raises(Unprocessable) as info:
            client.upload_sequence([p for p in files if p.exists()])
        assert any("camera cam01" in p for p in info.value.problems), info.value.problems


def test_cli_upload_takes_several_files(live_api, api_key: str, tmp_path: Path) -> None:
    import typer

    from worker.cli.service import register

    app = typer.Typer()
    register(app)
    folder = _videos(tmp_path / "v")
    args = ["upload", *(str(p) for p in _video_fields(folder).values())]
    result = CliRunner().invoke(app, [*args, "--url", live_api.url, "--api-key", api_key])
    assert result.exit_code == 0, result.output
    assert result.stdout.strip().startswith("seq_")


# ---------------------------------------------------------------------- refused
def test_truncated_mp4(http, unchanged, tmp_path: Path) -> None:
    folder = _videos(tmp_path / "v", frames=dict.fromkeys(CAMERAS, 12))
    video = folder / "cam01.mp4"
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 3])
    response = http.post("/v1/sequences", files=_files(_video_fields(folder)))
    problems = assert_error(response, 422, errors.INVALID_BUNDLE)
    assert problems == ["cameras/cam01.mp4: cannot open video"]  # the moov atom is cut off
    assert not any(c in p for p in problems for c in ("cam00", "cam02", "cam03")), problems


def test_body_cut_off_inside_a_video(http, unchanged, tmp_path: Path) -> None:
    """A multipart body that ends inside a part (no closing boundary) names that part."""
    folder = _videos(tmp_path / "v")
    request = http.build_request("POST", "/v1/sequences", files=_files(_video_fields(folder)))
    body = request.read()
    cut = body.index(b'name="cam01.mp4"') + 200
    response = http.post(
        "/v1/sequences",
        content=body[:cut],
        headers={"Content-Type": request.headers["content-type"]},
    )
    problems = assert_error(response, 400, errors.BAD_MULTIPART)
    assert problems == ["the body ends inside part cam01.mp4 before the closing boundary"]


def test_mismatched_frame_counts(http, unchanged, tmp_path: Path) -> None:
    folder = _videos(tmp_path / "v", frames={"cam02": FRAMES - 2})
    response = http.post("/v1/sequences", files=_files(_video_fields(folder)))
    problems = assert_error(response, 422, errors.INVALID_BUNDLE)
    assert problems == [
        f"video frame counts differ: expected {FRAMES} frames, cam02 has {FRAMES - 2}"
    ]
    images = make_bundle(tmp_path / "b", frames=3)
    fields = _image_fields(images)
    del fields["cam03/000002.png"]
    response = http.post("/v1/sequences", files=_files(fields))
    problems = assert_error(response, 422, errors.INVALID_BUNDLE)
    assert problems == ["camera cam03: 1 frame missing that other cameras have: 000002"]


def test_undecodable_image(http, unchanged, tmp_path: Path) -> None:
    folder = make_bundle(tmp_path / "b", frames=3)
    frame = folder / "cameras" / "cam02" / "000001.png"
    frame.write_bytes(frame.read_bytes()[:60])  # truncated PNG
    response = http.post("/v1/sequences", files=_files(_image_fields(folder)))
    problems = assert_error(response, 422, errors.INVALID_BUNDLE)
    assert len(problems) == 1 and problems[0].startswith(
        "cameras/cam02/000001.png: unreadable or corrupt image"
    ), problems


def test_names_outside_the_bundle_layout(http, unchanged, tmp_path: Path) -> None:
    folder = make_bundle(tmp_path / "b", frames=1)
    png = folder / "cameras" / "cam00" / "000000.png"
    fields = _image_fields(folder) | {
        "../cam09.mp4": png,
        "/abs/000000.png": png,
        "cam00/notes.txt": png,
        "a/b/c/d.png": png,
    }
    response = http.post("/v1/sequences", files=_files(fields))
    problems = assert_error(response, 400, errors.BAD_FILE_NAMES)
    assert len(problems) == 4, problems
    assert problems[0] == "../cam09.mp4: path leaves the archive folder ('..')"
    assert problems[1] == "/abs/000000.png: absolute path"
    assert problems[2].startswith("cam00/notes.txt: expected <cam>.mp4")
    twice = [("cam00/000000.png", ("x.png", png.read_bytes(), "image/png"))] * 2
    clash = [(n, ("x", b"x", "video/mp4")) for n in ("cam09.mp4", "cam09.mp4/000000.png")]
    problems = assert_error(
        http.post("/v1/sequences", files=twice + clash), 400, errors.BAD_FILE_NAMES
    )
    assert problems == [
        "cam00/000000.png: twice in the upload (as cameras/cam00/000000.png)",
        "cam09.mp4/000000.png: clashes with the path of another file "
        "(cameras/cam09.mp4/000000.png)",
    ]


def test_oversize_and_empty_multipart(http, unchanged) -> None:
    big = [("cam00.mp4", ("cam00.mp4", b"\0" * (LIVE_MAX_UPLOAD_BYTES + 1), "video/mp4"))]
    assert_error(http.post("/v1/sequences", files=big), 413, errors.UPLOAD_TOO_LARGE)
    empty = http.post(
        "/v1/sequences",
        content=b"--xyz--\r\n",
        headers={"Content-Type": "multipart/form-data; boundary=xyz"},
    )
    assert_error(empty, 400, errors.EMPTY_UPLOAD)
    no_boundary = http.post(
        "/v1/sequences", content=b"abc", headers={"Content-Type": "multipart/form-data"}
    )
    assert_error(no_boundary, 400, errors.BAD_MULTIPART)


def test_unpack_limits_files_and_bytes(tmp_path: Path) -> None:
    """The zip limits hold inside a multipart body too: files (max_entries) and bytes."""
    from server.bare_files import unpack_multipart
    from server.zip_safety import ArchiveError, ZipLimits

    parts = [(f"cam0{i}.mp4", (f"{i}.mp4", b"x" * 100, "video/mp4")) for i in range(3)]
    request = httpx.Request("POST", "http://troupe.test/", files=parts)
    body = tmp_path / "body"
    body.write_bytes(request.read())
    content_type = request.headers["content-type"]
    with pytest.raises(ArchiveError) as info:
        unpack_multipart(body, content_type, tmp_path / "a", ZipLimits(10_000, 2, 100.0))
    assert (info.value.status, info.value.problems) == (413, ["more than 2 files"])
    with pytest.raises(ArchiveError) as info:
        unpack_multipart(body, content_type, tmp_path / "b", ZipLimits(250, 10, 100.0))
    assert info.value.status == 413 and info.value.detail == errors.ARCHIVE_TOO_LARGE
    assert info.value.problems == ["more than 250 bytes of files (at cam02.mp4)"]
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    done = unpack_multipart(body, content_type, tmp_path / "c", ZipLimits(300, 3, 100.0))
    assert (done.bytes, done.files) == (300, [f"cameras/cam0{i}.mp4" for i in range(3)])
