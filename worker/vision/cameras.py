"""Pinhole camera with OpenCV's 5-coefficient lens distortion.

Conventions (fixed project-wide, written once here):

- World frame: right-handed, metres.
- Camera frame (OpenCV): ``x_cam = R @ X + t``; x right, y down, z forward (optical axis).
- Pixels: ``pixel = K @ distort(x_cam / z)``; u to the right, v down; pixel centres sit at
  integer coordinates, so the centre of pixel (0, 0) is at (0, 0) and the image covers
  ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``.
- Distortion (OpenCV / Brown–Conrady, ``dist = (k1, k2, p1, p2, k3)``), on normalised
  coordinates ``(x, y) = (X_c / Z_c, Y_c / Z_c)`` with ``r^2 = x^2 + y^2``::

      x' = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)
      y' = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y

- Plücker line of a pixel ray (paper eq. (3), footnote 1): ``D`` unit direction,
  ``M = C x D`` with ``C`` the optical centre; a point X lies on the line iff
  ``X x D - M = 0`` and ``||X x D - M||`` is its distance to the line.

The distortion model is written out in numpy (rather than calling ``cv2.projectPoints``)
because the pipeline needs it vectorised on (N, 3) float64 arrays with depth, and the exact
inverse (``cv2.undistortPoints`` stops after 5 fixed-point iterations by default: 0.01 px
round-trip error at f = 1000 px for k1 = -0.25, measured; and it cannot tell where the lens
model has no inverse). Tests compare the projection with ``cv2.projectPoints``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

DIST_COEFFS = 5
"""Number of stored distortion coefficients: OpenCV (k1, k2, p1, p2, k3)."""

ROTATION_TOLERANCE = 1e-6
"""Max abs entry of ``R.T @ R - I`` (dimensionless) accepted for a rotation matrix."""

UNDISTORT_TOLERANCE = 1e-12
"""Newton stopping tolerance on the distorted normalised coordinates (dimensionless,
i.e. ~1e-9 px for a 1000 px focal length)."""

UNDISTORT_MAX_ITERATIONS = 50
"""Max Newton iterations when inverting the distortion."""


class CameraError(ValueError):
    """Bad shape, dtype or value handed to a camera."""


def _as_points(points: np.ndarray, dim: int, what: str) -> np.ndarray:
    """Return ``points`` as a (N, dim) float64 array, or raise CameraError naming the shape."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == dim:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise CameraError(f"{what}: expected shape (N, {dim}), got {arr.shape}")
    return arr


