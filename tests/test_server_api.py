"""The HTTP API against a real uvicorn and a real Redis: uploads, jobs, results, auth,
ownership, cancel and delete rules, /healthz and the OpenAPI document."""

from __future__ import annotations

import json
from pathlib import Path

import httpx
from service_fixtures import (
    BOX_H,
    BOX_W,
    BUNDLE_HEIGHT,
    BUNDLE_WIDTH,
    bundle_zip,
)
from testdata_files import FindTestdata

from api import errors
from api.jobs import JobState

pytest_plugins = ["conftest_service"]

TEMPLATE_GLB = "sbtron__glTF-Sample-Models/2.0/RiggedSimple/glTF-Binary/RiggedSimple.glb"
BOX_PIXELS = BOX_W * BOX_H
"""Foreground pixels of the hand-made bundles' box, per camera and frame."""


def _upload_bundle(http: httpx.Client, tmp: Path, **kwargs) -> dict:
    response = http.post("/v1/sequences", content=bundle_zip(tmp, **kwargs))
    assert response.status_code == 201, response.text
    return response.json()


def test_healthz_and_docs(live_api) -> None:
    health = httpx.get(f"{live_api.url}/healthz").json()
    assert health["status"] == "ok" and health["redis"] == "ok"
    assert httpx.get(f"{live_api.url}/docs").status_code == 200
    schema = httpx.get(f"{live_api.url}/openapi.json").json()
    for path in ("/v1/jobs", "/v1/jobs/{job_id}", "/v1/jobs/{job_id}/cancel", "/v1/sequences",
                 "/v1/calibrations", "/v1/templates", "/v1/jobs/{job_id}/results/{name}"):  # fmt: skip
        assert path in schema["paths"], path
    assert schema["components"]["schemas"]["JobState"]["enum"] == [
        "queued", "running", "succeeded", "failed", "cancelled"
    ]  # fmt: skip


def test_upload_submit_run_download(http: httpx.Client, live_api, tmp_path: Path) -> None:
    seq = _upload_bundle(http, tmp_path, frames=4)
    assert seq["cameras"] == ["cam00", "cam01", "cam02", "cam03"]
    assert seq["n_frames"] == 4 and seq["has_calibration"] and seq["has_backgrounds"]
    assert seq["image_sizes"]["cam00"] == [BUNDLE_WIDTH, BUNDLE_HEIGHT]
    assert http.get(f"/v1/sequences/{seq['id']}").json() == seq
    assert http.get("/v1/sequences").json()["count"] == 1

    response = http.post(
        "/v1/jobs", json={"sequence_id": seq["id"], "options": {"pipeline": "foreground"}}
    )
    assert response.status_code == 201, response.text
    job = response.json()
    assert job["state"] == "queued" and job["attempts"] == 0
    live_api.drain()

    done = http.get(f"/v1/jobs/{job['id']}").json()
    assert done["state"] == JobState.succeeded.value, done
    assert done["progress"]["frame"] == 4 and done["progress"]["n_frames"] == 4
    assert done["results"] == ["foreground.json", "labels"]
    listing = http.get(f"/v1/jobs/{job['id']}/results").json()
    names = {f["name"] for f in listing["data"]}
    assert "foreground.json" in names and "labels/cam02/000003.png" in names
    summary = http.get(f"/v1/jobs/{job['id']}/results/foreground.json").json()
    assert summary["foreground_pixels"]["cam01"] == [BOX_PIXELS] * 4
    png = http.get(f"/v1/jobs/{job['id']}/results/labels/cam00/000000.png")
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    assert [j["id"] for j in http.get("/v1/jobs").json()["data"]] == [job["id"]]
    assert http.get("/v1/jobs", params={"state": "queued"}).json()["count"] == 0


