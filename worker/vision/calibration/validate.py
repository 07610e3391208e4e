"""Validation of calibration data: every refusal names the camera and the field.

Readers of every format build cameras through :func:`validate_camera`, so that a bad file is
refused with a :class:`CalibrationError` such as
``camera 'cam3', field 'R': not orthonormal (max |R^T R - I| = 0.02 > 1e-4)``
instead of a shape error from deep inside numpy.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from worker.vision.cameras import DIST_COEFFS, Camera, CameraError

ORTHONORMAL_TOLERANCE = 1e-4
"""Max abs entry of ``R^T R - I`` (dimensionless) accepted for a rotation matrix. Files that
print rotations with 6 decimals (EasyMocap) are off by ~1e-6; accepted matrices are then
projected onto the nearest rotation (polar decomposition), so stored R is exact."""

K_LAST_ROW_TOLERANCE = 1e-9
"""Max abs deviation of K's last row from (0, 0, 1)."""

DIST_LENGTHS_ACCEPTED = (4, 5, 8)
"""Distortion lengths read: 4 (k1 k2 p1 p2, k3 = 0 added), 5 (k1 k2 p1 p2 k3), 8 (OpenCV
rational model) only when k4 = k5 = k6 = 0, so that it equals the 5-coefficient model."""


class CalibrationError(ValueError):
    """A calibration that cannot be used; the message names the camera and the field.

    camera: name of the offending camera, or None for file-level problems.
    field: name of the offending field (``K``, ``R``, ``t``, ``dist``, ``width``, ...), or None.
    path: the file being read, when known.
    """

    def __init__(
        self,
        detail: str,
        camera: str | None = None,
        field: str | None = None,
        path: str | None = None,
    ) -> None:
        self.detail = detail
        self.camera = camera
        self.field = field
        self.path = path
        parts = []
        if path is not None:
            parts.append(f"{path}:")
        if camera is not None:
            parts.append(f"camera {camera!r},")
        if field is not None:
            parts.append(f"field {field!r}:")
        parts.append(detail)
        super().__init__(" ".join(parts))

    def with_path(self, path: object) -> CalibrationError:
        """The same error, with the file path in its message."""
        return CalibrationError(self.detail, self.camera, self.field, str(path))


def _finite_array(value: object, camera: str, field: str, shape: tuple[int, ...]) -> np.ndarray:
    """Convert ``value`` to a finite float64 array of ``shape``; singleton axes are ignored,
    so a (3, 1) column is accepted for (3,)."""
    if value is None:
        raise CalibrationError("missing", camera, field)
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"not a numeric array ({exc})", camera, field) from None
    if arr.squeeze().shape != tuple(s for s in shape if s != 1):
        raise CalibrationError(f"expected shape {shape}, got {arr.shape}", camera, field)
    arr = arr.reshape(shape)
    if not np.all(np.isfinite(arr)):
        raise CalibrationError("contains NaN or inf", camera, field)
    return arr


def _positive_int(value: object, camera: str, field: str) -> int:
    if value is None:
        raise CalibrationError("image size missing", camera, field)
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise CalibrationError(f"not a number: {value!r}", camera, field) from None
    if not np.isfinite(number):
        raise CalibrationError(f"NaN or inf: {value!r}", camera, field)
    if number <= 0 or number != int(number):
        raise CalibrationError(f"must be a positive integer (pixels), got {value!r}", camera, field)
    return int(number)


def nearest_rotation(R: np.ndarray) -> np.ndarray:
    """Closest rotation to a near-orthonormal (3, 3) matrix (polar decomposition via SVD)."""
    u, _, vt = np.linalg.svd(R)
    return u @ vt


