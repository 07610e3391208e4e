"""Checking what arrived: bundles (``worker.vision.bundle.load_bundle``), calibrations
(``worker.vision.calibration.read_calibration``) and templates (``load_template``), turned into the
4xx answers that list every problem."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, UnidentifiedImageError

from api.errors import INVALID_BUNDLE, INVALID_CALIBRATION, INVALID_TEMPLATE, UNSUPPORTED_FORMAT
from api.sequences import SIZE_MISMATCH_PARAMETER
from server.errors import ApiProblem
from worker.vision.bundle import (
    IMAGE_SUFFIXES,
    MAX_CROP_PX,
    VIDEO_SUFFIXES,
    Bundle,
    BundleError,
    load_bundle,
)
from worker.vision.calibration import Calibration, CalibrationError, read_calibration
from worker.vision.cameras import Camera

PROVISIONAL_FOCAL_PX = 1000.0
"""Focal length of the stand-in cameras used to check a bundle uploaded without a
calibration, pixels (only the image sizes of these cameras matter)."""

UNKNOWN_SIZE = (1, 1)
"""Stand-in image size of a camera whose first frame cannot be read (the bundle check then
reports the unreadable file)."""


def _first_frame_size(entry: Path) -> tuple[int, int]:
    """(width, height) of a camera's first frame without decoding it; UNKNOWN_SIZE if unknown."""
    if entry.is_dir():
        images = sorted(
            p for p in entry.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
        )
        if not images:
            return UNKNOWN_SIZE
        try:
            with Image.open(images[0]) as im:
                return im.size
        except (OSError, UnidentifiedImageError):
            return UNKNOWN_SIZE
    capture = cv2.VideoCapture(str(entry))
    try:
        size = (
            int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)),
            int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)),
        )
    finally:
        capture.release()
    return size if min(size) > 0 else UNKNOWN_SIZE


def provisional_calibration(root: Path) -> Calibration | None:
    """Stand-in cameras named after ``cameras/*``, sized like each camera's first frame, so
    that a bundle without a calibration is still checked (same frames everywhere, images
    decode, one size per camera). None when there is no ``cameras/`` folder."""
    folder = root / "cameras"
    if not folder.is_dir():
        return None
    cameras: list[Camera] = []
    for entry in sorted(folder.iterdir()):
        if entry.name.startswith("."):
            continue
        if not (entry.is_dir() or entry.suffix.lower() in VIDEO_SUFFIXES):
            continue
        name = entry.name if entry.is_dir() else entry.stem
        if any(c.name == name for c in cameras):
            continue
        w, h = _first_frame_size(entry)
        K = np.array(
            [
                [PROVISIONAL_FOCAL_PX, 0, (w - 1) / 2],
                [0, PROVISIONAL_FOCAL_PX, (h - 1) / 2],
                [0, 0, 1],
            ]
        )
        cameras.append(Camera(name, w, h, K, np.zeros(5), np.eye(3), np.array([0.0, 0.0, 5.0])))
    return Calibration(tuple(cameras)) if cameras else None


CROP_HINT = (
    f"frames at most {MAX_CROP_PX} px wider or taller than calibrated are accepted, cropped "
    f"to the calibrated size (right and bottom edges), when the sequence is uploaded with "
    f"the query parameter {SIZE_MISMATCH_PARAMETER}=crop "
    f"(POST /v1/sequences?{SIZE_MISMATCH_PARAMETER}=crop, troupe upload --size-mismatch crop)"
)
"""Last problem of a refused bundle whose frames the crop option would take."""


def validate_bundle(
    root: Path,
    calibration: Calibration | None,
    check_images: str,
    *,
    detail: str = INVALID_BUNDLE,
    size_mismatch: str = "error",
) -> Bundle:
    """load_bundle with ``calibration`` (else the bundle's own, else stand-in cameras) and
    ``size_mismatch`` (``api.sequences.SizeMismatch``); ApiProblem 422 listing every problem,
    plus CROP_HINT when ``size_mismatch="crop"`` would accept the frames."""
    if calibration is None and not (root / "calibration.json").is_file():
        calibration = provisional_calibration(root)
    try:
        return load_bundle(
            root, calibration, check_images=check_images, size_mismatch=size_mismatch
        )
    except BundleError as exc:
        hint = [f"hint: {CROP_HINT}"] if exc.croppable else []
        raise ApiProblem(422, detail, exc.problems + hint) from None


def _calibration_message(exc: CalibrationError) -> str:
    """The reader's message without server paths (only the uploaded file's name)."""
    where = f"{Path(exc.path).name}: " if exc.path else ""
    return where + str(CalibrationError(exc.detail, exc.camera, exc.field))


