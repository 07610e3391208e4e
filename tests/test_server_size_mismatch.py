"""``size_mismatch`` through the service: frames a few pixels wider than calibrated are refused
by ``POST /v1/sequences`` with a 422 whose hint names the query parameter, and accepted with
``size_mismatch=crop`` (frames cropped wherever the sequence is read, the crop recorded in the
sequence's and the job's ``warnings``); the same option on ``troupe upload`` / ``troupe track``."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import typer
from service_fixtures import (
    BUNDLE_HEIGHT,
    BUNDLE_WIDTH,
    assert_error,
    make_bundle,
    zip_folder,
)
from typer.testing import CliRunner

from api import errors
from client.client import TroupeClient
from worker.cli.main import app as troupe_app
from worker.cli.service import register
from worker.vision.bundle import load_bundle
from worker.vision.calibration import synthetic_ring, write_calibration_json

pytest_plugins = ["conftest_service"]

EXTRA_PX = 3
"""How much wider than calibrated the frames are, pixels (within worker.vision.bundle.MAX_CROP_PX)."""

CAMERAS = 4


def _wide_bundle(root: Path, *, frames: int = 3, with_calibration: bool = True) -> Path:
    """A make_bundle folder whose frames are EXTRA_PX wider than its calibration says
    (BUNDLE_WIDTH x BUNDLE_HEIGHT); no plates (those must have the calibrated size)."""
    make_bundle(
        root,
        cameras=CAMERAS,
        frames=frames,
        width=BUNDLE_WIDTH + EXTRA_PX,
        with_calibration=False,
        with_backgrounds=False,
    )
    if with_calibration:
        write_calibration_json(narrow_calibration(), root / "calibration.json")
    return root


def narrow_calibration():
    """The calibration the wide bundles are EXTRA_PX wider than."""
    return synthetic_ring(CAMERAS, BUNDLE_WIDTH, BUNDLE_HEIGHT, seed=0)


def _zip(tmp: Path, folder: Path) -> bytes:
    return zip_folder(folder, tmp / f"{folder.name}.zip").read_bytes()


def test_wider_frames_refused_with_the_parameter_named(http, unchanged, tmp_path: Path) -> None:
    response = http.post("/v1/sequences", content=_zip(tmp_path, _wide_bundle(tmp_path / "b")))
    problems = assert_error(response, 422, errors.INVALID_BUNDLE)
    assert any(
        f"image is {BUNDLE_WIDTH + EXTRA_PX} x {BUNDLE_HEIGHT} (W x H) but the calibration of "
        f"camera cam00 says {BUNDLE_WIDTH} x {BUNDLE_HEIGHT}" in p
        for p in problems
    ), problems
    assert problems[-1].startswith("hint:") and "size_mismatch=crop" in problems[-1], problems
    assert "load_bundle" not in " ".join(problems)  # the HTTP user's way, not the Python one


def test_wider_frames_cropped_on_request(http, live_api, tmp_path: Path) -> None:
    folder = _wide_bundle(tmp_path / "b")
    response = http.post(
        "/v1/sequences", params={"size_mismatch": "crop"}, content=_zip(tmp_path, folder)
    )
    assert response.status_code == 201, response.text
    seq = response.json()
    assert seq["size_mismatch"] == "crop"
    assert seq["image_sizes"]["cam00"] == [BUNDLE_WIDTH, BUNDLE_HEIGHT]
    assert len(seq["warnings"]) == CAMERAS, seq["warnings"]  # one per camera
    assert all("cropped to the calibrated size" in w for w in seq["warnings"])
    assert http.get(f"/v1/sequences/{seq['id']}").json()["warnings"] == seq["warnings"]

    stored = live_api.layout.bundle_dir(seq["id"])
    with load_bundle(stored, size_mismatch="crop") as bundle:
        frame = bundle.image("cam01", 2)
    original = cv2.imread(str(folder / "cameras" / "cam01" / "000002.png"))[..., ::-1]
    assert frame.shape == (BUNDLE_HEIGHT, BUNDLE_WIDTH, 3)
    assert np.array_equal(frame, original[:, :BUNDLE_WIDTH])  # right edge cut, PNG lossless

    # The worker reads the sequence with the same option: the job runs, its label maps have
    # the calibrated size, and the job says what was cropped.
    response = http.post(
        "/v1/jobs", json={"sequence_id": seq["id"], "options": {"pipeline": "foreground"}}
    )
    assert response.status_code == 201, response.text
    job = response.json()
    assert job["warnings"] == seq["warnings"]
    live_api.drain()
    done = http.get(f"/v1/jobs/{job['id']}").json()
    assert done["state"] == "succeeded", done
    assert done["warnings"] == seq["warnings"]
    png = http.get(f"/v1/jobs/{job['id']}/results/labels/cam00/000000.png").content
    labels = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert labels.shape == (BUNDLE_HEIGHT, BUNDLE_WIDTH)


def test_job_calibration_checked_with_the_sequences_option(http, live_api, tmp_path: Path) -> None:
    """A sequence uploaded without a calibration is first checked against the job's."""
    folder = _wide_bundle(tmp_path / "b", frames=2, with_calibration=False)
    write_calibration_json(narrow_calibration(), tmp_path / "cal.json")
    cal = http.post("/v1/calibrations", content=(tmp_path / "cal.json").read_bytes()).json()
    body = _zip(tmp_path, folder)
    plain = http.post("/v1/sequences", content=body).json()
    cropping = http.post("/v1/sequences", params={"size_mismatch": "crop"}, content=body).json()
    assert plain["warnings"] == [] and cropping["warnings"] == []  # no calibration yet

    refused = http.post("/v1/jobs", json={"sequence_id": plain["id"], "calibration_id": cal["id"]})
    problems = assert_error(refused, 422, errors.BUNDLE_CALIBRATION_MISMATCH)
    assert "size_mismatch=crop" in problems[-1], problems
    accepted = http.post(
        "/v1/jobs",
        json={
            "sequence_id": cropping["id"],
            "calibration_id": cal["id"],
            "options": {"pipeline": "foreground"},
        },
    )
    assert accepted.status_code == 201, accepted.text
    assert len(accepted.json()["warnings"]) == CAMERAS
    live_api.drain()
    done = http.get(f"/v1/jobs/{accepted.json()['id']}").json()
    assert done["state"] == "succeeded", done


