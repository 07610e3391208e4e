"""Python client of the Troupe API (httpx).

Exceptions (every one the client raises derives from TroupeError)::

    TroupeError
    ├── TransportError        the server could not be reached or did not answer in time
    │                         (wraps httpx.TransportError: connect, read, write, pool, ...)
    └── ApiError              the server answered 4xx / 5xx; .status, .detail, .problems,
        │                     .request, .response (the httpx objects)
        ├── BadRequest        400  (unsafe or corrupt archive, empty upload)
        ├── Unauthorized      401  (missing or invalid API key)
        ├── NotFound          404  (unknown id, or another key's resource)
        ├── Conflict          409  (cancel a finished job, delete a running one)
        ├── PayloadTooLarge   413  (upload or unpacked archive over the limit)
        ├── UnsupportedMedia  415  (calibration format)
        ├── Unprocessable     422  (the content is invalid: bundle, calibration, template)
        └── ServerError       5xx

Timeouts come from :class:`Timeouts` (safe defaults: no call hangs forever; an upload's read
timeout grows with its size, or is set with ``Timeouts(upload_read=...)``); the transport is
injectable (``transport=``) for tests and proxies. The client imports ``api`` only.
"""

from __future__ import annotations

import os
import tempfile
import time
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import httpx
from httpx import Timeout

from api import API_PREFIX
from api.calibrations import CalibrationPublic, CalibrationsPublic
from api.errors import ErrorDetail
from api.jobs import JobCreate, JobPublic, JobsPublic, JobState
from api.results import ResultsPublic
from api.sequences import SIZE_MISMATCH_PARAMETER, SequencePublic, SequencesPublic, SizeMismatch
from api.templates import TemplatePublic, TemplatesPublic

DEFAULT_URL = "http://127.0.0.1:8000"
API_KEY_HEADER = "X-API-Key"

UPLOAD_CHUNK_BYTES = 1024 * 1024
"""Bytes per chunk of a streamed upload."""

DOWNLOAD_CHUNK_BYTES = 1024 * 1024
"""Bytes per chunk of a streamed download."""

POLL_INTERVAL_S = 0.5
"""Seconds between two GET /v1/jobs/{id} while waiting for a job."""


# ---------------------------------------------------------------------- exceptions
class TroupeError(Exception):
    """Base of every error this client raises."""


class TransportError(TroupeError):
    """The request did not get an answer (connection refused, timeout, broken stream)."""

    def __init__(self, message: str, request: httpx.Request | None = None) -> None:
        super().__init__(message)
        self.request = request


class ApiError(TroupeError):
    """The server answered with an error status."""

    def __init__(
        self,
        status: int,
        detail: str,
        problems: list[str],
        request: httpx.Request,
        response: httpx.Response,
    ) -> None:
        lines = "".join(f"\n  - {p}" for p in problems)
        super().__init__(f"{status} {detail}{lines}")
        self.status, self.detail, self.problems = status, detail, problems
        self.request, self.response = request, response


class BadRequest(ApiError):
    """400."""


class Unauthorized(ApiError):
    """401."""


class NotFound(ApiError):
    """404."""


class Conflict(ApiError):
    """409."""


class PayloadTooLarge(ApiError):
    """413."""


class UnsupportedMedia(ApiError):
    """415."""


class Unprocessable(ApiError):
    """422."""


class ServerError(ApiError):
    """5xx."""


_BY_STATUS: dict[int, type[ApiError]] = {
    400: BadRequest,
    401: Unauthorized,
    404: NotFound,
    409: Conflict,
    413: PayloadTooLarge,
    415: UnsupportedMedia,
    422: Unprocessable,
}


def error_for(response: httpx.Response) -> ApiError:
    """The ApiError subclass for an error response (body ErrorDetail when it parses)."""
    try:
        body = ErrorDetail.model_validate(response.json())
        detail, problems = body.detail, body.problems
    except (ValueError, TypeError):
        detail, problems = response.reason_phrase or "error", []
    cls = _BY_STATUS.get(response.status_code)
    if cls is None:
        cls = ServerError if response.status_code >= 500 else ApiError
    return cls(response.status_code, detail, problems, response.request, response)


