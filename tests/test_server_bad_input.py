"""The bad-input matrix: each bad request gets the right 4xx, a fixed detail string and the
problems, and nothing already stored changes (no partial files either)."""

from __future__ import annotations

import io
import json
import stat
import zipfile
from collections.abc import Iterator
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
    bundle_zip,
    make_bundle,
    zip_folder,
)

from api import errors

pytest_plugins = ["conftest_service"]

UNKNOWN_JOB = "job_0123456789abcdef"


def _zip_bytes(entries: dict[str, bytes]) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in entries.items():
            zf.writestr(name, data)
    return buffer.getvalue()


@pytest.fixture
def stored_sequence(http: httpx.Client, tmp_path: Path) -> dict:
    """One good sequence, stored before the ``unchanged`` snapshot is taken."""
    response = http.post("/v1/sequences", content=bundle_zip(tmp_path, "good", frames=2))
    assert response.status_code == 201
    return response.json()


def test_corrupt_image(http, unchanged, tmp_path: Path) -> None:
    folder = make_bundle(tmp_path / "b", frames=3)
    frame = folder / "cameras" / "cam02" / "000001.png"
    frame.write_bytes(frame.read_bytes()[:60])  # truncated PNG
    response = http.post(
        "/v1/sequences", content=zip_folder(folder, tmp_path / "b.zip").read_bytes()
    )
    problems = assert_error(response, 422, errors.INVALID_BUNDLE)
    assert any("cameras/cam02/000001.png" in p and "unreadable" in p for p in problems), problems


def test_truncated_video(http, unchanged, tmp_path: Path) -> None:
    folder = make_bundle(tmp_path / "b", frames=2)
    for cam in ("cam00", "cam01", "cam02", "cam03"):
        writer = cv2.VideoWriter(
            str(folder / "cameras" / f"{cam}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 25.0,
            (BUNDLE_WIDTH, BUNDLE_HEIGHT),
        )  # fmt: skip
        assert writer.isOpened()
        for i in range(12):
            writer.write(np.full((BUNDLE_HEIGHT, BUNDLE_WIDTH, 3), 20 * i, np.uint8))
        writer.release()
        for png in (folder / "cameras" / cam).iterdir():
            png.unlink()
        (folder / "cameras" / cam).rmdir()
    video = folder / "cameras" / "cam01.mp4"
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 3])
    response = http.post(
        "/v1/sequences", content=zip_folder(folder, tmp_path / "b.zip").read_bytes()
    )
    problems = assert_error(response, 422, errors.INVALID_BUNDLE)
    assert any("cam01.mp4" in p for p in problems), problems