def test_calibration_upload_normalises(http: httpx.Client, tmp_path: Path, testdata: FindTestdata) -> None:
    toml = (
        testdata("perfanalytics__pose2sim/Pose2Sim/Demo_SinglePerson/calibration/Calib_scene.toml")
    )
    response = http.post(
        "/v1/calibrations", params={"filename": toml.name}, content=toml.read_bytes()
    )
    assert response.status_code == 201, response.text
    cal = response.json()
    assert cal["units"] == "m" and len(cal["cameras"]) == 4
    assert all(len(c["K"]) == 3 and len(c["dist"]) == 5 for c in cal["cameras"])
    assert http.get(f"/v1/calibrations/{cal['id']}").json() == cal
    assert http.delete(f"/v1/calibrations/{cal['id']}").status_code == 204
    assert http.get(f"/v1/calibrations/{cal['id']}").status_code == 404


def test_template_upload(http: httpx.Client, testdata: FindTestdata) -> None:
    glb = testdata(TEMPLATE_GLB).read_bytes()
    response = http.post("/v1/templates", params={"name": "simple"}, content=glb)
    assert response.status_code == 201, response.text
    template = response.json()
    assert template["n_joints"] == 2 and template["n_vertices"] > 0
    assert template["size_bytes"] == len(glb)
    assert http.get("/v1/templates").json()["data"] == [template]


def test_job_with_template_and_separate_calibration(
    http: httpx.Client, live_api, tmp_path: Path, testdata: FindTestdata
) -> None:
    folder_zip = bundle_zip(tmp_path, frames=2, with_calibration=False)
    seq = http.post("/v1/sequences", content=folder_zip).json()
    assert seq["has_calibration"] is False
    cal_path = tmp_path / "cal.json"
    from worker.vision.calibration import synthetic_ring, write_calibration_json

    write_calibration_json(synthetic_ring(4, BUNDLE_WIDTH, BUNDLE_HEIGHT), cal_path)
    cal = http.post("/v1/calibrations", content=cal_path.read_bytes()).json()
    tpl = http.post("/v1/templates", content=testdata(TEMPLATE_GLB).read_bytes()).json()
    body = {
        "sequence_id": seq["id"],
        "calibration_id": cal["id"],
        "persons": [tpl["id"], "auto"],
        "options": {"pipeline": "foreground"},
    }
    job = http.post("/v1/jobs", json=body).json()
    assert job["persons"] == [tpl["id"], "auto"]
    job_dir = live_api.layout.job_dir(job["id"])
    assert json.loads((job_dir / "calibration.json").read_text())["cameras"][0]["name"] == "cam00"
    assert (job_dir / "templates" / f"{tpl['id']}.glb").is_file()
    live_api.drain()
    done = http.get(f"/v1/jobs/{job['id']}").json()
    assert done["state"] == "succeeded", done
    assert [p["person"] for p in done["progress"]["persons"]][1] == "auto"


def test_job_persons_counted_or_given(http: httpx.Client, live_api, tmp_path: Path) -> None:
    """``persons: "auto"`` (counted) stays the string through the API and the job file; a
    count of 1 is a list of one "auto" entry (one person, not counted)."""
    seq = _upload_bundle(http, tmp_path, frames=2)
    counted = http.post("/v1/jobs", json={"sequence_id": seq["id"], "persons": "auto"})
    assert counted.status_code == 201, counted.text
    assert counted.json()["persons"] == "auto"
    spec = json.loads((live_api.layout.job_dir(counted.json()["id"]) / "job.json").read_text())
    assert spec["persons"] == "auto"
    one = http.post("/v1/jobs", json={"sequence_id": seq["id"], "persons": 1}).json()
    assert one["persons"] == ["auto"]
    bad = http.post("/v1/jobs", json={"sequence_id": seq["id"], "persons": "everyone"})
    assert bad.status_code == 422 and "persons" in bad.text


