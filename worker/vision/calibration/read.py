"""Read a calibration in any supported format, chosen by file name."""

from __future__ import annotations

from pathlib import Path

from worker.vision.calibration.easymocap import EXTRI_FILENAME, INTRI_FILENAME, read_easymocap
from worker.vision.calibration.json_format import JSON_FILENAME, read_calibration_json
from worker.vision.calibration.model import Calibration
from worker.vision.calibration.qualisys import read_qualisys
from worker.vision.calibration.toml_format import read_toml
from worker.vision.calibration.validate import CalibrationError

QUALISYS_SUFFIX = ".qca.txt"


def read_calibration(
    path: str | Path, image_sizes: dict[str, tuple[int, int]] | None = None
) -> Calibration:
    """Read a calibration, dispatching on the name of ``path``.

    - ``*.json``: ours (``calibration.json``, docs/ARCHITECTURE.md, "Calibration formats");
    - ``intri*.yml`` / ``extri*.yml`` (or ``.yaml``), or a folder holding intri.yml and
      extri.yml: EasyMocap; ``image_sizes`` {name: (width, height)} pixels is used there
      only (the format may carry no image size);
    - ``*.toml``: anipose / Pose2Sim;
    - ``*.qca.txt``: Qualisys (read only);
    - a folder: the calibration.json, EasyMocap pair, single .toml or single .qca.txt in it.
    Raises CalibrationError for a missing file, an unknown format, or a bad calibration.
    """
    path = Path(path)
    if path.is_dir():
        return _read_folder(path, image_sizes)
    if not path.exists():
        raise CalibrationError("file not found", path=str(path))
    name = path.name.lower()
    if name.endswith(".json"):
        return read_calibration_json(path)
    if name.endswith((".yml", ".yaml")) and ("intri" in name or "extri" in name):
        return read_easymocap(path, image_sizes)
    if name.endswith(".toml"):
        return read_toml(path)
    if name.endswith(QUALISYS_SUFFIX):
        return read_qualisys(path)
    raise CalibrationError(
        "unknown calibration format; expected calibration.json, EasyMocap intri.yml/extri.yml, "
        "anipose/Pose2Sim .toml or Qualisys .qca.txt",
        path=str(path),
    )


def _read_folder(folder: Path, image_sizes: dict[str, tuple[int, int]] | None) -> Calibration:
    if (folder / JSON_FILENAME).is_file():
        return read_calibration_json(folder / JSON_FILENAME)
    if (folder / INTRI_FILENAME).is_file() or (folder / EXTRI_FILENAME).is_file():
        return read_easymocap(folder, image_sizes)
    for pattern, reader in (("*.toml", read_toml), (f"*{QUALISYS_SUFFIX}", read_qualisys)):
        found = sorted(folder.glob(pattern))
        if len(found) == 1:
            return reader(found[0])
        if len(found) > 1:
            raise CalibrationError(
                f"several candidate files {[p.name for p in found]}; name one", path=str(folder)
            )
    raise CalibrationError(
        f"no calibration found (looked for {JSON_FILENAME}, {INTRI_FILENAME}/{EXTRI_FILENAME}, "
        f"*.toml, *{QUALISYS_SUFFIX})",
        path=str(folder),
    )
