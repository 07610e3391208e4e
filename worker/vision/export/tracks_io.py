"""Read, write and check ``tracks.json`` and ``surfaces.npz`` (schema: :mod:`api.tracks`).

``tracks.json`` is the contract between the tracker and the exporters / viewer; ``surfaces.npz``
next to it holds one (F, V, 3) float32 array per person id (refined vertices, metres, world
frame), F = number of frames of ``tracks.json``, V = ``persons[pid].n_vertices``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from api.tracks import TracksDocument
from worker.vision.npz_io import write_npz

#: File names inside a job's results folder.
TRACKS_FILE = "tracks.json"
SURFACES_FILE = "surfaces.npz"
#: Fixed timestamp of the npz members, so equal surfaces give equal bytes.


class TracksError(ValueError):
    """tracks.json or surfaces.npz is inconsistent (the message names what and where)."""


def validate_tracks(tracks: TracksDocument, surfaces: dict[str, np.ndarray] | None = None) -> None:
    """Check what the schema cannot: every frame's persons are known, theta has one value per
    DoF name, joints are keyed by exactly the person's joint names, frame indices increase, and
    each surface is (F, V, 3) with F = len(frames), V = n_vertices. Raises TracksError."""
    last = -1
    for i, frame in enumerate(tracks.frames):
        if frame.index <= last:
            raise TracksError(f"frames[{i}].index {frame.index} does not increase")
        last = frame.index
        for pid, pf in frame.persons.items():
            info = tracks.persons.get(pid)
            if info is None:
                raise TracksError(f"frames[{i}]: unknown person {pid!r}")
            if len(pf.theta) != len(info.dof_names):
                raise TracksError(
                    f"frames[{i}].persons[{pid!r}].theta: expected {len(info.dof_names)} values, "
                    f"got {len(pf.theta)}"
                )
            if set(pf.joints) != set(info.joint_names):
                raise TracksError(f"frames[{i}].persons[{pid!r}].joints: names differ from info")
            if any(len(p) != 3 for p in pf.joints.values()):
                raise TracksError(f"frames[{i}].persons[{pid!r}].joints: expected [x, y, z]")
    for pid, info in tracks.persons.items():
        if len(info.joint_parents) != len(info.joint_names):
            raise TracksError(f"persons[{pid!r}]: joint_parents and joint_names differ in length")
    if surfaces is None:
        return
    expected_f = len(tracks.frames)
    for pid, array in surfaces.items():
        info = tracks.persons.get(pid)
        if info is None:
            raise TracksError(f"surfaces: unknown person {pid!r}")
        shape = tuple(np.shape(array))
        if shape != (expected_f, info.n_vertices, 3):
            raise TracksError(
                f"surfaces[{pid!r}]: expected shape ({expected_f}, {info.n_vertices}, 3), "
                f"got {shape}"
            )


def write_tracks(
    results_dir: str | Path,
    tracks: TracksDocument,
    surfaces: dict[str, np.ndarray] | None = None,
) -> Path:
    """Validate and write ``tracks.json`` (and ``surfaces.npz`` as float32 if given) into
    ``results_dir``; returns the path of tracks.json."""
    validate_tracks(tracks, surfaces)
    results_dir = Path(results_dir)
    results_dir.mkdir(parents=True, exist_ok=True)
    if surfaces is not None:
        write_surfaces(results_dir / (tracks.surfaces or SURFACES_FILE), surfaces)
    path = results_dir / TRACKS_FILE
    path.write_text(tracks.model_dump_json(indent=1) + "\n", encoding="utf-8")
    return path


def write_surfaces(path: str | Path, surfaces: dict[str, np.ndarray]) -> Path:
    """Write {pid: (F, V, 3)} as a compressed npz of float32 arrays with fixed member times."""
    return write_npz(path, {pid: surfaces[pid] for pid in sorted(surfaces)}, dtype=np.float32)


def read_tracks(path: str | Path) -> TracksDocument:
    """tracks.json at ``path`` (a file, or a folder holding TRACKS_FILE), validated."""
    path = Path(path)
    if path.is_dir():
        path = path / TRACKS_FILE
    if not path.is_file():
        raise TracksError(f"{path}: no such file")
    tracks = TracksDocument.model_validate_json(path.read_text(encoding="utf-8"))
    validate_tracks(tracks)
    return tracks


def read_surfaces(path: str | Path) -> dict[str, np.ndarray]:
    """{pid: (F, V, 3) float32} from a surfaces.npz."""
    with np.load(Path(path), allow_pickle=False) as data:
        return {k: np.asarray(data[k], dtype=np.float32) for k in data.files}


def person_arrays(tracks: TracksDocument, pid: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """theta (F, D) float64 rad, joints (F, J, 3) float64 metres world, present (F,) bool of
    person ``pid``; frames where the person is absent hold the last pose seen (or the first
    pose, before it appears)."""
    info = tracks.persons[pid]
    F, D, J = len(tracks.frames), len(info.dof_names), len(info.joint_names)
    theta = np.zeros((F, D))
    joints = np.zeros((F, J, 3))
    present = np.zeros(F, dtype=bool)
    for i, frame in enumerate(tracks.frames):
        pf = frame.persons.get(pid)
        if pf is None:
            continue
        present[i] = True
        theta[i] = pf.theta
        joints[i] = [pf.joints[n] for n in info.joint_names]
    if not present.any():
        raise TracksError(f"person {pid!r} appears in no frame")
    seen = np.flatnonzero(present)
    fill = seen[np.clip(np.searchsorted(seen, np.arange(F), side="right") - 1, 0, None)]
    return theta[fill], joints[fill], present
