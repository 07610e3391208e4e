"""Unpacking uploaded zips safely: no path escapes, no symlinks, bytes counted and capped.

Python's ``zipfile.extractall`` sanitises names but follows no size limit and trusts the
sizes written in the archive, so unpacking is done entry by entry here:

1. every name is checked before anything is written: absolute paths, drive letters,
   backslashes, ``..`` components, NUL bytes (zip slip) and symlink entries (Unix mode
   S_IFLNK in ``external_attr``) are refused, all of them listed (400);
2. the number of entries, the declared total size and each entry's compression ratio are
   checked against the limits (413);
3. entries are copied in chunks with a running byte count that stops at the limit whatever
   the headers claim (zip bombs, 413); CRC errors and encrypted entries are refused (400).

Errors are :class:`ArchiveError` with the HTTP status, the fixed detail string and problems.
"""

from __future__ import annotations

import shutil
import stat
import zipfile
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from api.errors import ARCHIVE_TOO_LARGE, BAD_ARCHIVE, UNSAFE_ARCHIVE

CHUNK_BYTES = 1024 * 1024
"""Bytes copied per read while unpacking."""

RATIO_MIN_BYTES = 1024 * 1024
"""Entries smaller than this (uncompressed, bytes) are not ratio-checked."""

IGNORED_TOP_FOLDERS = ("__MACOSX",)
"""Top-level folders some zip tools add; skipped."""

MAX_PROBLEMS = 20
"""Most problems listed in one answer."""


class ArchiveError(Exception):
    """An archive refused; ``status`` is the HTTP status (400 or 413)."""

    def __init__(self, status: int, detail: str, problems: list[str] | None = None) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail
        self.problems = list(problems or [])[:MAX_PROBLEMS]


@dataclass(frozen=True)
class ZipLimits:
    """max_bytes: total unpacked bytes; max_entries: entries; max_ratio: uncompressed /
    compressed size of one entry of RATIO_MIN_BYTES or more."""

    max_bytes: int
    max_entries: int
    max_ratio: float


@dataclass
class Unpacked:
    """What was written: bytes and files."""

    bytes: int = 0
    files: list[str] = field(default_factory=list)


def path_problem(name: str) -> str | None:
    """Why the relative POSIX path ``name`` (an archive entry, an uploaded file's field name)
    could escape its folder, or None: NUL bytes, backslashes, absolute paths, drive letters,
    ``..`` components."""
    if "\x00" in name:
        return f"{name!r}: NUL byte in the name"
    if "\\" in name:
        return f"{name}: backslash in the name"
    if name.startswith("/") or (len(name) > 1 and name[1] == ":"):
        return f"{name}: absolute path"
    if ".." in PurePosixPath(name).parts:
        return f"{name}: path leaves the archive folder ('..')"
    return None


def _name_problem(info: zipfile.ZipInfo) -> str | None:
    problem = path_problem(info.filename)
    if problem is not None:
        return problem
    name = info.filename
    mode = info.external_attr >> 16
    if stat.S_ISLNK(mode):
        return f"{name}: symbolic link"
    if mode and not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)) and stat.S_IFMT(mode):
        return f"{name}: not a regular file or folder"
    return None


def _skipped(info: zipfile.ZipInfo) -> bool:
    return PurePosixPath(info.filename).parts[:1] in tuple((f,) for f in IGNORED_TOP_FOLDERS)


