"""The Python client and the service CLI commands against the live server: the exception
tree, timeouts, streamed downloads, and upload / submit / status --watch / download / keys."""

from __future__ import annotations

import json
from pathlib import Path

import httpx
import pytest
import typer
from service_fixtures import (
    BOX_H,
    BOX_W,
    LIVE_MAX_UPLOAD_BYTES,
    make_bundle,
    zip_folder,
)
from typer.testing import CliRunner

from api import errors
from client.client import (
    GIB,
    UPLOAD_READ_S_PER_GIB,
    ApiError,
    BadRequest,
    Conflict,
    NotFound,
    PayloadTooLarge,
    Timeouts,
    TransportError,
    TroupeClient,
    TroupeError,
    Unauthorized,
    Unprocessable,
)
from worker.cli.service import register
from worker.jobs.embedded_redis import free_port

pytest_plugins = ["conftest_service"]

CONNECT_TIMEOUT_S = 0.5


@pytest.fixture
def client(live_api, api_key: str):
    with TroupeClient(live_api.url, api_key) as c:
        yield c


@pytest.fixture
def cli() -> typer.Typer:
    app = typer.Typer()
    register(app)
    return app


def test_exception_tree() -> None:
    for cls in (BadRequest, Unauthorized, NotFound, Conflict, PayloadTooLarge, Unprocessable):
        assert issubclass(cls, ApiError) and issubclass(cls, TroupeError)
    assert issubclass(TransportError, TroupeError) and not issubclass(TransportError, ApiError)


def test_errors_carry_status_detail_request_response(live_api, client: TroupeClient) -> None:
    with pytest.raises(NotFound) as info:
        client.job("job_0123456789abcdef")
    error = info.value
    assert error.status == 404 and error.detail == errors.JOB_NOT_FOUND
    assert isinstance(error.request, httpx.Request) and error.response.status_code == 404
    with TroupeClient(live_api.url, "wrong") as anonymous, pytest.raises(Unauthorized) as info:
        anonymous.jobs()
    assert info.value.detail == errors.INVALID_API_KEY


def test_bad_uploads_raise_typed_errors(client: TroupeClient, tmp_path: Path) -> None:
    big = tmp_path / "big.zip"
    big.write_bytes(b"\0" * (LIVE_MAX_UPLOAD_BYTES + 1))
    with pytest.raises(PayloadTooLarge):
        client.upload_sequence(big)
    folder = make_bundle(tmp_path / "b", frames=3)
    (folder / "cameras" / "cam01" / "000000.png").unlink()
    with pytest.raises(Unprocessable) as info:
        client.upload_sequence(folder)
    assert info.value.problems == ["camera cam01: 1 frame missing that other cameras have: 000000"]
    not_zip = tmp_path / "x.zip"
    not_zip.write_bytes(b"nope")
    with pytest.raises(BadRequest):
        client.upload_sequence(not_zip)


def test_transport_error_and_timeouts() -> None:
    port = free_port()
    with TroupeClient(
        f"http://127.0.0.1:{port}", "k", timeouts=Timeouts(connect=CONNECT_TIMEOUT_S)
    ) as c:
        with pytest.raises(TransportError) as info:
            c.health()
    assert f"127.0.0.1:{port}" in str(info.value)
    assert Timeouts().httpx().connect == Timeouts.connect


def test_upload_read_timeout_grows_with_the_upload(tmp_path: Path) -> None:
    """The wait for the answer after an upload (the server validates first: 13-23 s for
    2 GB) grows with the bytes sent, or is the fixed ``upload_read``."""
    default = Timeouts()
    assert default.upload_read_s(0) == default.read
    assert default.upload_read_s(2 * GIB) == default.read + 2 * UPLOAD_READ_S_PER_GIB
    assert Timeouts(upload_read=900.0).upload_read_s(8 * GIB) == 900.0
    assert default.for_upload(4 * GIB).read == default.read + 4 * UPLOAD_READ_S_PER_GIB
    seen: list[tuple[str, dict]] = []

    def handler(request: httpx.Request) -> httpx.Response:
        request.read()
        seen.append((request.headers.get("content-type", ""), request.extensions["timeout"]))
        return httpx.Response(422, json={"detail": errors.INVALID_BUNDLE, "problems": []})

    folder = make_bundle(tmp_path / "b", frames=1)
    archive = zip_folder(folder, tmp_path / "b.zip")
    frame = folder / "cameras" / "cam00" / "000000.png"
    fixed = Timeouts(upload_read=1234.0)
    with TroupeClient("http://troupe.test", "k", transport=httpx.MockTransport(handler)) as c:
        with pytest.raises(Unprocessable):
            c.upload_sequence(archive)
        with pytest.raises(Unprocessable):
            c.upload_sequence([frame])
        with pytest.raises(Unprocessable):  # other requests keep the plain read timeout
            c.job("job_0123456789abcdef")
    with (
        TroupeClient(
            "http://troupe.test", "k", timeouts=fixed, transport=httpx.MockTransport(handler)
        ) as c,
        pytest.raises(Unprocessable),
    ):
        c.upload_sequence(archive)
    size = archive.stat().st_size
    assert seen[0][0] == "application/zip"
    assert seen[0][1]["read"] == pytest.approx(default.upload_read_s(size))
    assert seen[1][0].startswith("multipart/form-data; boundary=")
    assert seen[1][1]["read"] == pytest.approx(default.upload_read_s(frame.stat().st_size))
    assert seen[2][1]["read"] == default.read
    assert seen[3][1]["read"] == 1234.0