def _frozen(array: np.ndarray) -> np.ndarray:
    out = np.array(array, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out


def distort_normalized(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Apply OpenCV 5-coefficient distortion to normalised image coordinates.

    xy: (N, 2) float64, undistorted normalised coordinates (X_c/Z_c, Y_c/Z_c).
    dist: (5,) float64, (k1, k2, p1, p2, k3).
    Returns (N, 2) float64, distorted normalised coordinates (formula in module docstring).
    """
    xd, yd = _distort_xy(xy[:, 0], xy[:, 1], dist)
    return np.stack([xd, yd], axis=1)


def _distort_xy(x: np.ndarray, y: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xy2 = 2.0 * x * y
    xd = x * radial + p1 * xy2 + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + p2 * xy2
    return xd, yd


def _distort_with_jacobian(x: np.ndarray, y: np.ndarray, dist: np.ndarray) -> tuple:
    """Distorted (xd, yd), the Jacobian entries (j00, j01, j10, j11) of d(xd, yd)/d(x, y),
    and the radial factor and its radial derivative, each (N,) float64."""
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
    xy2 = 2.0 * x * y
    xd = x * radial + p1 * xy2 + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + p2 * xy2
    off = xy2 * dradial + 2.0 * (p1 * x + p2 * y)
    j00 = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
    j11 = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
    # d(r * radial)/dr = radial + 2 r^2 dradial: the radial profile's slope
    slope = radial + 2.0 * r2 * dradial
    return xd, yd, j00, off, off, j11, radial, slope


def undistort_normalized(
    xy_distorted: np.ndarray, dist: np.ndarray, strict: bool = True
) -> np.ndarray:
    """Invert :func:`distort_normalized` exactly by Newton's method (vectorised).

    xy_distorted: (N, 2) float64, distorted normalised coordinates.
    dist: (5,) float64, (k1, k2, p1, p2, k3).
    strict: what to do with points where the lens model has no valid inverse: raise
        CameraError (True) or return NaN for them (False). Real calibrations often have one
        inside the image corners: the fitted radial profile r (1 + k1 r^2 + ...) turns over
        (or its factor turns negative) before the corner, so no undistorted point maps
        there, or only one on the folded branch. A solution is valid when it lies in the
        monotonic region (Jacobian determinant, radial factor and radial slope > 0).
    Returns (N, 2) float64 undistorted normalised coordinates, residual <=
    ``UNDISTORT_TOLERANCE``.
    """
    target = np.asarray(xy_distorted, dtype=np.float64)
    if not np.any(dist):
        return target.copy()
    out = target.copy()
    failed = np.zeros(len(target), dtype=bool)
    idx = np.arange(len(target))  # points still iterating, and their state:
    x, y = target[:, 0].copy(), target[:, 1].copy()
    tx, ty = target[:, 0], target[:, 1]
    # Overflow on diverging points is expected; they are caught as failures below.
    with np.errstate(all="ignore"):
        for _ in range(UNDISTORT_MAX_ITERATIONS):
            xd, yd, j00, j01, j10, j11, radial, slope = _distort_with_jacobian(x, y, dist)
            rx, ry = xd - tx, yd - ty
            det = j00 * j11 - j01 * j10
            done = np.maximum(np.abs(rx), np.abs(ry)) <= UNDISTORT_TOLERANCE
            # Outside the monotonic region or diverged: no valid inverse. Newton started at
            # the distorted point approaches a valid root from inside that region (the
            # radial profile is concave there), so a point that leaves it has none.
            bad = ~((det > 0) & (radial > 0) & (slope > 0) & np.isfinite(x) & np.isfinite(y))
            good = done & ~bad
            out[idx[good], 0] = x[good]
            out[idx[good], 1] = y[good]
            failed[idx[bad]] = True
            keep = ~done & ~bad
            if not np.any(keep):
                idx = idx[:0]
                break
            idx, x, y, tx, ty = idx[keep], x[keep], y[keep], tx[keep], ty[keep]
            j00, j01, j10, j11 = j00[keep], j01[keep], j10[keep], j11[keep]
            rx, ry, det = rx[keep], ry[keep], det[keep]
            # 2x2 Newton step by the adjugate (vectorised; np.linalg.solve on (N, 2, 2) is
            # several times slower and aborts the batch on one singular matrix).
            x = x - (j11 * rx - j01 * ry) / det
            y = y - (j00 * ry - j10 * rx) / det
    failed[idx] = True  # did not converge within UNDISTORT_MAX_ITERATIONS
    if np.any(failed):
        if strict:
            raise CameraError(
                f"undistortion has no valid solution for {int(failed.sum())} of {len(out)} "
                f"points (first at distorted normalised {target[failed][0].tolist()}); the "
                "distortion model is not invertible there"
            )
        out[failed] = np.nan
    return out


@dataclass(frozen=True, eq=False)
class Camera:
    """A calibrated pinhole camera with OpenCV distortion.

    name: camera identifier.
    width, height: image size, pixels.
    K: (3, 3) float64, intrinsics in pixels ([[fx, s, cx], [0, fy, cy], [0, 0, 1]]).
    dist: (5,) float64, OpenCV (k1, k2, p1, p2, k3).
    R: (3, 3) float64, world-to-camera rotation (orthonormal, det +1).
    t: (3,) float64, metres; ``x_cam = R @ X + t``.

    Arrays are copied and made read-only. Shape or value problems raise CameraError;
    calibration readers validate first (``worker.vision.calibration.validate``) so that users get
    a message naming the camera and the field.
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray

    def __post_init__(self) -> None:
        for field_name, shape in (("K", (3, 3)), ("dist", (5,)), ("R", (3, 3)), ("t", (3,))):
            value = np.asarray(getattr(self, field_name), dtype=np.float64)
            if value.shape != shape:
                raise CameraError(
                    f"camera {self.name!r}: {field_name} expected shape {shape}, got {value.shape}"
                )
            if not np.all(np.isfinite(value)):
                raise CameraError(f"camera {self.name!r}: {field_name} has NaN or inf")
            object.__setattr__(self, field_name, _frozen(value))
        for field_name in ("width", "height"):
            value = getattr(self, field_name)
            try:
                ok = int(value) == value and int(value) > 0
            except (TypeError, ValueError, OverflowError):
                ok = False
            if not ok:
                raise CameraError(
                    f"camera {self.name!r}: {field_name} must be a positive integer, got {value!r}"
                )
            object.__setattr__(self, field_name, int(value))
        if self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise CameraError(f"camera {self.name!r}: K focal lengths must be positive")
        if np.max(np.abs(self.R.T @ self.R - np.eye(3))) > ROTATION_TOLERANCE:
            raise CameraError(f"camera {self.name!r}: R is not orthonormal")
        if np.linalg.det(self.R) < 0:
            raise CameraError(f"camera {self.name!r}: det(R) is -1 (a reflection)")

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_rvec(
        cls,
        name: str,
        width: int,
        height: int,
        K: np.ndarray,
        dist: np.ndarray,
        rvec: np.ndarray,
        t: np.ndarray,
    ) -> Camera:
        """Build from a Rodrigues rotation vector ``rvec`` (3,) radians (world-to-camera)."""
        return cls(name, width, height, K, dist, rodrigues_to_matrix(rvec), t)

    @classmethod
    def look_at(
        cls,
        name: str,
        width: int,
        height: int,
        K: np.ndarray,
        eye: np.ndarray,
        target: np.ndarray,
        up: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 1.0),
        dist: np.ndarray | None = None,
    ) -> Camera:
        """Camera at ``eye`` (3,) metres looking at ``target`` (3,) metres, image "up" along
        ``up`` (3,) (image y points along -up projected on the image plane)."""
        eye = np.asarray(eye, dtype=np.float64)
        z = np.asarray(target, dtype=np.float64) - eye
        norm = np.linalg.norm(z)
        if norm == 0:
            raise CameraError(f"camera {name!r}: eye and target coincide")
        z = z / norm
        x = np.cross(z, np.asarray(up, dtype=np.float64))
        if np.linalg.norm(x) < 1e-12:
            raise CameraError(f"camera {name!r}: viewing direction is parallel to up")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])  # rows: camera axes in world coordinates
        t = -R @ eye
        return cls(name, width, height, K, np.zeros(DIST_COEFFS) if dist is None else dist, R, t)

    # ------------------------------------------------------------------ properties
    @property
    def center(self) -> np.ndarray:
        """(3,) float64, metres: optical centre in the world frame, ``-R.T @ t``."""
        return -self.R.T @ self.t

    @property
    def rvec(self) -> np.ndarray:
        """(3,) float64, radians: Rodrigues vector of R (world-to-camera)."""
        return matrix_to_rodrigues(self.R)

    @property
    def projection_matrix(self) -> np.ndarray:
        """(3, 4) float64: ``K [R | t]`` (ignores distortion)."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return (self.width, self.height)

    # ------------------------------------------------------------------ projection
    def world_to_camera(self, points: np.ndarray) -> np.ndarray:
        """points: (N, 3) float64, metres, world -> (N, 3) float64, metres, camera frame."""
        pts = _as_points(points, 3, "world_to_camera points")
        return pts @ self.R.T + self.t

    def camera_to_world(self, points: np.ndarray) -> np.ndarray:
        """points: (N, 3) float64, metres, camera frame -> (N, 3) float64, metres, world."""
        pts = _as_points(points, 3, "camera_to_world points")
        return (pts - self.t) @ self.R

    def project_with_depth(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points to distorted pixels and return their depth.

        points: (N, 3) float64, metres, world frame.
        Returns (pixels (N, 2) float64, pixels; depth (N,) float64, metres, z_cam).
        Points with depth <= 0 are behind the camera; their pixels are meaningless (as in
        OpenCV) and callers should mask them with ``depth > 0``. Likewise, as in OpenCV,
        points beyond the lens model's turning point (see :func:`undistort_normalized`)
        are folded back into the image by the polynomial.
        """
        cam = self.world_to_camera(points)
        depth = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = cam[:, :2] / depth[:, None]
        xyd = distort_normalized(xy, self.dist)
        (fx, skew, cx), (_, fy, cy) = self.K[0], self.K[1]
        # explicit arithmetic: (N, 2) @ (2, 2) matmul is slow in numpy
        pixels = np.stack([fx * xyd[:, 0] + skew * xyd[:, 1] + cx, fy * xyd[:, 1] + cy], axis=1)
        return pixels, depth

    def project(self, points: np.ndarray) -> np.ndarray:
        """points: (N, 3) float64, metres, world -> (N, 2) float64, distorted pixels."""
        return self.project_with_depth(points)[0]

    def pixels_to_normalized(self, pixels: np.ndarray, strict: bool = True) -> np.ndarray:
        """pixels: (N, 2) float64 distorted pixels -> (N, 2) undistorted normalised coords.

        strict: see :func:`undistort_normalized` (False: NaN where the lens model has no
        valid inverse)."""
        px = _as_points(pixels, 2, "pixels")
        (fx, skew, cx), (_, fy, cy) = self.K[0], self.K[1]
        y = (px[:, 1] - cy) / fy
        xyd = np.stack([(px[:, 0] - cx - skew * y) / fx, y], axis=1)
        try:
            return undistort_normalized(xyd, self.dist, strict)
        except CameraError as exc:
            raise CameraError(f"camera {self.name!r}: {exc}") from None

    def backproject(self, pixels: np.ndarray, strict: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Back-project distorted pixels to world rays (exact undistortion, Newton).

        pixels: (N, 2) float64, pixels.
        strict: True raises CameraError for pixels where the lens model has no valid
            inverse (e.g. image corners beyond a real calibration's turning point); False
            gives NaN directions there (Open3D's ray casting treats NaN rays as misses).
        Returns (origins (N, 3) float64, metres, world: the optical centre repeated;
        directions (N, 3) float64, unit, world frame).
        """
        xy = self.pixels_to_normalized(pixels, strict)
        # R.T @ (x, y, 1) for each row, as a sum of R's rows
        dirs = xy[:, 0:1] * self.R[0] + xy[:, 1:2] * self.R[1] + self.R[2]
        dirs /= np.sqrt(np.einsum("ij,ij->i", dirs, dirs))[:, None]
        origins = np.broadcast_to(self.center, dirs.shape).copy()
        return origins, dirs

    def plucker(self, pixels: np.ndarray, strict: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Plücker lines of pixel rays (paper eq. (3), footnote 1).

        pixels: (N, 2) float64, pixels. strict: as in :meth:`backproject`.
        Returns (D (N, 3) float64 unit direction, world; M (N, 3) float64 moment ``C x D``,
        metres). A world point X lies on the ray iff ``X x D - M = 0``; ``||X x D - M||`` is
        its distance (metres) to the line.
        """
        origins, dirs = self.backproject(pixels, strict)
        return dirs, np.cross(origins, dirs)

    # ------------------------------------------------------------------ image grids
    def pixel_grid(
        self, scale: float = 1.0, roi: tuple[int, int, int, int] | None = None
    ) -> np.ndarray:
        """Full-resolution pixel coordinates of the centres of a reduced pixel grid.

        scale: resolution factor (0 < scale <= any); the grid over the roi has
            ``round(w * scale) x round(h * scale)`` pixels (at least 1 each).
        roi: (x0, y0, x1, y1) full-resolution integer pixels, half-open: pixels
            x0 <= u < x1, y0 <= v < y1; default the whole image.
        Returns (H', W', 2) float64 (u, v) full-resolution pixel coordinates. A reduced
        pixel j covers the full-resolution interval [x0 - 0.5 + j s, x0 - 0.5 + (j+1) s]
        with s = w / W', and its centre is the middle of that interval.
        """
        x0, y0, x1, y1 = self._check_roi(roi)
        if not np.isfinite(scale) or scale <= 0:
            raise CameraError(f"camera {self.name!r}: scale must be > 0, got {scale!r}")
        w_out = max(1, int(round((x1 - x0) * scale)))
        h_out = max(1, int(round((y1 - y0) * scale)))
        sx = (x1 - x0) / w_out
        sy = (y1 - y0) / h_out
        u = x0 - 0.5 + (np.arange(w_out) + 0.5) * sx
        v = y0 - 0.5 + (np.arange(h_out) + 0.5) * sy
        uu, vv = np.meshgrid(u, v)
        return np.stack([uu, vv], axis=-1)

    def pixel_rays(
        self,
        scale: float = 1.0,
        roi: tuple[int, int, int, int] | None = None,
        strict: bool = False,
    ) -> np.ndarray:
        """Unit world ray directions for every pixel centre of a (reduced) image grid.

        scale, roi: as in :meth:`pixel_grid`. strict: as in :meth:`backproject`; by default
        pixels where the lens model has no valid inverse get NaN directions (ray casting
        reports them as misses) instead of failing the whole image.
        Returns (H', W', 3) float64 unit directions, world frame; all rays start at
        :attr:`center`.
        """
        grid = self.pixel_grid(scale, roi)
        _, dirs = self.backproject(grid.reshape(-1, 2), strict)
        return dirs.reshape(grid.shape[0], grid.shape[1], 3)

    def _check_roi(self, roi: tuple[int, int, int, int] | None) -> tuple[int, int, int, int]:
        if roi is None:
            return (0, 0, self.width, self.height)
        if len(roi) != 4:
            raise CameraError(f"camera {self.name!r}: roi expected (x0, y0, x1, y1), got {roi!r}")
        x0, y0, x1, y1 = (int(v) for v in roi)
        if not (0 <= x0 < x1 <= self.width and 0 <= y0 < y1 <= self.height):
            raise CameraError(
                f"camera {self.name!r}: roi {roi!r} must satisfy 0 <= x0 < x1 <= {self.width} "
                f"and 0 <= y0 < y1 <= {self.height}"
            )
        return (x0, y0, x1, y1)

    # ------------------------------------------------------------------ variants
    def scaled(self, factor: float) -> Camera:
        """Camera for the image resized by ``factor`` (e.g. ``cv2.resize`` to
        ``round(W * factor) x round(H * factor)``).

        With pixel centres at integers, full-res u maps to u' = s (u + 0.5) - 0.5 where
        s = W'/W per axis, so fx' = s fx, cx' = s (cx + 0.5) - 0.5 (same for y).
        Distortion and pose are unchanged.
        """
        if not np.isfinite(factor) or factor <= 0:
            raise CameraError(f"camera {self.name!r}: scale factor must be > 0, got {factor!r}")
        w_out = max(1, int(round(self.width * factor)))
        h_out = max(1, int(round(self.height * factor)))
        sx = w_out / self.width
        sy = h_out / self.height
        S = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
        return Camera(self.name, w_out, h_out, S @ self.K, self.dist, self.R, self.t)

    def with_name(self, name: str) -> Camera:
        """Same camera under another name."""
        return Camera(name, self.width, self.height, self.K, self.dist, self.R, self.t)

    def isclose(self, other: Camera, atol: float = 1e-9) -> bool:
        """True when name and size are equal and every array agrees to ``atol`` (absolute)."""
        return (
            self.name == other.name
            and self.width == other.width
            and self.height == other.height
            and all(
                np.allclose(getattr(self, f), getattr(other, f), rtol=0.0, atol=atol)
                for f in ("K", "dist", "R", "t")
            )
        )


def rodrigues_to_matrix(rvec: np.ndarray) -> np.ndarray:
    """Rodrigues vector (3,) radians -> (3, 3) rotation matrix (via ``cv2.Rodrigues``)."""
    r = np.asarray(rvec, dtype=np.float64).reshape(-1)
    if r.shape != (3,):
        raise CameraError(f"rvec: expected shape (3,), got {np.shape(rvec)}")
    return cv2.Rodrigues(r)[0]


def matrix_to_rodrigues(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix -> Rodrigues vector (3,) radians (via ``cv2.Rodrigues``)."""
    m = np.asarray(R, dtype=np.float64)
    if m.shape != (3, 3):
        raise CameraError(f"R: expected shape (3, 3), got {m.shape}")
    return cv2.Rodrigues(m)[0].reshape(3)