def test_wrong_calibration_shapes(http, unchanged) -> None:
    bad = {"cameras": [{"name": "cam0", "width": 10, "height": 10, "K": [[1, 0], [0, 1]],
                        "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "t": [0, 0, 1]}]}  # fmt: skip
    response = http.post("/v1/calibrations", content=json.dumps(bad).encode())
    problems = assert_error(response, 422, errors.INVALID_CALIBRATION)
    assert problems == [
        "calibration.json: camera 'cam0', field 'K': expected shape (3, 3), got (2, 2)"
    ]
    unsupported = http.post("/v1/calibrations", params={"filename": "cal.xml"}, content=b"<x/>")
    assert_error(unsupported, 415, errors.UNSUPPORTED_FORMAT)


def test_calibration_for_other_cameras(http, stored_sequence, unchanged, tmp_path: Path) -> None:
    from worker.vision.calibration import Calibration, synthetic_ring, write_calibration_json

    ring = synthetic_ring(4, BUNDLE_WIDTH, BUNDLE_HEIGHT)
    renamed = Calibration(tuple(
        type(c)(f"studio{i}", c.width, c.height, c.K, c.dist, c.R, c.t)
        for i, c in enumerate(ring.cameras)
    ))  # fmt: skip
    write_calibration_json(renamed, tmp_path / "other.json")
    cal = http.post("/v1/calibrations", content=(tmp_path / "other.json").read_bytes()).json()
    response = http.post(
        "/v1/jobs", json={"sequence_id": stored_sequence["id"], "calibration_id": cal["id"]}
    )
    problems = assert_error(response, 422, errors.BUNDLE_CALIBRATION_MISMATCH)
    assert any(
        "camera cam00: has frames under cameras/ but no calibration entry" in p for p in problems
    )
    assert any("camera studio0: calibrated but has no frames" in p for p in problems)
    http.delete(f"/v1/calibrations/{cal['id']}")


def test_calibration_of_other_size_on_upload(http, unchanged, tmp_path: Path) -> None:
    from worker.vision.calibration import synthetic_ring, write_calibration_json

    write_calibration_json(synthetic_ring(4, 2 * BUNDLE_WIDTH, BUNDLE_HEIGHT), tmp_path / "c.json")
    cal = http.post("/v1/calibrations", content=(tmp_path / "c.json").read_bytes()).json()
    response = http.post(
        "/v1/sequences",
        params={"calibration_id": cal["id"]},
        content=bundle_zip(tmp_path, frames=2, with_calibration=False),
    )
    problems = assert_error(response, 422, errors.INVALID_BUNDLE)
    assert any("image is 48 x 40 (W x H) but the calibration of camera cam00 says 96 x 40" in p
               for p in problems), problems  # fmt: skip
    http.delete(f"/v1/calibrations/{cal['id']}")


def test_frame_counts_differ(http, unchanged, tmp_path: Path) -> None:
    folder = make_bundle(tmp_path / "b", frames=4)
    (folder / "cameras" / "cam03" / "000002.png").unlink()
    response = http.post(
        "/v1/sequences", content=zip_folder(folder, tmp_path / "b.zip").read_bytes()
    )
    problems = assert_error(response, 422, errors.INVALID_BUNDLE)
    assert problems == ["camera cam03: 1 frame missing that other cameras have: 000002"]


def test_no_calibration_anywhere(http, unchanged, tmp_path: Path) -> None:
    seq = http.post("/v1/sequences", content=bundle_zip(tmp_path, frames=2, with_calibration=False))
    assert seq.status_code == 201
    response = http.post("/v1/jobs", json={"sequence_id": seq.json()["id"]})
    assert_error(response, 422, errors.NO_CALIBRATION)
    http.delete(f"/v1/sequences/{seq.json()['id']}")


def test_zip_slip(http, unchanged, live_api) -> None:
    body = _zip_bytes({"cameras/cam00/000000.png": b"x", "../../escaped.txt": b"gotcha"})
    problems = assert_error(http.post("/v1/sequences", content=body), 400, errors.UNSAFE_ARCHIVE)
    assert problems == ["../../escaped.txt: path leaves the archive folder ('..')"]
    assert not (live_api.layout.root / "escaped.txt").exists()
    assert not (live_api.layout.root.parent / "escaped.txt").exists()


def test_symlink_entry(http, unchanged) -> None:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as zf:
        link = zipfile.ZipInfo("cameras/cam00")
        link.external_attr = (stat.S_IFLNK | 0o777) << 16
        zf.writestr(link, "/etc")
    response = http.post("/v1/sequences", content=buffer.getvalue())
    assert assert_error(response, 400, errors.UNSAFE_ARCHIVE) == ["cameras/cam00: symbolic link"]


def test_zip_bomb(http, unchanged) -> None:
    body = _zip_bytes({"cameras/cam00/000000.png": bytes(64 * 1024 * 1024)})
    assert len(body) < LIVE_MAX_UPLOAD_BYTES
    problems = assert_error(http.post("/v1/sequences", content=body), 413, errors.ARCHIVE_TOO_LARGE)
    assert "the limit is" in problems[0]


def test_oversize_upload_declared(http, unchanged) -> None:
    body = b"\0" * (LIVE_MAX_UPLOAD_BYTES + 1)
    problems = assert_error(http.post("/v1/sequences", content=body), 413, errors.UPLOAD_TOO_LARGE)
    assert "Content-Length" in problems[0]


def test_oversize_upload_streamed(http, unchanged) -> None:
    def chunks() -> Iterator[bytes]:  # no Content-Length: chunked transfer
        for _ in range(LIVE_MAX_UPLOAD_BYTES // 65536 + 4):
            yield b"\0" * 65536

    response = http.post("/v1/sequences", content=chunks())
    problems = assert_error(response, 413, errors.UPLOAD_TOO_LARGE)
    assert problems == [f"body exceeds the limit of {LIVE_MAX_UPLOAD_BYTES} bytes"]


def test_not_a_zip_and_empty(http, unchanged) -> None:
    assert_error(http.post("/v1/sequences", content=b"hello"), 400, errors.BAD_ARCHIVE)
    assert_error(http.post("/v1/sequences", content=b""), 400, errors.EMPTY_UPLOAD)


def _assert_no_server_path(problems: list[str], live_api) -> None:
    """No problem line names a folder of the server (data dir, staging folder)."""
    for problem in problems:
        assert str(live_api.layout.root) not in problem, problem
        assert str(live_api.layout.tmp_dir) not in problem, problem
        assert "/tmp/" not in problem, problem


def test_invalid_template(http, unchanged, live_api) -> None:
    response = http.post("/v1/templates", content=b"glTF not really")
    problems = assert_error(response, 422, errors.INVALID_TEMPLATE)
    assert len(problems) == 1 and problems[0].startswith("template.glb: GltfTemplateError: ")
    assert "not a readable glTF file" in problems[0]
    _assert_no_server_path(problems, live_api)
    named = http.post("/v1/templates", params={"filename": "actor.glb"}, content=b"glTF no")
    problems = assert_error(named, 422, errors.INVALID_TEMPLATE)
    assert problems[0].startswith("actor.glb: GltfTemplateError: "), problems
    _assert_no_server_path(problems, live_api)


def test_bundle_with_broken_template(http, unchanged, live_api, tmp_path: Path) -> None:
    folder = make_bundle(tmp_path / "b", frames=2)
    (folder / "templates").mkdir()
    (folder / "templates" / "p1.glb").write_bytes(b"glTF\x02\x00\x00\x00 garbage")
    response = http.post(
        "/v1/sequences", content=zip_folder(folder, tmp_path / "b.zip").read_bytes()
    )
    problems = assert_error(response, 422, errors.INVALID_BUNDLE)
    assert len(problems) == 1 and problems[0].startswith("templates/p1.glb: "), problems
    _assert_no_server_path(problems, live_api)


MALFORMED_YAML = b"%YAML:1.0\n---\nfoo: [\n"
"""An OpenCV FileStorage YAML file whose parse fails (cv2 raises SystemError)."""


def test_malformed_easymocap_yaml(http, unchanged, live_api) -> None:
    response = http.post(
        "/v1/calibrations", params={"filename": "intri.yml"}, content=MALFORMED_YAML
    )
    problems = assert_error(response, 422, errors.INVALID_CALIBRATION)
    assert problems == [
        "intri.yml: not readable as OpenCV FileStorage YAML: line 3: Missing , between the "
        "elements"
    ]
    pair = _zip_bytes({"intri.yml": MALFORMED_YAML, "extri.yml": MALFORMED_YAML})
    response = http.post("/v1/calibrations", params={"filename": "calib.zip"}, content=pair)
    problems = assert_error(response, 422, errors.INVALID_CALIBRATION)
    assert len(problems) == 1, problems
    assert problems[0].startswith("intri.yml: not readable as OpenCV FileStorage YAML: line 3")
    _assert_no_server_path(problems, live_api)


@pytest.mark.parametrize(
    ("method", "path", "detail"),
    [
        ("GET", f"/v1/jobs/{UNKNOWN_JOB}", errors.JOB_NOT_FOUND),
        ("POST", f"/v1/jobs/{UNKNOWN_JOB}/cancel", errors.JOB_NOT_FOUND),
        ("DELETE", f"/v1/jobs/{UNKNOWN_JOB}", errors.JOB_NOT_FOUND),
        ("GET", f"/v1/jobs/{UNKNOWN_JOB}/results", errors.JOB_NOT_FOUND),
        ("GET", f"/v1/jobs/{UNKNOWN_JOB}/results/tracks.json", errors.JOB_NOT_FOUND),
        ("GET", "/v1/sequences/seq_0123456789abcdef", errors.SEQUENCE_NOT_FOUND),
        ("GET", "/v1/sequences/..api_keys.json", errors.SEQUENCE_NOT_FOUND),
        ("GET", "/v1/calibrations/cal_0123456789abcdef", errors.CALIBRATION_NOT_FOUND),
        ("DELETE", "/v1/templates/tpl_0123456789abcdef", errors.TEMPLATE_NOT_FOUND),
    ],
)
def test_unknown_ids(http, unchanged, method: str, path: str, detail: str) -> None:
    assert_error(http.request(method, path), 404, detail)


def test_path_traversal_ids(http, unchanged) -> None:
    assert http.get("/v1/sequences/..%2F..%2Fapi_keys.json").status_code == 404
    assert http.get(f"/v1/jobs/{UNKNOWN_JOB}/results/..%2F..%2Fapi_keys.json").status_code == 404


def test_unknown_ids_in_job_body(http, stored_sequence, unchanged) -> None:
    missing_seq = http.post("/v1/jobs", json={"sequence_id": "seq_0123456789abcdef"})
    assert_error(missing_seq, 404, errors.SEQUENCE_NOT_FOUND)
    base = {"sequence_id": stored_sequence["id"]}
    missing_cal = http.post("/v1/jobs", json={**base, "calibration_id": "cal_0123456789abcdef"})
    assert_error(missing_cal, 404, errors.CALIBRATION_NOT_FOUND)
    missing_tpl = http.post("/v1/jobs", json={**base, "persons": ["tpl_0123456789abcdef"]})
    assert_error(missing_tpl, 404, errors.TEMPLATE_NOT_FOUND)
    bad_option = http.post("/v1/jobs", json={**base, "options": {"pipeline": "magic"}})
    assert assert_error(bad_option, 422, errors.REQUEST_VALIDATION) == [
        "body.options.pipeline: Input should be 'capture' or 'foreground'"
    ]
    bad_body = http.post("/v1/jobs", json={"persons": "auto"})
    problems = assert_error(bad_body, 422, errors.REQUEST_VALIDATION)
    assert "body.sequence_id: Field required" in problems


def test_missing_and_wrong_api_key(live_api, unchanged) -> None:
    with live_api.client(None) as anonymous:
        for method, path in (
            ("GET", "/v1/jobs"),
            ("POST", "/v1/sequences"),
            ("GET", "/v1/templates"),
        ):
            assert_error(anonymous.request(method, path), 401, errors.MISSING_API_KEY)
    wrong_format = live_api.client("not-a-key")
    assert_error(wrong_format.get("/v1/jobs"), 401, errors.INVALID_API_KEY)
    real = live_api.new_key()
    forged = real[:-4] + ("AAAA" if not real.endswith("AAAA") else "BBBB")
    with live_api.client(forged) as client:
        assert_error(client.get("/v1/jobs"), 401, errors.INVALID_API_KEY)
        assert_error(client.post("/v1/sequences", content=b"x"), 401, errors.INVALID_API_KEY)
    wrong_format.close()


def test_another_keys_resources(http, live_api, stored_sequence, tmp_path: Path) -> None:
    job = http.post("/v1/jobs", json={"sequence_id": stored_sequence["id"]}).json()
    with live_api.client(live_api.new_key("intruder")) as other:
        assert_error(other.get(f"/v1/jobs/{job['id']}"), 404, errors.JOB_NOT_FOUND)
        assert_error(other.post(f"/v1/jobs/{job['id']}/cancel"), 404, errors.JOB_NOT_FOUND)
        assert_error(other.delete(f"/v1/jobs/{job['id']}"), 404, errors.JOB_NOT_FOUND)
        assert_error(other.get(f"/v1/jobs/{job['id']}/results"), 404, errors.JOB_NOT_FOUND)
        assert_error(
            other.get(f"/v1/sequences/{stored_sequence['id']}"), 404, errors.SEQUENCE_NOT_FOUND
        )
        taken = other.post("/v1/jobs", json={"sequence_id": stored_sequence["id"]})
        assert_error(taken, 404, errors.SEQUENCE_NOT_FOUND)
        assert other.get("/v1/jobs").json() == {"data": [], "count": 0}
    assert http.get(f"/v1/jobs/{job['id']}").json()["state"] == "queued"
    http.post(f"/v1/jobs/{job['id']}/cancel")


JOB_KEY_SUFFIXES = (":progress", ":cancel", ":lease")
"""Suffixes of the Redis keys kept beside a job record (worker.jobs.store)."""


def test_job_ids_are_parsed_before_any_lookup(http, live_api, stored_sequence) -> None:
    """A job id with a store key's suffix answers 404, the same for the job's owner, another
    key and an unknown id: no other Redis key is ever read as a job record."""
    import redis

    from api.progress import Progress
    from worker.jobs.store import JobStore

    job = http.post("/v1/jobs", json={"sequence_id": stored_sequence["id"]}).json()
    with redis.Redis.from_url(live_api.redis_url) as r:
        store = JobStore(r)
        store.write_progress(job["id"], Progress(stage="tracking", frame=1, n_frames=2))
        store.request_cancel(job["id"])
        store.acquire_lease(job["id"], 60.0)
    routes = [
        ("GET", "{}"),
        ("POST", "{}/cancel"),
        ("DELETE", "{}"),
        ("GET", "{}/results"),
        ("GET", "{}/results/tracks.json"),
    ]
    with live_api.client(live_api.new_key("intruder")) as other:
        for suffix in JOB_KEY_SUFFIXES:
            for method, pattern in routes:
                for client, job_id in (
                    (other, job["id"]),
                    (http, job["id"]),
                    (other, UNKNOWN_JOB),
                ):
                    path = "/v1/jobs/" + pattern.format(job_id + suffix)
                    assert_error(client.request(method, path), 404, errors.JOB_NOT_FOUND)
        for malformed in ("job_x", "JOB_0123456789ABCDEF", "seq_0123456789abcdef", "job_%00"):
            assert_error(other.get(f"/v1/jobs/{malformed}"), 404, errors.JOB_NOT_FOUND)
    with redis.Redis.from_url(live_api.redis_url) as r:
        JobStore(r).redis.delete(JobStore.lease_key(job["id"]))
    http.post(f"/v1/jobs/{job['id']}/cancel")


def test_nul_byte_in_names(http, live_api, stored_sequence) -> None:
    job = http.post("/v1/jobs", json={"sequence_id": stored_sequence["id"]}).json()
    for name in ("a%00b", "%00", "labels/%00.png"):
        response = http.get(f"/v1/jobs/{job['id']}/results/{name}")
        assert_error(response, 404, errors.RESULT_NOT_FOUND)
    assert http.get("/viewer/app/src/app%00.js").status_code == 404
    assert http.get("/viewer/three/build/%00").status_code == 404
    http.post(f"/v1/jobs/{job['id']}/cancel")


def test_job_options_checked_at_submit(http, stored_sequence, unchanged) -> None:
    """Options are checked against the worker's settings models at submit: 422 naming each
    bad field, nothing stored."""
    base = {"sequence_id": stored_sequence["id"]}
    cases = {
        "tracking": {"no_such_field": 1, "processes": "many"},
        "initialisation": {"particles": 1},
        "min_frame_s": True,
        "pad": "x",
    }
    problems = assert_error(
        http.post("/v1/jobs", json={**base, "options": cases}), 422, errors.REQUEST_VALIDATION
    )
    fields = sorted(p.split(":")[0] for p in problems)
    assert fields == [
        "body.options.initialisation.particles",
        "body.options.min_frame_s",
        "body.options.pad",
        "body.options.tracking.no_such_field",
        "body.options.tracking.processes",
    ], problems
    nested = {"tracking": {"global": {"iterations": 0}}}
    problems = assert_error(
        http.post("/v1/jobs", json={**base, "options": nested}), 422, errors.REQUEST_VALIDATION
    )
    assert problems == [
        "body.options.tracking.global.iterations: Input should be greater than or equal to 1"
    ]
    assert http.get("/v1/jobs").json()["count"] == 0


def test_job_keeps_the_options_given(http, stored_sequence) -> None:
    options = {"pipeline": "foreground", "tracking": {"global": {"iterations": 4}}}
    created = http.post("/v1/jobs", json={"sequence_id": stored_sequence["id"], "options": options})
    assert created.status_code == 201, created.text
    job = created.json()
    assert job["options"] == options
    assert http.get(f"/v1/jobs/{job['id']}").json()["options"] == options
    http.post(f"/v1/jobs/{job['id']}/cancel")


OVERSIZE_JSON_BYTES = 2 * 1024 * 1024
"""Size of the padded job bodies, bytes: over the default max_json_bytes (1 MiB)."""


def test_oversize_json_body(http, live_api, stored_sequence, unchanged) -> None:
    from server.settings import MAX_JSON_BYTES

    assert live_api.settings.max_json_bytes == MAX_JSON_BYTES < OVERSIZE_JSON_BYTES
    body = {"sequence_id": stored_sequence["id"], "options": {"pad": "x" * OVERSIZE_JSON_BYTES}}
    declared = http.post("/v1/jobs", json=body)
    problems = assert_error(declared, 413, errors.REQUEST_TOO_LARGE)
    length = int(declared.request.headers["content-length"])
    assert problems == [f"Content-Length {length} exceeds the limit of {MAX_JSON_BYTES} bytes"]
    raw = json.dumps(body).encode()

    def chunks() -> Iterator[bytes]:  # no Content-Length: chunked transfer
        for start in range(0, len(raw), 65536):
            yield raw[start : start + 65536]

    response = http.post("/v1/jobs", content=chunks(), headers={"content-type": "application/json"})
    problems = assert_error(response, 413, errors.REQUEST_TOO_LARGE)
    assert problems == [f"body exceeds the limit of {MAX_JSON_BYTES} bytes"]
    assert http.get("/v1/jobs").json() == {"data": [], "count": 0}


SECURITY_HEADERS = {"referrer-policy": "no-referrer", "x-content-type-options": "nosniff"}


def test_security_headers(http, live_api) -> None:
    """API answers (errors too), the viewer page and its assets carry the security headers;
    the viewer's policy allows its own scripts only, the API's nothing."""
    from server.headers import API_POLICY, VIEWER_POLICY

    responses = {
        "/v1/jobs": (http.get("/v1/jobs"), API_POLICY),
        "/v1/jobs/<unknown>": (http.get(f"/v1/jobs/{UNKNOWN_JOB}"), API_POLICY),
        "/healthz": (http.get("/healthz"), API_POLICY),
        "/viewer/<job>": (http.get(f"/viewer/{UNKNOWN_JOB}"), VIEWER_POLICY),
        "/viewer/app.js": (http.get("/viewer/app/src/app.js"), VIEWER_POLICY),
        "/v1/jobs (413)": (
            http.post("/v1/jobs", content=b"x" * (2 * 1024 * 1024)),
            API_POLICY,
        ),
    }
    for what, (response, policy) in responses.items():
        for name, value in SECURITY_HEADERS.items():
            assert response.headers.get(name) == value, (what, response.headers)
        assert response.headers.get("content-security-policy") == policy, what
    assert "script-src 'self' 'sha256-" in VIEWER_POLICY and "unsafe" not in VIEWER_POLICY
    assert API_POLICY.startswith("default-src 'none'")


def test_api_key_never_in_the_access_log(redis_url: str, tmp_path: Path) -> None:
    """A key in a query string (the viewer takes it from the fragment only) is masked in the
    access log of a real server process."""
    from service_fixtures import start_server, stop_process

    secret = "trp_0123456789ab_NotARealSecretButLongEnough"
    server = start_server(tmp_path / "data", redis_url, tmp_path / "server.log")
    try:
        with httpx.Client(base_url=server.url, timeout=10.0) as client:
            assert client.get(f"/viewer/{UNKNOWN_JOB}?key={secret}").status_code == 200
            assert client.get(f"/v1/jobs?api_key={secret}&state=queued").status_code == 401
            assert client.get(f"/v1/jobs?x=1&KEY={secret}").status_code == 401
    finally:
        stop_process(server.process)
    log = server.log()
    assert f"GET /viewer/{UNKNOWN_JOB}?key=*** HTTP/1.1" in log, log
    assert "GET /v1/jobs?api_key=***&state=queued HTTP/1.1" in log, log
    assert "GET /v1/jobs?x=1&KEY=*** HTTP/1.1" in log, log
    assert secret not in log and secret[:20] not in log
