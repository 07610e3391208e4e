"""Unpacking a ``multipart/form-data`` body of bare files (no zip) into a bundle folder.

``POST /v1/sequences`` takes, beside a zip, the bundle's files one by one as the parts of a
multipart body. The naming rule: **each part's field name is the file's path**; the part's
``filename`` is ignored (browsers and curl cut it to the base name). Accepted field names:

==================================  ===========================================
field name                          stored as
==================================  ===========================================
``<cam>.mp4`` (.avi .mov .mkv)      ``cameras/<cam>.mp4``: one video per camera
``<cam>/<frame>.png`` (.jpg .jpeg)  ``cameras/<cam>/<frame>.png``: one image per frame
``calibration.json``,               as named
``initial_poses.json``
``cameras/...``, ``backgrounds/``   as named: the bundle layout (``worker.vision.bundle``)
``<cam>.png``, ``masks/<cam>/``
``<frame>.png``, ``templates/``
``<person>.glb``
==================================  ===========================================

e.g. ``curl -F cam0.mp4=@front.mp4 -F cam1.mp4=@side.mp4 -F calibration.json=@cal.json``.

The body has been received whole into a file first (``server.uploads.receive_body``: the
same byte counter and size limit as a zip); it is parsed here with python-multipart's
streaming parser, each part copied to its place as it is read. Errors are
:class:`server.zip_safety.ArchiveError` like those of a zip: unsafe names (``..``, absolute
paths, backslashes) or names outside the rule, all listed (400); a malformed body or one that
ends inside a part (400, naming the part); more files or bytes than the zip limits allow (413).
The folder is then validated as any bundle (``server.validation.validate_bundle``).
"""

from __future__ import annotations

import shutil
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING, BinaryIO

from python_multipart.exceptions import MultipartParseError
from python_multipart.multipart import MultipartParser, parse_options_header

from api.errors import ARCHIVE_TOO_LARGE, BAD_FILE_NAMES, BAD_MULTIPART, EMPTY_UPLOAD
from server.zip_safety import MAX_PROBLEMS, ArchiveError, Unpacked, ZipLimits, path_problem
from worker.vision.bundle import (
    CALIBRATION_FILE,
    IMAGE_SUFFIXES,
    INITIAL_POSES_FILE,
    TEMPLATE_SUFFIXES,
    VIDEO_SUFFIXES,
)

if TYPE_CHECKING:
    from python_multipart.multipart import MultipartCallbacks

MULTIPART = "multipart/form-data"

READ_CHUNK_BYTES = 1024 * 1024
"""Bytes of the received body fed to the parser at a time."""

TOP_FILES = (CALIBRATION_FILE, INITIAL_POSES_FILE)
"""Bundle files accepted at the top level by name."""

LAYOUT_FOLDERS = ("cameras", "backgrounds", "masks", "templates", "ground_truth")
"""Top-level folders of the bundle layout (not camera names in ``<cam>/<frame>.png``)."""

NAMING_RULE = (
    "expected <cam>.mp4, <cam>/<frame>.png or .jpg, calibration.json, or a bundle path "
    "(cameras/, backgrounds/<cam>.png, masks/<cam>/<frame>.png, templates/<person>.glb)"
)


def is_multipart(content_type: str | None) -> bool:
    """Whether a request's Content-Type announces a multipart/form-data body."""
    return (content_type or "").split(";", 1)[0].strip().lower() == MULTIPART


def bundle_path(field: str) -> tuple[str | None, str | None]:
    """(bundle-relative path, None) for a part's field name, or (None, problem)."""
    unsafe = path_problem(field)
    if unsafe is not None:
        return None, unsafe
    parts = PurePosixPath(field).parts
    if not parts or any(p.startswith(".") for p in parts):
        return None, f"{field!r}: {NAMING_RULE}"
    suffix = PurePosixPath(field).suffix.lower()
    top = parts[0]
    if len(parts) == 1:
        if field in TOP_FILES:
            return field, None
        if suffix in VIDEO_SUFFIXES:
            return f"cameras/{field}", None
    elif len(parts) == 2:
        if top == "cameras" and suffix in VIDEO_SUFFIXES:
            return field, None
        if top == "backgrounds" and suffix in IMAGE_SUFFIXES:
            return field, None
        if top == "templates" and suffix in TEMPLATE_SUFFIXES:
            return field, None
        if top not in LAYOUT_FOLDERS and suffix in IMAGE_SUFFIXES:
            return f"cameras/{field}", None
    elif len(parts) == 3 and top in ("cameras", "masks") and suffix in IMAGE_SUFFIXES:
        return field, None
    return None, f"{field}: {NAMING_RULE}"


def _field_name(headers: dict[bytes, bytes]) -> str | None:
    disposition = headers.get(b"content-disposition")
    if disposition is None:
        return None
    kind, params = parse_options_header(disposition)
    if kind.lower() != b"form-data" or b"name" not in params:
        return None
    return params[b"name"].decode("utf-8", errors="replace")