# ---------------------------------------------------------------------- config
GIB = 1024**3

UPLOAD_READ_S_PER_GIB = 30.0
"""Seconds added to the read timeout of an upload per GiB sent: the server answers only once
the upload is validated (every frame decoded); about 3x the validation time measured
(docs/notes/service.md)."""


@dataclass(frozen=True)
class Timeouts:
    """Seconds: connect, read (each wait for bytes), write (each send), pool (a free
    connection). Uploads and downloads are streamed, so these bound stalls, not totals.

    An upload's read timeout is the wait for the answer after the last byte, while the server
    unpacks and validates; it grows with the upload: ``read + upload_read_per_gib`` seconds per
    GiB, or ``upload_read`` seconds exactly when that is set (``troupe upload
    --upload-timeout``, TROUPE_UPLOAD_TIMEOUT_S).
    """

    connect: float = 5.0
    read: float = 60.0
    write: float = 60.0
    pool: float = 5.0
    upload_read_per_gib: float = UPLOAD_READ_S_PER_GIB
    upload_read: float | None = None

    def httpx(self) -> httpx.Timeout:
        return httpx.Timeout(connect=self.connect, read=self.read, write=self.write, pool=self.pool)

    def upload_read_s(self, nbytes: int) -> float:
        """Read timeout of an upload of ``nbytes`` bytes, seconds."""
        if self.upload_read is not None:
            return self.upload_read
        return self.read + self.upload_read_per_gib * nbytes / GIB

    def for_upload(self, nbytes: int) -> Timeout:
        """The timeouts of an upload of ``nbytes`` bytes (read: :meth:`upload_read_s`)."""
        return httpx.Timeout(
            connect=self.connect,
            read=self.upload_read_s(nbytes),
            write=self.write,
            pool=self.pool,
        )


def _file_chunks(path: Path, on_bytes: Callable[[int], None] | None) -> Iterator[bytes]:
    with open(path, "rb") as handle:
        while chunk := handle.read(UPLOAD_CHUNK_BYTES):
            if on_bytes is not None:
                on_bytes(len(chunk))
            yield chunk


def zip_bundle(folder: Path, dest: Path) -> Path:
    """Zip a bundle folder (entries relative to it; hidden files left out) into ``dest``."""
    with zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zf:
        for path in sorted(Path(folder).rglob("*")):
            rel = path.relative_to(folder)
            if path.is_file() and not any(part.startswith(".") for part in rel.parts):
                # PNG / JPEG / MP4 are compressed already: store them, deflate the rest.
                method = (
                    zipfile.ZIP_STORED
                    if path.suffix.lower() in (".png", ".jpg", ".jpeg", ".mp4", ".glb")
                    else zipfile.ZIP_DEFLATED
                )
                zf.write(path, rel.as_posix(), compress_type=method)
    return dest


BARE_VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv")
BARE_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
BARE_TOP_FILES = ("calibration.json", "initial_poses.json")
"""What a list of files is sent as (the client imports only ``api``, so these repeat
worker.vision.bundle's suffixes): a video per camera, a still frame, a top-level bundle file."""


def is_bundle_folder(folder: Path | str) -> bool:
    """Whether ``folder`` is a bundle (it has ``cameras/``): it is sent zipped. Any other
    folder is sent as bare files (:func:`bare_files`)."""
    return (Path(folder) / "cameras").is_dir()