def test_cancel_queued_then_delete(http: httpx.Client, live_api, tmp_path: Path) -> None:
    seq = _upload_bundle(http, tmp_path, frames=2)
    job = http.post("/v1/jobs", json={"sequence_id": seq["id"]}).json()
    assert http.delete(f"/v1/sequences/{seq['id']}").status_code == 409
    conflict = http.delete(f"/v1/jobs/{job['id']}")
    assert conflict.status_code == 409 and conflict.json()["detail"] == errors.JOB_NOT_FINISHED
    cancelled = http.post(f"/v1/jobs/{job['id']}/cancel")
    assert cancelled.status_code == 202 and cancelled.json()["state"] == "cancelled"
    live_api.drain()  # the stale queue entry does nothing
    assert http.get(f"/v1/jobs/{job['id']}").json()["state"] == "cancelled"
    again = http.post(f"/v1/jobs/{job['id']}/cancel")
    assert again.status_code == 409 and again.json()["detail"] == errors.JOB_ALREADY_FINISHED
    assert http.delete(f"/v1/jobs/{job['id']}").status_code == 204
    assert http.get(f"/v1/jobs/{job['id']}").status_code == 404
    assert not live_api.layout.job_dir(job["id"]).exists()
    assert http.delete(f"/v1/sequences/{seq['id']}").status_code == 204


def test_bearer_header_accepted(live_api, api_key: str) -> None:
    headers = {"Authorization": f"Bearer {api_key}"}
    assert httpx.get(f"{live_api.url}/v1/jobs", headers=headers).status_code == 200


def test_revoked_key_is_refused(live_api) -> None:
    from server.auth import revoke_key

    key = live_api.new_key("short-lived")
    with live_api.client(key) as client:
        assert client.get("/v1/jobs").status_code == 200
        assert revoke_key(live_api.layout.keys_file, key.split("_")[1])
        response = client.get("/v1/jobs")
    assert response.status_code == 401 and response.json()["detail"] == errors.INVALID_API_KEY


def test_failing_job_keeps_the_traceback(http: httpx.Client, live_api, tmp_path: Path) -> None:
    seq = _upload_bundle(http, tmp_path, frames=3)
    frame = live_api.layout.bundle_dir(seq["id"]) / "cameras" / "cam01" / "000002.png"
    frame.write_bytes(b"broken after upload")  # the disk went bad under the job
    job = http.post(
        "/v1/jobs", json={"sequence_id": seq["id"], "options": {"pipeline": "foreground"}}
    )
    live_api.drain()
    failed = http.get(f"/v1/jobs/{job.json()['id']}").json()
    assert failed["state"] == "failed"
    assert failed["error"].startswith("BundleError: ") and "cam01/000002.png" in failed["error"]
    assert failed["progress"]["frame"] == 2  # frames 0 and 1 were done
    error_file = live_api.layout.job_dir(failed["id"]) / "error.txt"
    assert "Traceback (most recent call last)" in error_file.read_text()


def test_embedded_redis_and_bootstrap_key(tmp_path: Path) -> None:
    from service_fixtures import ThreadedUvicorn

    from server.app import create_app
    from server.settings import Settings

    secret = "a-long-enough-bootstrap-secret"
    settings = Settings(data_dir=tmp_path / "data", redis_url=None, api_key=secret)
    server = ThreadedUvicorn(create_app(settings)).start()
    try:
        assert httpx.get(f"{server.url}/healthz").json()["redis"] == "ok"
        url = (tmp_path / "data" / "redis" / "redis.url").read_text().strip()
        import redis

        client = redis.Redis.from_url(url)
        assert client.config_get("appendonly")["appendonly"] == "yes"
        assert client.config_get("dir")["dir"] == str((tmp_path / "data" / "redis").resolve())
        client.close()
        listing = httpx.get(f"{server.url}/v1/jobs", headers={"X-API-Key": secret})
        assert listing.status_code == 200 and listing.json()["count"] == 0
    finally:
        server.stop()
    assert not (tmp_path / "data" / "redis" / "redis.url").exists()  # embedded server stopped


def test_settings_refuse_placeholder_secret_outside_development(tmp_path: Path) -> None:
    import pytest
    from pydantic import ValidationError

    from server.settings import Settings

    Settings(environment="development", api_key="changeme")
    with pytest.raises(ValidationError, match="placeholder"):
        Settings(environment="production", api_key="changeme")
    Settings(environment="production", api_key="x" * 32)