def check_entries(zf: zipfile.ZipFile, limits: ZipLimits) -> list[zipfile.ZipInfo]:
    """Steps 1 and 2 of the module docstring; returns the entries to unpack."""
    infos = zf.infolist()
    if len(infos) > limits.max_entries:
        raise ArchiveError(
            413, ARCHIVE_TOO_LARGE, [f"{len(infos)} entries; the limit is {limits.max_entries}"]
        )
    problems = [p for p in (_name_problem(i) for i in infos) if p]
    if problems:
        raise ArchiveError(400, UNSAFE_ARCHIVE, problems)
    kept = [i for i in infos if not _skipped(i)]
    declared = sum(i.file_size for i in kept)
    if declared > limits.max_bytes:
        raise ArchiveError(
            413,
            ARCHIVE_TOO_LARGE,
            [f"unpacks to {declared} bytes; the limit is {limits.max_bytes}"],
        )
    for info in kept:
        if info.file_size >= RATIO_MIN_BYTES:
            ratio = info.file_size / max(1, info.compress_size)
            if ratio > limits.max_ratio:
                raise ArchiveError(
                    413,
                    ARCHIVE_TOO_LARGE,
                    [
                        f"{info.filename}: compression ratio {ratio:.0f} exceeds {limits.max_ratio:g}"
                    ],
                )
    return kept


def safe_extract(archive: Path, dest: Path, limits: ZipLimits) -> Unpacked:
    """Unpack ``archive`` into ``dest`` (created, must be empty) under ``limits``.

    Raises ArchiveError (400: not a zip, unsafe names, symlinks, corrupt data, encrypted;
    413: too many entries or bytes, bomb-like ratio). On error ``dest`` is removed.
    """
    dest.mkdir(parents=True, exist_ok=False)
    root = dest.resolve()
    done = Unpacked()
    try:
        try:
            zf = zipfile.ZipFile(archive)
        except (zipfile.BadZipFile, OSError) as exc:
            raise ArchiveError(400, BAD_ARCHIVE, [str(exc)]) from None
        with zf:
            for info in check_entries(zf, limits):
                target = (root / info.filename).resolve()
                if not target.is_relative_to(root):  # belt and braces after _name_problem
                    raise ArchiveError(400, UNSAFE_ARCHIVE, [f"{info.filename}: escapes"])
                if info.is_dir():
                    target.mkdir(parents=True, exist_ok=True)
                    continue
                target.parent.mkdir(parents=True, exist_ok=True)
                _copy_entry(zf, info, target, limits, done)
                done.files.append(info.filename)
    except BaseException:
        shutil.rmtree(dest, ignore_errors=True)
        raise
    return done


def _copy_entry(
    zf: zipfile.ZipFile, info: zipfile.ZipInfo, target: Path, limits: ZipLimits, done: Unpacked
) -> None:
    try:
        with zf.open(info) as src, open(target, "xb") as out:
            while chunk := src.read(CHUNK_BYTES):
                done.bytes += len(chunk)
                if done.bytes > limits.max_bytes:
                    raise ArchiveError(
                        413,
                        ARCHIVE_TOO_LARGE,
                        [f"more than {limits.max_bytes} bytes when unpacked (at {info.filename})"],
                    )
                out.write(chunk)
    except zipfile.BadZipFile as exc:
        raise ArchiveError(400, BAD_ARCHIVE, [f"{info.filename}: {exc}"]) from None
    except RuntimeError as exc:  # encrypted entry without a password
        raise ArchiveError(400, BAD_ARCHIVE, [f"{info.filename}: {exc}"]) from None
    except FileExistsError:
        raise ArchiveError(
            400, UNSAFE_ARCHIVE, [f"{info.filename}: twice in the archive"]
        ) from None
    except (zipfile.LargeZipFile, NotImplementedError, EOFError, ValueError) as exc:
        raise ArchiveError(400, BAD_ARCHIVE, [f"{info.filename}: {exc}"]) from None


def bundle_root(folder: Path) -> Path:
    """The bundle inside an unpacked archive: ``folder`` itself, or its single top-level
    folder when the zip wrapped the bundle in one (``mybundle/cameras/...``)."""
    if (folder / "cameras").exists() or (folder / "calibration.json").exists():
        return folder
    children = [
        c
        for c in folder.iterdir()
        if not c.name.startswith(".") and c.name not in IGNORED_TOP_FOLDERS
    ]
    if len(children) == 1 and children[0].is_dir():
        return children[0]
    return folder