def bare_files(paths: Path | str | list[Path | str]) -> dict[str, Path]:
    """{field name (the file's path in the bundle): file} of a bare upload (no zip).

    A folder: every file in it (hidden ones left out) under its relative path, e.g.
    ``cam0.mp4``, ``cam0/000000.png``, ``calibration.json``. A list of files: a video as
    its name (``cam0.mp4``), ``calibration.json`` / ``initial_poses.json`` as named, a .glb
    as ``templates/<name>``, an image as ``<its folder>/<name>`` (``cam0/000000.png``).
    The server's naming rule (server/bare_files.py) decides what is accepted.
    """
    if isinstance(paths, (str, Path)):
        folder = Path(paths)
        return {
            p.relative_to(folder).as_posix(): p
            for p in sorted(folder.rglob("*"))
            if p.is_file() and not any(x.startswith(".") for x in p.relative_to(folder).parts)
        }
    fields: dict[str, Path] = {}
    for item in paths:
        path = Path(item)
        suffix = path.suffix.lower()
        if path.name in BARE_TOP_FILES or suffix in BARE_VIDEO_SUFFIXES:
            field = path.name
        elif suffix in (".glb", ".gltf"):
            field = f"templates/{path.name}"
        elif suffix in BARE_IMAGE_SUFFIXES:
            field = f"{path.parent.name}/{path.name}"
        else:
            raise TroupeError(f"{path}: not a video, an image, a template or calibration.json")
        if field in fields:
            raise TroupeError(f"{path} and {fields[field]} would both be sent as {field}")
        fields[field] = path
    return fields


class _LazyFile:
    """A file for httpx's multipart encoder that is opened only while it is read (so a bare
    upload of thousands of frames holds one descriptor), counting the bytes read."""

    def __init__(self, path: Path, on_bytes: Callable[[int], None] | None) -> None:
        self.path, self.on_bytes = path, on_bytes
        self.size = path.stat().st_size
        self._pos = 0
        self._handle: BinaryIO | None = None

    def tell(self) -> int:
        return self._pos

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        base = {os.SEEK_SET: 0, os.SEEK_CUR: self._pos, os.SEEK_END: self.size}[whence]
        self._pos = base + offset
        if self._handle is not None:
            self._handle.seek(self._pos)
        return self._pos

    def read(self, n: int = -1) -> bytes:
        if self._handle is None:
            if self._pos >= self.size:
                return b""
            self._handle = open(self.path, "rb")  # noqa: SIM115 - closed at the end below
            self._handle.seek(self._pos)
        chunk = self._handle.read(n)
        self._pos += len(chunk)
        if chunk and self.on_bytes is not None:
            self.on_bytes(len(chunk))
        if not chunk or self._pos >= self.size:
            self._handle.close()
            self._handle = None
        return chunk


