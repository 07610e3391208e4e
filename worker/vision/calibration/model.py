"""The calibration of a camera rig: cameras, world "up", and what the reader had to skip."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from worker.vision.calibration.validate import CalibrationError, check_unique_names
from worker.vision.cameras import Camera

DEFAULT_UP = (0.0, 0.0, 1.0)
"""World up direction (unit, world frame) when a calibration does not say: z up."""

UNITS = "m"
"""Length unit of every stored calibration; readers convert (mm, cm) to metres."""

UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}
"""Length units readers accept, as metres per unit."""


@dataclass(frozen=True, eq=False)
class Calibration:
    """Calibrated cameras of one rig, in one world frame (right-handed, metres).

    cameras: the cameras, unique names, in file order.
    up: (3,) float64 unit vector, world frame: the world's up direction (default z).
    units: always "m" (translations in metres).
    skipped: names of cameras a reader left out (e.g. present in only one of EasyMocap's
        intri.yml / extri.yml, or inactive in a Qualisys file).
    warnings: human-readable notes about guesses the reader made (e.g. an image size
        estimated from the principal point because the file has none).
    """

    cameras: tuple[Camera, ...]
    up: np.ndarray = DEFAULT_UP  # type: ignore[assignment]
    units: str = UNITS
    skipped: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        cams = tuple(self.cameras)
        if not cams:
            raise CalibrationError("no cameras", None, "cameras")
        for cam in cams:
            if not isinstance(cam, Camera):
                raise CalibrationError(
                    f"expected Camera, got {type(cam).__name__}", None, "cameras"
                )
        check_unique_names(c.name for c in cams)
        object.__setattr__(self, "cameras", cams)
        up = np.asarray(self.up, dtype=np.float64)
        if up.shape != (3,):
            raise CalibrationError(f"expected shape (3,), got {up.shape}", None, "up")
        if not np.all(np.isfinite(up)):
            raise CalibrationError("contains NaN or inf", None, "up")
        norm = float(np.linalg.norm(up))
        if norm == 0.0:
            raise CalibrationError("zero vector", None, "up")
        up = up / norm
        up.setflags(write=False)
        object.__setattr__(self, "up", up)
        if self.units != UNITS:
            raise CalibrationError(
                f"stored calibrations are in metres ({UNITS!r}), got {self.units!r}", None, "units"
            )
        object.__setattr__(self, "skipped", tuple(str(s) for s in self.skipped))
        object.__setattr__(self, "warnings", tuple(str(s) for s in self.warnings))

    @property
    def names(self) -> list[str]:
        """Camera names in order."""
        return [c.name for c in self.cameras]

    def camera(self, name: str) -> Camera:
        """The camera called ``name``; KeyError listing the known names otherwise."""
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"no camera {name!r} in calibration; known cameras: {self.names}")

    def __len__(self) -> int:
        return len(self.cameras)

    def __iter__(self) -> Iterator[Camera]:
        return iter(self.cameras)

    def subset(self, names: list[str]) -> Calibration:
        """Calibration with only the named cameras, in the given order."""
        return Calibration(
            tuple(self.camera(n) for n in names), self.up, self.units, self.skipped, self.warnings
        )

    def scaled(self, factor: float) -> Calibration:
        """Calibration for images resized by ``factor`` (see :meth:`Camera.scaled`)."""
        return Calibration(
            tuple(c.scaled(factor) for c in self.cameras),
            self.up,
            self.units,
            self.skipped,
            self.warnings,
        )

    @property
    def centers(self) -> np.ndarray:
        """(C, 3) float64, metres, world frame: optical centres in camera order."""
        return np.stack([c.center for c in self.cameras])

    def isclose(self, other: Calibration, atol: float = 1e-9) -> bool:
        """Same camera names in the same order, every camera :meth:`Camera.isclose`, same up."""
        return (
            self.names == other.names
            and all(a.isclose(b, atol) for a, b in zip(self.cameras, other.cameras, strict=True))
            and bool(np.allclose(self.up, other.up, rtol=0.0, atol=atol))
        )