CALIBRATION_SUFFIXES = (".json", ".toml", ".yml", ".yaml", ".qca.txt", ".zip")
"""File names accepted by POST /v1/calibrations (a zip holds EasyMocap intri + extri)."""


def check_calibration_name(filename: str) -> None:
    """415 unless ``filename`` ends in one of CALIBRATION_SUFFIXES."""
    if not filename.lower().endswith(CALIBRATION_SUFFIXES):
        raise ApiProblem(
            415,
            UNSUPPORTED_FORMAT,
            [f"{filename}: expected one of {', '.join(CALIBRATION_SUFFIXES)}"],
        )


def shown_name(path: Path, root: Path) -> str:
    """How a message names ``path`` of an upload received at ``root`` (a file: its upload
    name; a folder: the path inside it), never the server's staging path."""
    if path == root or not root.is_dir():
        return root.name
    try:
        return path.relative_to(root).as_posix()
    except ValueError:
        return path.name


def without_server_paths(text: str, path: Path, shown: str) -> str:
    """``text`` with the server path ``path`` (as given and resolved) written as ``shown``,
    and the folder holding it left out, so messages name only the uploaded file."""
    for variant in {str(path.resolve()), str(path)}:
        text = text.replace(variant, shown)
    for folder in {str(path.resolve().parent), str(path.parent)}:
        text = text.replace(folder + "/", "").replace(folder, "")
    return text


_OPENCV_WHERE = re.compile(r"'(?P<file>[^']*)\((?P<line>\d+)\): (?P<msg>[^']*)'")
"""Where OpenCV's FileStorage parser says it failed: ``'<file>(<line>): <message>'``."""


def _opencv_problem(exc: BaseException, root: Path) -> str:
    """One problem line for an OpenCV FileStorage failure under the upload ``root``: the
    file (as uploaded), the line and the parser's message. cv2 raises ``SystemError`` with
    the ``cv2.error`` as its cause."""
    error = exc if isinstance(exc, cv2.error) else (exc.__cause__ or exc.__context__ or exc)
    text = " ".join(str(error).split())
    match = _OPENCV_WHERE.search(text)
    if match is None:
        return f"{root.name}: not readable as OpenCV FileStorage YAML"
    name = shown_name(Path(match["file"]), root)
    return (
        f"{name}: not readable as OpenCV FileStorage YAML: line {match['line']}: "
        f"{match['msg'].strip()}"
    )


def read_uploaded_calibration(path: Path) -> Calibration:
    """read_calibration on an uploaded file or unpacked folder; ApiProblem 422 otherwise
    (also for files OpenCV's FileStorage cannot parse), naming the uploaded file."""
    try:
        return read_calibration(path)
    except CalibrationError as exc:
        raise ApiProblem(422, INVALID_CALIBRATION, [_calibration_message(exc)]) from None
    except (SystemError, cv2.error) as exc:
        raise ApiProblem(422, INVALID_CALIBRATION, [_opencv_problem(exc, path)]) from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        text = without_server_paths(str(exc), path, path.name)
        raise ApiProblem(422, INVALID_CALIBRATION, [f"{path.name}: {text}"]) from None


def template_problem(path: Path, shown: str) -> str | None:
    """Why the template at ``path`` does not load as a body template (one line naming it
    ``shown``), or None when it loads."""
    from worker.vision.body.gltf_template import load_template

    try:
        load_template(path)
    except Exception as exc:  # noqa: BLE001 - any failure of a parser on user bytes is a 422
        text = without_server_paths(str(exc), path, shown).removeprefix(f"{shown}: ")
        return f"{shown}: {type(exc).__name__}: {text}"
    return None


def read_uploaded_template(path: Path, name: str, shown: str) -> tuple[int, int]:
    """(joints, vertices) of a rigged glb; ApiProblem 422 naming ``shown`` (the uploaded
    file) when it does not load."""
    from worker.vision.body.gltf_template import load_template

    try:
        template = load_template(path, name)
    except Exception as exc:  # noqa: BLE001 - any failure of a parser on user bytes is a 422
        text = without_server_paths(str(exc), path, shown).removeprefix(f"{shown}: ")
        raise ApiProblem(422, INVALID_TEMPLATE, [f"{shown}: {type(exc).__name__}: {text}"]) from None
    return int(template.skeleton.n_joints), int(np.asarray(template.vertices).shape[0])


def check_bundle_templates(root: Path, templates: dict[str, Path]) -> None:
    """Every ``templates/<person>.glb`` of the bundle at ``root`` loads as a body template;
    ApiProblem 422 (INVALID_BUNDLE) naming each one that does not."""
    problems = [
        problem
        for person in sorted(templates)
        if (problem := template_problem(templates[person], shown_name(templates[person], root)))
    ]
    if problems:
        raise ApiProblem(422, INVALID_BUNDLE, problems)