# ---------------------------------------------------------------------- the client
class TroupeClient:
    """A session with one Troupe server.

    base_url: e.g. ``http://127.0.0.1:8000`` (default TROUPE_URL or DEFAULT_URL).
    api_key: the key from ``troupe keys create`` (default TROUPE_API_KEY).
    transport: an httpx transport to use instead of the network (tests, proxies).
    """

    def __init__(
        self,
        base_url: str | None = None,
        api_key: str | None = None,
        *,
        timeouts: Timeouts = Timeouts(),
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self.base_url = (base_url or os.environ.get("TROUPE_URL") or DEFAULT_URL).rstrip("/")
        self.timeouts = timeouts
        key = api_key if api_key is not None else os.environ.get("TROUPE_API_KEY")
        headers = {API_KEY_HEADER: key} if key else {}
        self._http = httpx.Client(
            base_url=self.base_url, headers=headers, timeout=timeouts.httpx(), transport=transport
        )

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> TroupeClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ plumbing
    def _send(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        try:
            response = self._http.request(method, path, **kwargs)
        except httpx.TransportError as exc:
            raise TransportError(f"{method} {self.base_url}{path}: {exc}", exc.request) from exc
        if response.is_error:
            raise error_for(response)
        return response

    def _v1(self, path: str) -> str:
        return f"{API_PREFIX}{path}"

    # ------------------------------------------------------------------ health
    def health(self) -> dict[str, Any]:
        """GET /healthz (no key needed)."""
        return self._send("GET", "/healthz").json()

    # ------------------------------------------------------------------ uploads
    def upload_calibration(self, path: Path | str) -> CalibrationPublic:
        """POST a calibration file (its name picks the format); a folder is zipped (EasyMocap
        intri.yml + extri.yml)."""
        path = Path(path)
        with tempfile.TemporaryDirectory() as tmp:
            if path.is_dir():
                path = zip_bundle(path, Path(tmp) / f"{path.name}.zip")
            response = self._send(
                "POST",
                self._v1("/calibrations"),
                params={"filename": path.name},
                content=_file_chunks(path, None),
                headers={"Content-Type": "application/octet-stream",
                         "Content-Length": str(path.stat().st_size)},
            )  # fmt: skip
        return CalibrationPublic.model_validate(response.json())

    def upload_sequence(
        self,
        path: Path | str | list[Path | str],
        *,
        name: str | None = None,
        calibration_id: str | None = None,
        size_mismatch: SizeMismatch = "error",
        on_bytes: Callable[[int], None] | None = None,
    ) -> SequencePublic:
        """POST a sequence: a .zip as it is; a bundle folder (one with ``cameras/``) zipped
        first (to a temporary file); any other folder or file, or a list of files, as bare
        files in a multipart body (:func:`bare_files`: per-camera videos ``<cam>.mp4``,
        per-frame images ``<cam>/<frame>.png``, ``calibration.json``). ``size_mismatch``:
        ``"crop"`` has the server crop frames a few pixels larger than calibrated (the
        sequence's ``warnings`` say so) instead of refusing them. ``on_bytes(n)`` is
        called per chunk sent (progress bars). The read timeout grows with the size
        (:meth:`Timeouts.for_upload`)."""

        def params(default_name: str) -> dict[str, str]:
            query = {"name": name or default_name}
            if calibration_id:
                query["calibration_id"] = calibration_id
            if size_mismatch != "error":
                query[SIZE_MISMATCH_PARAMETER] = size_mismatch
            return query

        if isinstance(path, (list, tuple)):
            return self._upload_bare(list(path), params("sequence"), on_bytes)
        if Path(path).is_dir() and not is_bundle_folder(path):
            return self._upload_bare(path, params(Path(path).name), on_bytes)
        if Path(path).is_file() and Path(path).suffix.lower() != ".zip":
            return self._upload_bare([path], params("sequence"), on_bytes)
        path = Path(path)
        with tempfile.TemporaryDirectory() as tmp:
            if path.is_dir():
                path = zip_bundle(path, Path(tmp) / "bundle.zip")
            size = path.stat().st_size
            response = self._send(
                "POST",
                self._v1("/sequences"),
                params=params(path.stem),
                content=_file_chunks(path, on_bytes),
                headers={"Content-Type": "application/zip", "Content-Length": str(size)},
                timeout=self.timeouts.for_upload(size),
            )
        return SequencePublic.model_validate(response.json())

    def _upload_bare(
        self,
        paths: Path | str | list[Path | str],
        params: dict[str, str],
        on_bytes: Callable[[int], None] | None,
    ) -> SequencePublic:
        fields = bare_files(paths if isinstance(paths, (list, tuple)) else Path(paths))
        if not fields:
            raise TroupeError(f"{paths}: no files to upload")
        files = [
            (field, (path.name, _LazyFile(path, on_bytes), "application/octet-stream"))
            for field, path in fields.items()
        ]
        size = sum(f[1][1].size for f in files)
        response = self._send(
            "POST",
            self._v1("/sequences"),
            params=params,
            files=files,
            timeout=self.timeouts.for_upload(size),
        )
        return SequencePublic.model_validate(response.json())

    def upload_template(self, path: Path | str, *, name: str | None = None) -> TemplatePublic:
        """POST a rigged .glb."""
        path = Path(path)
        size = path.stat().st_size
        response = self._send(
            "POST",
            self._v1("/templates"),
            params={"name": name or path.stem},
            content=_file_chunks(path, None),
            headers={"Content-Type": "model/gltf-binary", "Content-Length": str(size)},
            timeout=self.timeouts.for_upload(size),
        )
        return TemplatePublic.model_validate(response.json())

    # ------------------------------------------------------------------ listing
    def calibrations(self) -> CalibrationsPublic:
        return CalibrationsPublic.model_validate(
            self._send("GET", self._v1("/calibrations")).json()
        )

    def sequences(self) -> SequencesPublic:
        return SequencesPublic.model_validate(self._send("GET", self._v1("/sequences")).json())

    def templates(self) -> TemplatesPublic:
        return TemplatesPublic.model_validate(self._send("GET", self._v1("/templates")).json())

    def sequence(self, sequence_id: str) -> SequencePublic:
        return SequencePublic.model_validate(
            self._send("GET", self._v1(f"/sequences/{sequence_id}")).json()
        )

    def delete_sequence(self, sequence_id: str) -> None:
        self._send("DELETE", self._v1(f"/sequences/{sequence_id}"))

    # ------------------------------------------------------------------ jobs
    def submit(
        self,
        sequence_id: str,
        *,
        calibration_id: str | None = None,
        persons: list[str] | str | int | None = None,
        options: dict[str, Any] | None = None,
    ) -> JobPublic:
        """POST /v1/jobs. persons: template ids / "auto" per person, "auto" (found and
        counted) or a count N (N persons); None: the bundle's templates."""
        body = JobCreate(
            sequence_id=sequence_id,
            calibration_id=calibration_id,
            persons=persons or [],
            options=options or {},
        )
        response = self._send("POST", self._v1("/jobs"), json=body.model_dump(mode="json"))
        return JobPublic.model_validate(response.json())

    def job(self, job_id: str) -> JobPublic:
        return JobPublic.model_validate(self._send("GET", self._v1(f"/jobs/{job_id}")).json())

    def jobs(self, state: JobState | None = None) -> JobsPublic:
        params = {"state": state.value} if state is not None else None
        return JobsPublic.model_validate(self._send("GET", self._v1("/jobs"), params=params).json())

    def cancel(self, job_id: str) -> JobPublic:
        return JobPublic.model_validate(
            self._send("POST", self._v1(f"/jobs/{job_id}/cancel")).json()
        )

    def delete_job(self, job_id: str) -> None:
        self._send("DELETE", self._v1(f"/jobs/{job_id}"))

    def wait(
        self,
        job_id: str,
        *,
        timeout_s: float | None = None,
        poll_s: float = POLL_INTERVAL_S,
        on_update: Callable[[JobPublic], None] | None = None,
    ) -> JobPublic:
        """Poll until the job is finished; ``on_update`` gets each answer. Raises
        TimeoutError after ``timeout_s`` seconds (None: wait for ever)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            job = self.job(job_id)
            if on_update is not None:
                on_update(job)
            if job.state.finished:
                return job
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"job {job_id} still {job.state.value} after {timeout_s} s")
            time.sleep(poll_s)

    # ------------------------------------------------------------------ results
    def results(self, job_id: str) -> ResultsPublic:
        return ResultsPublic.model_validate(
            self._send("GET", self._v1(f"/jobs/{job_id}/results")).json()
        )

    def download(self, job_id: str, name: str, dest: Path | str) -> Path:
        """Stream result ``name`` to ``dest`` (a file path, or a folder to put it in under
        its relative name). Written to a temporary name first, so a broken download leaves
        no partial file."""
        dest = Path(dest)
        target = dest / name if dest.is_dir() else dest
        if dest.is_dir() and not target.resolve().is_relative_to(dest.resolve()):
            raise TroupeError(f"result name {name!r} leaves the folder {dest}")
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(f".{target.name}.part")
        path = self._v1(f"/jobs/{job_id}/results/{name}")
        try:
            with self._http.stream("GET", path) as response:
                if response.is_error:
                    response.read()
                    raise error_for(response)
                with open(tmp, "wb") as out:
                    for chunk in response.iter_bytes(DOWNLOAD_CHUNK_BYTES):
                        out.write(chunk)
        except httpx.TransportError as exc:
            tmp.unlink(missing_ok=True)
            raise TransportError(f"GET {self.base_url}{path}: {exc}", exc.request) from exc
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        os.replace(tmp, target)
        return target

    def download_all(self, job_id: str, dest: Path | str) -> list[Path]:
        """Every result file of the job into the folder ``dest`` (relative names kept)."""
        dest = Path(dest)
        dest.mkdir(parents=True, exist_ok=True)
        return [self.download(job_id, f.name, dest) for f in self.results(job_id).data]