class _Unpacker:
    """python-multipart callbacks that copy each part to its bundle path under ``dest``."""

    def __init__(self, dest: Path, limits: ZipLimits) -> None:
        self.dest = dest
        self.limits = limits
        self.done = Unpacked()
        self.problems: list[str] = []
        self.seen: set[str] = set()
        self.ended = False
        self.parts = 0
        self._headers: dict[bytes, bytes] = {}
        self._field = b""
        self._value = b""
        self.current: str | None = None  # field name of the part being read
        self._out: BinaryIO | None = None  # its open target file, None when the part is refused

    def callbacks(self) -> MultipartCallbacks:
        return {
            "on_part_begin": self.part_begin,
            "on_header_field": self.header_field,
            "on_header_value": self.header_value,
            "on_header_end": self.header_end,
            "on_headers_finished": self.headers_finished,
            "on_part_data": self.part_data,
            "on_part_end": self.part_end,
            "on_end": self.end,
        }

    def part_begin(self) -> None:
        self._headers, self._field, self._value = {}, b"", b""
        self.current, self._out = None, None
        self.parts += 1
        if self.parts > self.limits.max_entries:
            raise ArchiveError(
                413, ARCHIVE_TOO_LARGE, [f"more than {self.limits.max_entries} files"]
            )

    def header_field(self, data: bytes, start: int, end: int) -> None:
        self._field += data[start:end]

    def header_value(self, data: bytes, start: int, end: int) -> None:
        self._value += data[start:end]

    def header_end(self) -> None:
        self._headers[self._field.lower()] = self._value
        self._field, self._value = b"", b""

    def headers_finished(self) -> None:
        name = _field_name(self._headers)
        if name is None:
            self.problems.append(f"part {self.parts}: no Content-Disposition form-data name")
            return
        self.current = name
        rel, problem = bundle_path(name)
        if problem is not None:
            self.problems.append(problem)
            return
        assert rel is not None  # bundle_path gives a path or a problem
        if rel in self.seen:
            self.problems.append(f"{name}: twice in the upload (as {rel})")
            return
        self.seen.add(rel)
        target = self.dest / rel
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            self._out = open(target, "xb")  # noqa: SIM115 - closed in part_end / close
        except OSError:  # e.g. cam0.mp4 and cam0.mp4/000000.png
            self.problems.append(f"{name}: clashes with the path of another file ({rel})")
            return
        self.done.files.append(rel)

    def part_data(self, data: bytes, start: int, end: int) -> None:
        if self._out is None:
            return
        self.done.bytes += end - start
        if self.done.bytes > self.limits.max_bytes:
            raise ArchiveError(
                413,
                ARCHIVE_TOO_LARGE,
                [f"more than {self.limits.max_bytes} bytes of files (at {self.current})"],
            )
        self._out.write(data[start:end])

    def part_end(self) -> None:
        self.close()
        self.current = None

    def end(self) -> None:
        self.ended = True

    def close(self) -> None:
        if self._out is not None:
            self._out.close()
            self._out = None


def unpack_multipart(body: Path, content_type: str, dest: Path, limits: ZipLimits) -> Unpacked:
    """Copy the parts of the multipart body in file ``body`` into the bundle folder ``dest``
    (created, must not exist) by the naming rule of the module docstring.

    limits: ``max_entries`` caps the number of files, ``max_bytes`` their total size (bytes).
    Raises ArchiveError (400: no boundary, malformed or cut-off body, no files, bad names;
    413: too many files or bytes). On error ``dest`` is removed.
    """
    _, params = parse_options_header(content_type)
    boundary = params.get(b"boundary")
    if not boundary:
        raise ArchiveError(400, BAD_MULTIPART, ["Content-Type has no boundary parameter"])
    dest.mkdir(parents=True, exist_ok=False)
    unpacker = _Unpacker(dest, limits)
    try:
        try:
            parser = MultipartParser(boundary, unpacker.callbacks())
            with open(body, "rb") as handle:
                while chunk := handle.read(READ_CHUNK_BYTES):
                    parser.write(chunk)
            parser.finalize()
        except MultipartParseError as exc:
            raise ArchiveError(400, BAD_MULTIPART, [str(exc)]) from None
        finally:
            unpacker.close()
        if not unpacker.ended:
            where = f" inside part {unpacker.current}" if unpacker.current else ""
            raise ArchiveError(
                400, BAD_MULTIPART, [f"the body ends{where} before the closing boundary"]
            )
        if unpacker.problems:
            raise ArchiveError(400, BAD_FILE_NAMES, unpacker.problems[:MAX_PROBLEMS])
        if not unpacker.done.files:
            raise ArchiveError(400, EMPTY_UPLOAD, ["the multipart body holds no files"])
    except BaseException:
        shutil.rmtree(dest, ignore_errors=True)
        raise
    return unpacker.done