def test_cli_upload_timeout_option(live_api, api_key: str, cli, tmp_path: Path) -> None:
    folder = make_bundle(tmp_path / "b", frames=1)
    env = {"TROUPE_URL": live_api.url, "TROUPE_API_KEY": api_key, "TROUPE_UPLOAD_TIMEOUT_S": "0"}
    refused = CliRunner().invoke(cli, ["upload", str(folder)], env=env)
    assert refused.exit_code == 2 and "upload-timeout" in refused.output
    env["TROUPE_UPLOAD_TIMEOUT_S"] = "600"
    uploaded = CliRunner().invoke(cli, ["upload", str(folder)], env=env)
    assert uploaded.exit_code == 0, uploaded.output


def test_cancel_conflict_and_download(live_api, client: TroupeClient, tmp_path: Path) -> None:
    seq = client.upload_sequence(
        zip_folder(make_bundle(tmp_path / "b", frames=2), tmp_path / "b.zip")
    )
    job = client.submit(seq.id, options={"pipeline": "foreground"})
    live_api.drain()
    assert client.wait(job.id, timeout_s=10).state.value == "succeeded"
    with pytest.raises(Conflict):
        client.cancel(job.id)
    with pytest.raises(NotFound):
        client.download(job.id, "missing.json", tmp_path / "missing.json")
    assert not (tmp_path / "missing.json").exists()
    assert not list(tmp_path.glob(".*.part"))
    path = client.download(job.id, "foreground.json", tmp_path)
    assert json.loads(path.read_text())["foreground_pixels"]["cam00"] == [BOX_W * BOX_H] * 2
    client.delete_job(job.id)
    with pytest.raises(NotFound):
        client.job(job.id)


def test_cli_upload_submit_status_download(live_api, api_key: str, cli, tmp_path: Path) -> None:
    runner = CliRunner()
    env = {"TROUPE_URL": live_api.url, "TROUPE_API_KEY": api_key}
    bundle = make_bundle(tmp_path / "bundle", frames=3)
    uploaded = runner.invoke(cli, ["upload", str(bundle)], env=env)
    assert uploaded.exit_code == 0, uploaded.output
    seq_id = uploaded.stdout.strip().splitlines()[0]
    assert seq_id.startswith("seq_")
    submitted = runner.invoke(
        cli, ["submit", seq_id, "--person", "auto", "--option", "pipeline=foreground"], env=env
    )
    assert submitted.exit_code == 0, submitted.output
    job_id = submitted.stdout.strip()
    queued = runner.invoke(cli, ["status", job_id], env=env)
    assert queued.exit_code == 0 and queued.stdout.strip() == "queued"
    live_api.drain()
    watched = runner.invoke(cli, ["status", job_id, "--watch", "--poll", "0.05"], env=env)
    assert watched.exit_code == 0, watched.output
    assert "succeeded: segmentation frame 3/3" in watched.stdout
    out = tmp_path / "out"
    downloaded = runner.invoke(cli, ["download", job_id, str(out)], env=env)
    assert downloaded.exit_code == 0, downloaded.output
    assert (out / "foreground.json").is_file() and (
        out / "labels" / "cam03" / "000002.png"
    ).is_file()
    listed = runner.invoke(cli, ["status"], env=env)
    assert job_id in listed.stdout
    counted = runner.invoke(cli, ["submit", seq_id, "--persons", "auto"], env=env)
    assert counted.exit_code == 0, counted.output
    with TroupeClient(live_api.url, api_key) as client:
        assert client.job(counted.stdout.strip()).persons == "auto"
    both = runner.invoke(cli, ["submit", seq_id, "--persons", "2", "--person", "auto"], env=env)
    assert both.exit_code != 0 and "--persons and --person" in both.output
    missing = runner.invoke(cli, ["status", "job_0123456789abcdef"], env=env)
    assert missing.exit_code == 2 and errors.JOB_NOT_FOUND in missing.output


def test_cli_keys(cli, tmp_path: Path, live_api) -> None:
    runner = CliRunner()
    data = tmp_path / "data"
    made = runner.invoke(cli, ["keys", "create", "--label", "studio", "--data-dir", str(data)])
    assert made.exit_code == 0, made.output
    key = made.stdout.strip()
    assert key.startswith("trp_")
    listed = runner.invoke(cli, ["keys", "list", "--data-dir", str(data)])
    key_id = key.split("_")[1]
    assert key_id in listed.stdout and "studio" in listed.stdout and key not in listed.stdout
    stored = (data / "api_keys.json").read_text()
    assert key not in stored and key.split("_", 2)[2] not in stored
    revoked = runner.invoke(cli, ["keys", "revoke", key_id, "--data-dir", str(data)])
    assert revoked.exit_code == 0
    assert runner.invoke(cli, ["keys", "revoke", key_id, "--data-dir", str(data)]).exit_code == 2
