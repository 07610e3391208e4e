"""Deterministic .npz files: the same arrays always give the same bytes.

``numpy.savez`` stamps every member with the current time; here each member gets a fixed
timestamp, so synthetic bundles, tracks and checkpoints compare byte for byte.
"""

from __future__ import annotations

import io
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

#: Timestamp of every member (the earliest a zip file can hold).
ZIP_TIME = (1980, 1, 1, 0, 0, 0)


def write_npz(path: str | Path, arrays: Mapping[str, np.ndarray], dtype=None) -> Path:
    """Write ``arrays`` (name -> array, in the given order) as a compressed npz; ``dtype``
    converts every array first when given. Returns the path."""
    path = Path(path)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, arr in arrays.items():
            buf = io.BytesIO()
            data = np.ascontiguousarray(arr if dtype is None else np.asarray(arr, dtype=dtype))
            np.lib.format.write_array(buf, data, allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, buf.getvalue())
    return path