def normalize_dist(dist: object, camera: str) -> np.ndarray:
    """Distortion coefficients as OpenCV (k1, k2, p1, p2, k3), (5,) float64.

    Accepts 4 values (k3 = 0 added), 5 values, or 8 values of the rational model whose
    k4, k5, k6 are all zero. Refuses anything else with a message naming camera and field.
    """
    if dist is None:
        raise CalibrationError("missing", camera, "dist")
    try:
        arr = np.asarray(dist, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"not a numeric array ({exc})", camera, "dist") from None
    if not np.all(np.isfinite(arr)):
        raise CalibrationError("contains NaN or inf", camera, "dist")
    n = arr.shape[0]
    if n == 4:
        return np.concatenate([arr, [0.0]])
    if n == DIST_COEFFS:
        return arr
    if n == 8 and not np.any(arr[5:]):
        return arr[:5]
    if n == 8:
        raise CalibrationError(
            "8 coefficients with non-zero k4, k5, k6 (OpenCV rational model) are not supported; "
            "only (k1, k2, p1, p2[, k3]) is",
            camera,
            "dist",
        )
    raise CalibrationError(
        f"{n} coefficients; expected 4 (k1, k2, p1, p2) or 5 (k1, k2, p1, p2, k3)",
        camera,
        "dist",
    )


def validate_rotation(R: object, camera: str, field: str = "R") -> np.ndarray:
    """A (3, 3) world-to-camera rotation: finite, orthonormal within ORTHONORMAL_TOLERANCE,
    det +1. Returns the nearest exact rotation, (3, 3) float64."""
    m = _finite_array(R, camera, field, (3, 3))
    err = float(np.max(np.abs(m.T @ m - np.eye(3))))
    if err > ORTHONORMAL_TOLERANCE:
        raise CalibrationError(
            f"not orthonormal (max |R^T R - I| = {err:.3g} > {ORTHONORMAL_TOLERANCE:g})",
            camera,
            field,
        )
    det = float(np.linalg.det(m))
    if det < 0:
        raise CalibrationError(
            f"det(R) = {det:.6g}, not +1 (a reflection, not a rotation)", camera, field
        )
    return nearest_rotation(m)


def validate_camera(
    name: object,
    width: object,
    height: object,
    K: object,
    dist: object,
    R: object,
    t: object,
) -> Camera:
    """Check raw calibration values of one camera and build the :class:`Camera`.

    name: non-empty string. width, height: positive integers, pixels (integral floats
    accepted). K: (3, 3) pixels, last row (0, 0, 1), fx, fy > 0. dist: see
    :func:`normalize_dist`. R: (3, 3) world-to-camera rotation. t: (3,) or (3, 1), metres.
    Raises CalibrationError naming the camera and the field.
    """
    if not isinstance(name, str) or not name:
        raise CalibrationError(
            f"camera name must be a non-empty string, got {name!r}", None, "name"
        )
    w = _positive_int(width, name, "width")
    h = _positive_int(height, name, "height")
    k = _finite_array(K, name, "K", (3, 3))
    if np.max(np.abs(k[2] - [0.0, 0.0, 1.0])) > K_LAST_ROW_TOLERANCE:
        raise CalibrationError(f"last row must be (0, 0, 1), got {k[2].tolist()}", name, "K")
    if abs(k[1, 0]) > K_LAST_ROW_TOLERANCE:
        raise CalibrationError(f"K[1, 0] must be 0, got {k[1, 0]}", name, "K")
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise CalibrationError(
            f"focal lengths must be positive, got fx = {k[0, 0]}, fy = {k[1, 1]}", name, "K"
        )
    d = normalize_dist(dist, name)
    rot = validate_rotation(R, name, "R")
    trans = _finite_array(t, name, "t", (3,))
    try:
        return Camera(name, w, h, k, d, rot, trans)
    except CameraError as exc:  # should not happen after the checks above
        raise CalibrationError(str(exc), name, None) from exc


def check_unique_names(names: Iterable[str]) -> None:
    """Raise CalibrationError (field ``name``) naming the first duplicated camera name."""
    seen: set[str] = set()
    for n in names:
        if n in seen:
            raise CalibrationError("duplicate camera name", n, "name")
        seen.add(n)