def test_client_and_cli_upload_option(live_api, api_key: str, tmp_path: Path) -> None:
    folder = _wide_bundle(tmp_path / "b", frames=2)
    with TroupeClient(live_api.url, api_key) as client:
        seq = client.upload_sequence(folder, size_mismatch="crop")
    assert seq.size_mismatch == "crop" and len(seq.warnings) == CAMERAS

    app = typer.Typer()
    register(app)
    service = ["--url", live_api.url, "--api-key", api_key]
    result = CliRunner().invoke(app, ["upload", str(folder), "--size-mismatch", "crop", *service])
    assert result.exit_code == 0, result.output
    assert result.stdout.strip().startswith("seq_")
    assert "cropped to the calibrated size" in result.stderr
    refused = CliRunner().invoke(app, ["upload", str(folder), *service])
    assert refused.exit_code != 0 and "size_mismatch=crop" in refused.output, refused.output
    bad = CliRunner().invoke(app, ["upload", str(folder), "--size-mismatch", "trim", *service])
    assert bad.exit_code == 2 and "trim" in bad.output, bad.output


def test_cli_track_names_its_option(tmp_path: Path) -> None:
    """``troupe track`` refuses the wide bundle with a hint naming ``--size-mismatch crop``
    (not the Python argument); a value other than error / crop is a usage error."""
    folder = _wide_bundle(tmp_path / "b", frames=2)
    out = tmp_path / "out"
    refused = CliRunner().invoke(troupe_app, ["track", str(folder), "--out", str(out)])
    assert refused.exit_code == 2, refused.output
    assert "--size-mismatch crop" in refused.output and "load_bundle" not in refused.output
    bad = CliRunner().invoke(
        troupe_app, ["track", str(folder), "--out", str(out), "--size-mismatch", "trim"]
    )
    assert bad.exit_code == 2 and "trim" in bad.output, bad.output
