"""EasyMocap calibrations: ``intri.yml`` + ``extri.yml`` (OpenCV FileStorage YAML).

intri.yml: ``names`` (list of camera names), ``K_<n>`` (3x3 pixels), ``dist_<n>`` (1x5, or
``D_<n>`` 5x1 in some EasyMocap versions), optionally ``H_<n>``, ``W_<n>`` (image size,
pixels). extri.yml: ``names``, ``R_<n>`` (3x1 Rodrigues, world-to-camera), ``Rot_<n>``
(3x3), ``T_<n>`` (3x1, metres); ``x_cam = R X + T`` as in OpenCV.

Only cameras named in both files are used; the others are reported in
``Calibration.skipped``. Older files carry no image size: it is taken, in this order, from
the ``image_sizes`` argument, ``H_/W_`` in the file, images or videos next to the files
(``images/<n>/*``, ``<n>.jpg|png``, ``videos/<n>.mp4``), or else estimated from the
principal points, with a note in ``Calibration.warnings``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from worker.vision.calibration.model import Calibration
from worker.vision.calibration.validate import CalibrationError, validate_camera
from worker.vision.cameras import matrix_to_rodrigues, rodrigues_to_matrix

INTRI_FILENAME = "intri.yml"
EXTRI_FILENAME = "extri.yml"

ROT_AGREEMENT_TOLERANCE = 1e-4
"""Max abs entry difference (dimensionless) accepted between ``Rot_<n>`` and
Rodrigues(``R_<n>``) when a file has both (6-decimal files differ by ~1e-6)."""

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv")

COMMON_RESOLUTIONS = (
    (640, 480),
    (800, 600),
    (1024, 768),
    (1280, 720),
    (1280, 1024),
    (1600, 1200),
    (1920, 1080),
    (1920, 1200),
    (2048, 1536),
    (2560, 1440),
    (3840, 2160),
    (4096, 2160),
)
"""Video resolutions (width, height), pixels, that an image size estimated from principal
points snaps to (portrait versions too)."""

SNAP_TOLERANCE = 0.15
"""Max relative difference per axis between the principal-point estimate (2c + 1) and a
common resolution for the estimate to snap to it."""


def _paths(path: str | Path) -> tuple[Path, Path]:
    path = Path(path)
    if path.is_dir():
        return path / INTRI_FILENAME, path / EXTRI_FILENAME
    name = path.name
    if "intri" in name:
        return path, path.with_name(name.replace("intri", "extri", 1))
    if "extri" in name:
        return path.with_name(name.replace("extri", "intri", 1)), path
    raise CalibrationError(
        "not an EasyMocap calibration: expected a folder holding intri.yml and extri.yml, "
        "or one of those files",
        path=str(path),
    )


def _open(path: Path) -> cv2.FileStorage:
    if not path.is_file():
        raise CalibrationError("file not found", path=str(path))
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        raise CalibrationError(
            f"not readable as OpenCV FileStorage YAML: {exc}", path=str(path)
        ) from exc
    if not fs.isOpened():
        raise CalibrationError("not readable as OpenCV FileStorage YAML", path=str(path))
    return fs


def _names(fs: cv2.FileStorage, path: Path) -> list[str]:
    node = fs.getNode("names")
    if node.empty() or not node.isSeq():
        raise CalibrationError("missing list of camera names", None, "names", str(path))
    names = []
    for i in range(node.size()):
        item = node.at(i)
        names.append(item.string() if item.isString() else str(int(item.real())))
    return names


def _mat(fs: cv2.FileStorage, key: str) -> np.ndarray | None:
    node = fs.getNode(key)
    if node.empty():
        return None
    mat = node.mat()
    return None if mat is None else np.asarray(mat, dtype=np.float64)


def _real(fs: cv2.FileStorage, key: str) -> float | None:
    node = fs.getNode(key)
    if node.empty() or not (node.isInt() or node.isReal()):
        return None
    return float(node.real())


def _size_from_media(folder: Path, name: str) -> tuple[int, int] | None:
    """(width, height) pixels of an image or video of camera ``name`` next to the files."""
    candidates: list[Path] = []
    sub = folder / "images" / name
    if sub.is_dir():
        candidates += sorted(p for p in sub.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS)
    candidates += [folder / f"{name}{ext}" for ext in IMAGE_EXTENSIONS]
    for path in candidates:
        if path.is_file():
            try:
                with Image.open(path) as img:
                    return img.size
            except OSError:
                continue
    for ext in VIDEO_EXTENSIONS:
        path = folder / "videos" / f"{name}{ext}"
        if path.is_file():
            cap = cv2.VideoCapture(str(path))
            try:
                w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
                h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
            finally:
                cap.release()
            if w > 0 and h > 0:
                return (w, h)
    return None


def estimate_image_size(principal_points: np.ndarray) -> tuple[int, int]:
    """Guess one image size for a rig from its principal points.

    principal_points: (C, 2) float64, pixels (cx, cy). With pixel centres at integers a
    centred principal point is c = (size - 1) / 2, so the estimate is 2 median(c) + 1,
    snapped to a common video resolution when within SNAP_TOLERANCE on both axes.
    Returns (width, height), pixels.
    """
    w_est, h_est = 2.0 * np.median(principal_points, axis=0) + 1.0
    best, best_cost = None, np.inf
    for w, h in COMMON_RESOLUTIONS + tuple((h, w) for w, h in COMMON_RESOLUTIONS):
        dw, dh = abs(w_est / w - 1.0), abs(h_est / h - 1.0)
        cost = abs(np.log(w_est / w)) + abs(np.log(h_est / h))
        if dw <= SNAP_TOLERANCE and dh <= SNAP_TOLERANCE and cost < best_cost:
            best, best_cost = (w, h), cost
    if best is not None:
        return best
    return (max(1, int(round(w_est))), max(1, int(round(h_est))))


def read_easymocap(
    path: str | Path, image_sizes: dict[str, tuple[int, int]] | None = None
) -> Calibration:
    """Read an EasyMocap calibration.

    path: folder holding intri.yml and extri.yml, or either file.
    image_sizes: optional {camera name: (width, height)} pixels, overriding everything else.
    Returns the Calibration of the cameras present in both files, with the others in
    ``skipped`` and any image-size estimate explained in ``warnings``.
    """
    intri_path, extri_path = _paths(path)
    intri = _open(intri_path)
    extri = _open(extri_path)
    try:
        intri_names = _names(intri, intri_path)
        extri_names = _names(extri, extri_path)
        both = [n for n in intri_names if n in set(extri_names)]
        skipped = [n for n in intri_names if n not in both] + [
            n for n in extri_names if n not in both
        ]
        if not both:
            raise CalibrationError(
                f"no camera is named in both {intri_path.name} ({intri_names}) and "
                f"{extri_path.name} ({extri_names})",
                None,
                "names",
                str(intri_path),
            )
        raw = {}
        for n in both:
            K = _mat(intri, f"K_{n}")
            if K is None:
                raise CalibrationError("missing", n, f"K_{n}", str(intri_path))
            dist = _mat(intri, f"dist_{n}")
            if dist is None:
                dist = _mat(intri, f"D_{n}")
            if dist is None:
                raise CalibrationError("missing", n, f"dist_{n}", str(intri_path))
            R = _rotation(extri, n, extri_path)
            T = _mat(extri, f"T_{n}")
            if T is None:
                raise CalibrationError("missing", n, f"T_{n}", str(extri_path))
            size = (_real(intri, f"W_{n}"), _real(intri, f"H_{n}"))
            raw[n] = (K, dist, R, T, size)
    finally:
        intri.release()
        extri.release()

    sizes, warnings = _resolve_sizes(raw, image_sizes, intri_path.parent)
    cameras = []
    for n, (K, dist, R, T, _) in raw.items():
        try:
            cameras.append(validate_camera(n, sizes[n][0], sizes[n][1], K, dist, R, T))
        except CalibrationError as exc:
            file = extri_path if exc.field in ("R", "t") else intri_path
            raise exc.with_path(file) from None
    return Calibration(tuple(cameras), skipped=tuple(skipped), warnings=tuple(warnings))


def _rotation(extri: cv2.FileStorage, n: str, path: Path) -> np.ndarray:
    """World-to-camera (3, 3) rotation of camera ``n``: Rodrigues(R_n), checked against Rot_n
    when both are present (EasyMocap itself reads R_n)."""
    rvec = _mat(extri, f"R_{n}")
    rot = _mat(extri, f"Rot_{n}")
    if rvec is None and rot is None:
        raise CalibrationError("missing (neither R_ nor Rot_ given)", n, f"R_{n}", str(path))
    if rvec is None:
        return rot  # type: ignore[return-value]
    if rvec.size != 3 or not np.all(np.isfinite(rvec)):
        raise CalibrationError(
            f"expected a finite 3x1 Rodrigues vector, got shape {rvec.shape}",
            n,
            f"R_{n}",
            str(path),
        )
    R = rodrigues_to_matrix(rvec.reshape(3))
    if rot is not None:
        if rot.shape != (3, 3):
            raise CalibrationError(
                f"expected shape (3, 3), got {rot.shape}", n, f"Rot_{n}", str(path)
            )
        diff = float(np.max(np.abs(rot - R)))
        if not diff <= ROT_AGREEMENT_TOLERANCE:
            raise CalibrationError(
                f"disagrees with Rodrigues(R_{n}) by {diff:.3g} > {ROT_AGREEMENT_TOLERANCE:g}",
                n,
                f"Rot_{n}",
                str(path),
            )
    return R


def _resolve_sizes(
    raw: dict,
    image_sizes: dict[str, tuple[int, int]] | None,
    folder: Path,
) -> tuple[dict[str, tuple[float, float]], list[str]]:
    sizes: dict[str, tuple[float, float]] = {}
    warnings: list[str] = []
    missing = []
    for n, (_, _, _, _, file_size) in raw.items():
        if image_sizes is not None and n in image_sizes:
            sizes[n] = tuple(image_sizes[n])  # type: ignore[assignment]
        elif file_size[0] is not None and file_size[1] is not None:
            sizes[n] = file_size
        else:
            media = _size_from_media(folder, n)
            if media is not None:
                sizes[n] = media
                warnings.append(f"camera {n!r}: image size {media[0]}x{media[1]} read from media")
            else:
                missing.append(n)
    if missing:
        pp = np.array([[raw[n][0][0, 2], raw[n][0][1, 2]] for n in raw], dtype=np.float64)
        w, h = estimate_image_size(pp)
        for n in missing:
            sizes[n] = (w, h)
        warnings.append(
            f"image size not in the file for cameras {missing}: estimated {w}x{h} from the "
            f"principal points (2 median(cx, cy) + 1 = {2 * np.median(pp[:, 0]) + 1:.0f}x"
            f"{2 * np.median(pp[:, 1]) + 1:.0f}); pass image_sizes to set it"
        )
    return sizes, warnings


def write_easymocap(cal: Calibration, folder: str | Path) -> tuple[Path, Path]:
    """Write ``cal`` as ``folder/intri.yml`` and ``folder/extri.yml`` (with ``H_/W_`` image
    sizes, full double precision). Returns (intri path, extri path)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    intri_path, extri_path = folder / INTRI_FILENAME, folder / EXTRI_FILENAME
    intri = cv2.FileStorage(str(intri_path), cv2.FILE_STORAGE_WRITE)
    extri = cv2.FileStorage(str(extri_path), cv2.FILE_STORAGE_WRITE)
    try:
        for fs in (intri, extri):
            fs.startWriteStruct("names", cv2.FileNode_SEQ)
            for n in cal.names:
                fs.write("", n)
            fs.endWriteStruct()
        for c in cal.cameras:
            intri.write(f"K_{c.name}", np.array(c.K))
            intri.write(f"dist_{c.name}", np.array(c.dist).reshape(1, 5))
            intri.write(f"H_{c.name}", int(c.height))
            intri.write(f"W_{c.name}", int(c.width))
            extri.write(f"R_{c.name}", matrix_to_rodrigues(c.R).reshape(3, 1))
            extri.write(f"Rot_{c.name}", np.array(c.R))
            extri.write(f"T_{c.name}", np.array(c.t).reshape(3, 1))
    finally:
        intri.release()
        extri.release()
    return intri_path, extri_path
