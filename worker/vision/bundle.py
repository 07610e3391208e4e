"""Sequence bundle loader: validate a bundle folder and read its frames, masks and plates.

Bundle layout (docs/ARCHITECTURE.md, "Bundle layout")::

    calibration.json            optional (may be supplied separately)
    cameras/<cam>/<frame>.png   frames (.png / .jpg / .jpeg), <frame> zero-padded, the same set
                                for every camera
    cameras/<cam>.mp4           or one video per camera (decoded with OpenCV)
    backgrounds/<cam>.png       optional background plate
    masks/<cam>/<frame>.png     optional foreground masks (0 / 255)
    templates/<person>.glb      optional rigged template per person (.gltf too)
    initial_poses.json          optional first-frame poses
    ground_truth/               synthetic bundles only: labels/<cam>/<frame>.png, joints.json,
                                vertices.npz

``load_bundle`` collects every problem it finds (not just the first) and raises one
``BundleError`` listing them all. Cameras are listed in calibration order, and a camera's
frames are read lazily, on demand.

Frame ids are the file stems of ``cameras/<cam>/``; they are sorted numerically when they are
all digits, otherwise as strings. Frames from a video have no names: when every camera is a
video the ids are the zero-padded frame indices (``VIDEO_FRAME_ID_DIGITS`` digits at least);
when image cameras and video cameras are mixed, the image cameras' ids are used and each video
must have that many frames.

Still images are decoded with Pillow rather than OpenCV because OpenCV silently returns a
partly grey picture for a truncated JPEG, which would hide a corrupt upload; videos with
OpenCV (``cv2.VideoCapture``).
"""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, UnidentifiedImageError

from worker.vision.calibration import Calibration, read_calibration

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
"""File suffixes read as still frames, masks, plates and label maps (lower case)."""

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv")
"""File suffixes under ``cameras/`` read as one video per camera (lower case)."""

TEMPLATE_SUFFIXES = (".glb", ".gltf")
"""File suffixes under ``templates/`` read as a person's rigged template."""

CALIBRATION_FILE = "calibration.json"
INITIAL_POSES_FILE = "initial_poses.json"

CHECK_MODES = ("first", "all", "none")
"""``check_images`` values: decode the first frame of each camera, every frame, or none."""

SIZE_MISMATCH_MODES = ("error", "crop")
"""``size_mismatch`` values: refuse frames whose size differs from the calibration, or crop
frames a little larger than calibrated (at most MAX_CROP_PX) to the calibrated size."""

MAX_CROP_PX = 16
"""Most pixels a frame may be wider or taller than calibrated for ``size_mismatch="crop"``."""

MAX_EXAMPLES = 5
"""How many frame ids or files a problem message lists before giving only the count."""

MASK_THRESHOLD = 127
"""A mask pixel (0..255 grey level) above this is foreground."""

VIDEO_FRAME_ID_DIGITS = 6
"""Minimum width of the zero-padded frame ids given to video frames."""

VIDEO_SEEK_AHEAD = 30
"""A request at most this many frames ahead of a video's decoding position is reached by
decoding forward; further jumps, and jumps back, seek (``CAP_PROP_POS_FRAMES``)."""


class BundleError(ValueError):
    """A bundle that cannot be used; ``problems`` lists every problem found, one per entry.

    croppable: some refused frame size is one that ``size_mismatch="crop"`` would accept
    (callers that expose the option under another name word their own hint from it).
    """

    def __init__(
        self,
        problems: list[str],
        root: Path | str | None = None,
        hint: str | None = None,
        *,
        croppable: bool = False,
    ) -> None:
        self.problems = list(problems)
        self.root = None if root is None else Path(root)
        self.hint = hint
        self.croppable = croppable
        where = f"bundle {self.root}" if self.root is not None else "bundle"
        count = len(self.problems)
        lines = "\n".join(f"  - {p}" for p in self.problems)
        tail = f"\n{hint}" if hint else ""
        super().__init__(f"{where}: {count} problem{'s' if count != 1 else ''}:\n{lines}{tail}")


# ---------------------------------------------------------------------- decoding helpers
def _examples(items: list[str]) -> str:
    """``'a, b, c'`` for a few items, ``'a, b, c, ... (12 in all)'`` beyond MAX_EXAMPLES."""
    shown = ", ".join(items[:MAX_EXAMPLES])
    return shown if len(items) <= MAX_EXAMPLES else f"{shown}, ... ({len(items)} in all)"


def _sort_ids(ids: list[str] | set[str]) -> list[str]:
    """Frame ids sorted numerically when all are digits, otherwise as strings."""
    ids = list(ids)
    if all(i.isdigit() for i in ids):
        return sorted(ids, key=lambda i: (int(i), i))
    return sorted(ids)


def _read_image(path: Path, mode: str) -> np.ndarray:
    """Decode a still image with Pillow, strictly (a truncated file is an error).

    mode: Pillow mode to convert to: ``"RGB"`` gives (H, W, 3) uint8, ``"L"`` (H, W) uint8.
    Raises OSError (also for a file Pillow cannot identify).
    """
    try:
        with Image.open(path) as im:
            im.load()
            return np.asarray(im.convert(mode), dtype=np.uint8)
    except UnidentifiedImageError as exc:
        raise OSError("not a recognised image file") from exc


def _read_label_map(path: Path) -> np.ndarray:
    """Decode a single-channel label map as (H, W) uint8, keeping the stored values
    (a palette image gives its indices). Raises OSError for a multi-channel image."""
    try:
        with Image.open(path) as im:
            im.load()
            if im.mode not in ("L", "P", "I", "I;16", "1"):
                raise OSError(f"label map must be single-channel, got mode {im.mode}")
            labels = np.asarray(im)
    except UnidentifiedImageError as exc:
        raise OSError("not a recognised image file") from exc
    if labels.max(initial=0) > np.iinfo(np.uint8).max:
        raise OSError(f"label {int(labels.max())} does not fit in uint8")
    return labels.astype(np.uint8)


class _VideoReader:
    """One camera's video, decoded on demand with a sequential-decode cache.

    Requests for the next frame (or a few ahead) decode forward; other requests seek. The last
    decoded frame is kept, so asking for it again costs nothing. Thread-safe (one lock).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._lock = threading.Lock()
        self._capture: cv2.VideoCapture | None = None
        self._next = 0  # index of the frame the next read() returns
        self._last: tuple[int, np.ndarray] | None = None

    def _open(self) -> cv2.VideoCapture:
        if self._capture is None:
            capture = cv2.VideoCapture(str(self.path))
            if not capture.isOpened():
                raise OSError("cannot open video")
            self._capture = capture
            self._next = 0
        return self._capture

    def header(self) -> tuple[int, int, int]:
        """(frame count, width, height) from the container; the count may be <= 0 if unknown."""
        with self._lock:
            capture = self._open()
            return (
                int(capture.get(cv2.CAP_PROP_FRAME_COUNT)),
                int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)),
                int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)),
            )

    def count_decoded(self) -> int:
        """Number of frames that actually decode (reads the whole video once)."""
        with self._lock:
            capture = self._open()
            capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
            count = 0
            while capture.grab():
                count += 1
            capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
            self._next = 0
            return count

    def frame(self, index: int) -> np.ndarray:
        """Frame ``index`` as (H, W, 3) uint8 RGB. Raises OSError when it does not decode."""
        with self._lock:
            if self._last is not None and self._last[0] == index:
                return self._last[1].copy()
            capture = self._open()
            if index < self._next or index > self._next + VIDEO_SEEK_AHEAD:
                capture.set(cv2.CAP_PROP_POS_FRAMES, index)
                self._next = index
            while self._next < index:
                if not capture.grab():
                    raise OSError(f"cannot decode frame {self._next}")
                self._next += 1
            ok, bgr = capture.read()
            if not ok or bgr is None:
                raise OSError(f"cannot decode frame {index}")
            self._next = index + 1
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            self._last = (index, rgb)
            return rgb.copy()

    def close(self) -> None:
        with self._lock:
            if self._capture is not None:
                self._capture.release()
            self._capture = None
            self._last = None
            self._next = 0

    def __getstate__(self) -> dict:
        # Capture handles and locks do not pickle; a copy reopens the file when first used.
        return {"path": self.path}

    def __setstate__(self, state: dict) -> None:
        type(self).__init__(self, state["path"])


@dataclass
class _CameraFrames:
    """Where one camera's frames come from: image files by frame id, or a video."""

    files: dict[str, Path] | None = None
    video: _VideoReader | None = None
    video_frames: int = 0


# ---------------------------------------------------------------------- the bundle
@dataclass
class Bundle:
    """A validated sequence bundle (see the module docstring for the layout).

    root: the bundle folder.
    calibration: the calibration used (the bundle's ``calibration.json`` or the one given).
    cameras: camera names, in calibration order; every one has frames.
    frames: frame ids, sorted; the same for every camera.
    templates: person name -> path of ``templates/<person>.glb`` (or .gltf).
    has_ground_truth: whether ``ground_truth/`` exists (synthetic bundles).
    initial_poses: path of ``initial_poses.json`` or None.
    crops: camera -> calibrated (width, height) its frames are cropped to (right and bottom
        edges), for frames a few pixels larger than calibrated (``size_mismatch="crop"``).
    warnings: what loading tolerated (the crops), one line each.
    """

    root: Path
    calibration: Calibration
    cameras: list[str]
    frames: list[str]
    templates: dict[str, Path] = field(default_factory=dict)
    has_ground_truth: bool = False
    initial_poses: Path | None = None
    crops: dict[str, tuple[int, int]] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    _sources: dict[str, _CameraFrames] = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_frames(self) -> int:
        """Number of frames (the same for every camera)."""
        return len(self.frames)

    def _check(self, cam: str, frame_index: int | None = None) -> _CameraFrames:
        if cam not in self._sources:
            raise KeyError(f"unknown camera {cam!r}; bundle cameras: {', '.join(self.cameras)}")
        if frame_index is not None and not 0 <= frame_index < self.n_frames:
            raise IndexError(
                f"frame index {frame_index} out of range for {self.n_frames} frames "
                f"(valid: 0 to {self.n_frames - 1})"
            )
        return self._sources[cam]

    def _decode(self, path: Path, what: str, decode: Callable[[], np.ndarray]) -> np.ndarray:
        """Run ``decode``; an OSError becomes a BundleError naming the file (bundle-relative)."""
        try:
            return decode()
        except OSError as exc:
            try:
                rel = str(path.relative_to(self.root))
            except ValueError:
                rel = str(path)
            raise BundleError([f"{rel}: unreadable {what} ({exc})"], self.root) from exc

    def image(self, cam: str, frame_index: int) -> np.ndarray:
        """Frame ``frame_index`` of camera ``cam``: (H, W, 3) uint8 RGB.

        Raises KeyError (unknown camera), IndexError (index out of range) or BundleError
        (the file or video frame does not decode).
        """
        source = self._check(cam, frame_index)
        if source.video is not None:
            video = source.video
            image = self._decode(video.path, "video", lambda: video.frame(frame_index))
        else:
            assert source.files is not None
            path = source.files[self.frames[frame_index]]
            image = self._decode(path, "image", lambda: _read_image(path, "RGB"))
        if cam in self.crops:
            width, height = self.crops[cam]
            image = np.ascontiguousarray(image[:height, :width])
        return image

    def mask_path(self, cam: str, frame_index: int) -> Path | None:
        """Path of ``masks/<cam>/<frame>.<ext>`` or None when that mask is absent."""
        self._check(cam, frame_index)
        return _find_image(self.root / "masks" / cam, self.frames[frame_index])

    def mask(self, cam: str, frame_index: int) -> np.ndarray | None:
        """Foreground mask (H, W) bool (grey level > MASK_THRESHOLD), or None when absent."""
        path = self.mask_path(cam, frame_index)
        if path is None:
            return None
        return self._decode(path, "mask", lambda: _read_image(path, "L") > MASK_THRESHOLD)

    def background(self, cam: str) -> np.ndarray | None:
        """Background plate ``backgrounds/<cam>.png``: (H, W, 3) uint8 RGB, or None."""
        self._check(cam)
        path = _find_image(self.root / "backgrounds", cam)
        if path is None:
            return None
        return self._decode(path, "image", lambda: _read_image(path, "RGB"))

    def ground_truth_labels(self, cam: str, frame_index: int) -> np.ndarray | None:
        """Ground-truth label map ``ground_truth/labels/<cam>/<frame>.png``: (H, W) uint8,
        0 = background, k = person k; None when absent."""
        self._check(cam, frame_index)
        path = _find_image(self.root / "ground_truth" / "labels" / cam, self.frames[frame_index])
        if path is None:
            return None
        return self._decode(path, "label map", lambda: _read_label_map(path))

    def close(self) -> None:
        """Release open video files (they reopen if used again)."""
        for source in self._sources.values():
            if source.video is not None:
                source.video.close()

    def __enter__(self) -> Bundle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _find_image(folder: Path, stem: str) -> Path | None:
    """``folder/<stem>.<ext>`` for the first existing IMAGE_SUFFIXES ext, or None."""
    for suffix in IMAGE_SUFFIXES:
        path = folder / f"{stem}{suffix}"
        if path.is_file():
            return path
    return None


def _visible(folder: Path) -> list[Path]:
    """Entries of ``folder`` without hidden ones (``.DS_Store`` and the like), sorted."""
    return sorted(p for p in folder.iterdir() if not p.name.startswith("."))


def _image_files(folder: Path, rel: str, problems: list[str]) -> dict[str, Path]:
    """Image files of ``folder`` by stem; other files and duplicate stems become problems."""
    files: dict[str, Path] = {}
    others: list[str] = []
    for path in _visible(folder):
        if path.is_file() and path.suffix.lower() in IMAGE_SUFFIXES:
            if path.stem in files:
                problems.append(
                    f"{rel}: frame {path.stem} is there twice ({files[path.stem].name}, "
                    f"{path.name})"
                )
                continue
            files[path.stem] = path
        else:
            others.append(path.name)
    if others:
        problems.append(f"{rel}: not an image ({', '.join(IMAGE_SUFFIXES)}): {_examples(others)}")
    return files


# ---------------------------------------------------------------------- loading
class _Loader:
    """One validation pass over a bundle folder; ``problems`` collects what is wrong."""

    def __init__(self, root: Path, check_images: str, size_mismatch: str = "error") -> None:
        self.root = root
        self.check_images = check_images
        self.size_mismatch = size_mismatch
        self.problems: list[str] = []
        self.crops: dict[str, tuple[int, int]] = {}
        self.warnings: list[str] = []
        self.croppable = False  # a refused size mismatch that size_mismatch="crop" would take

    def rel(self, path: Path) -> str:
        return str(path.relative_to(self.root))

    def calibration(self, given: Calibration | None) -> Calibration | None:
        if given is not None:
            return given
        path = self.root / CALIBRATION_FILE
        if not path.is_file():
            self.problems.append(
                f"no calibration: {CALIBRATION_FILE} is not in the bundle and none was given"
            )
            return None
        try:
            return read_calibration(path)
        except (ValueError, OSError, KeyError, TypeError) as exc:
            # The reader's message may start with the absolute path; name the file once.
            message = str(exc).removeprefix(f"{path}: ")
            self.problems.append(f"{CALIBRATION_FILE}: {message}")
            return None

    def camera_sources(self) -> dict[str, _CameraFrames]:
        """Frame sources found under ``cameras/``, by camera name."""
        folder = self.root / "cameras"
        sources: dict[str, _CameraFrames] = {}
        unknown: list[str] = []
        for path in _visible(folder):
            if path.is_dir():
                name = path.name
                files = _image_files(path, self.rel(path), self.problems)
                if name in sources:
                    self.problems.append(f"camera {name}: has both a frame folder and a video")
                    continue
                sources[name] = _CameraFrames(files=files)
            elif path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES:
                name = path.stem
                if name in sources:
                    self.problems.append(f"camera {name}: has both a frame folder and a video")
                    continue
                sources[name] = _CameraFrames(video=_VideoReader(path))
            else:
                unknown.append(path.name)
        if unknown:
            self.problems.append(
                "cameras/: neither a camera folder nor a video "
                f"({', '.join(VIDEO_SUFFIXES)}): {_examples(unknown)}"
            )
        return sources

    def match_cameras(
        self, calibration: Calibration, sources: dict[str, _CameraFrames]
    ) -> list[str]:
        """Calibrated cameras that have frames, in calibration order; mismatches are problems."""
        names = list(calibration.names)
        for name in sources:
            if name not in names:
                self.problems.append(
                    f"camera {name}: has frames under cameras/ but no calibration entry "
                    f"(calibrated: {_examples(names)})"
                )
        for name in names:
            if name not in sources:
                self.problems.append(
                    f"camera {name}: calibrated but has no frames "
                    f"(no cameras/{name}/ folder or cameras/{name}.mp4)"
                )
            elif sources[name].files is not None and not sources[name].files:
                self.problems.append(f"camera {name}: cameras/{name}/ has no frames")
        return [n for n in names if n in sources]

    def video_counts(self, cameras: list[str], sources: dict[str, _CameraFrames]) -> None:
        """Fill ``video_frames`` for every video camera (the container's count, or the
        decoded count when ``check_images == "all"`` or the container does not say)."""
        for name in cameras:
            video = sources[name].video
            if video is None:
                continue
            try:
                count, _, _ = video.header()
                if self.check_images == "all" or count <= 0:
                    count = video.count_decoded()
            except OSError as exc:
                self.problems.append(f"{self.rel(video.path)}: {exc}")
                continue
            if count <= 0:
                self.problems.append(f"{self.rel(video.path)}: video has no frames")
            sources[name].video_frames = max(count, 0)

    def frame_ids(self, cameras: list[str], sources: dict[str, _CameraFrames]) -> list[str]:
        """The common frame ids; per-camera differences are problems."""
        image_cams = [c for c in cameras if sources[c].files]
        video_cams = [c for c in cameras if sources[c].video is not None]
        ids: list[str] = []
        if image_cams:
            sets = {c: set(sources[c].files or {}) for c in image_cams}
            # Reference set: frame ids that at least half the image cameras have, so that one
            # camera with an extra or a missing frame is the one named.
            votes = Counter(i for s in sets.values() for i in s)
            reference = {i for i, n in votes.items() if 2 * n >= len(image_cams)}
            for cam in image_cams:
                missing = _sort_ids(reference - sets[cam])
                extra = _sort_ids(sets[cam] - reference)
                if missing:
                    self.problems.append(
                        f"camera {cam}: {len(missing)} frame{'s' if len(missing) != 1 else ''} "
                        f"missing that other cameras have: {_examples(missing)}"
                    )
                if extra:
                    self.problems.append(
                        f"camera {cam}: {len(extra)} extra frame{'s' if len(extra) != 1 else ''} "
                        f"that other cameras lack: {_examples(extra)}"
                    )
            ids = _sort_ids(reference)
        counts = {c: sources[c].video_frames for c in video_cams if sources[c].video_frames > 0}
        if counts:
            if image_cams:
                expected = len(ids)
            else:
                tally = Counter(counts.values())
                expected = max(tally, key=lambda n: (tally[n], n))
                digits = max(VIDEO_FRAME_ID_DIGITS, len(str(expected - 1)))
                ids = [f"{i:0{digits}d}" for i in range(expected)]
            differing = {c: n for c, n in counts.items() if n != expected}
            if differing:
                listed = ", ".join(f"{c} has {n}" for c, n in differing.items())
                self.problems.append(
                    f"video frame counts differ: expected {expected} frames, {listed}"
                )
        return ids

    def check_frames(
        self,
        calibration: Calibration,
        cameras: list[str],
        sources: dict[str, _CameraFrames],
        frames: list[str],
    ) -> None:
        """Decode the first (or every) frame per camera and compare with the calibration size.
        With ``size_mismatch="crop"`` the first frame is decoded even for ``"none"``: the
        crops are found there."""
        if not frames or (self.check_images == "none" and self.size_mismatch != "crop"):
            return
        indices = range(len(frames)) if self.check_images == "all" else range(1)
        for cam in cameras:
            expected = calibration.camera(cam).size
            source = sources[cam]
            for index in indices:
                if source.video is not None:
                    if index >= source.video_frames:
                        break
                    label = f"{self.rel(source.video.path)} frame {index}"
                    try:
                        image = source.video.frame(index)
                    except OSError as exc:
                        self.problems.append(f"{self.rel(source.video.path)}: {exc}")
                        break
                else:
                    path = source.files.get(frames[index]) if source.files else None
                    if path is None:
                        continue  # already reported as a missing frame
                    label = self.rel(path)
                    try:
                        image = _read_image(path, "RGB")
                    except OSError as exc:
                        self.problems.append(f"{label}: unreadable or corrupt image ({exc})")
                        continue
                actual = (image.shape[1], image.shape[0])
                small = all(
                    0 <= a - e <= MAX_CROP_PX for a, e in zip(actual, expected, strict=True)
                )
                if actual != expected and small and self.size_mismatch == "crop":
                    self.crops[cam] = expected
                    self.warnings.append(
                        f"{label}: image is {actual[0]} x {actual[1]} (W x H), the calibration of "
                        f"camera {cam} says {expected[0]} x {expected[1]}: frames cropped to the "
                        "calibrated size (right and bottom edges)"
                    )
                    break
                if actual != expected:
                    self.croppable = self.croppable or small
                    self.problems.append(
                        f"{label}: image is {actual[0]} x {actual[1]} (W x H) but the "
                        f"calibration of camera {cam} says {expected[0]} x {expected[1]}"
                    )
                    break  # one size message per camera is enough

    def check_masks(self, calibration: Calibration, cameras: list[str], frames: list[str]) -> None:
        """``masks/<cam>/``: known camera, known frame ids, decodable, calibration size."""
        folder = self.root / "masks"
        if not folder.is_dir():
            return
        known = set(frames)
        for sub in _visible(folder):
            rel = self.rel(sub)
            if not sub.is_dir():
                self.problems.append(f"{rel}: masks/ holds one folder per camera")
                continue
            if sub.name not in cameras:
                self.problems.append(f"{rel}: masks for camera {sub.name}, which has no frames")
                continue
            files = _image_files(sub, rel, self.problems)
            stray = _sort_ids(set(files) - known)
            if stray:
                self.problems.append(
                    f"{rel}: masks for frames not in the bundle: {_examples(stray)}"
                )
            present = [f for f in frames if f in files]
            if self.check_images == "none" or not present:
                continue
            chosen = present if self.check_images == "all" else present[:1]
            expected = calibration.camera(sub.name).size
            for frame in chosen:
                self._check_still(files[frame], expected, sub.name, "mask", decode="L")

    def check_backgrounds(self, calibration: Calibration, cameras: list[str]) -> None:
        """``backgrounds/<cam>.png``: known camera, decodable, calibration size."""
        folder = self.root / "backgrounds"
        if not folder.is_dir():
            return
        for path in _visible(folder):
            rel = self.rel(path)
            if not (path.is_file() and path.suffix.lower() in IMAGE_SUFFIXES):
                self.problems.append(f"{rel}: not an image ({', '.join(IMAGE_SUFFIXES)})")
                continue
            if path.stem not in cameras:
                self.problems.append(
                    f"{rel}: background for camera {path.stem}, which has no frames"
                )
                continue
            if self.check_images != "none":
                expected = calibration.camera(path.stem).size
                self._check_still(path, expected, path.stem, "background", decode="RGB")

    def _check_still(
        self, path: Path, expected: tuple[int, int], cam: str, what: str, decode: str
    ) -> None:
        rel = self.rel(path)
        try:
            image = _read_image(path, decode)
        except OSError as exc:
            self.problems.append(f"{rel}: unreadable or corrupt {what} ({exc})")
            return
        actual = (image.shape[1], image.shape[0])
        if actual != expected:
            self.problems.append(
                f"{rel}: {what} is {actual[0]} x {actual[1]} (W x H) but the calibration "
                f"of camera {cam} says {expected[0]} x {expected[1]}"
            )

    def templates(self) -> dict[str, Path]:
        folder = self.root / "templates"
        if not folder.is_dir():
            return {}
        found: dict[str, Path] = {}
        for path in _visible(folder):
            if path.is_file() and path.suffix.lower() in TEMPLATE_SUFFIXES:
                if path.stem in found:
                    self.problems.append(
                        f"templates/: person {path.stem} has two templates "
                        f"({found[path.stem].name}, {path.name})"
                    )
                    continue
                found[path.stem] = path
        return found


def load_bundle(
    path: Path | str,
    calibration: Calibration | None = None,
    *,
    check_images: str = "first",
    size_mismatch: str = "error",
) -> Bundle:
    """Validate the bundle folder ``path`` and return a Bundle that reads it lazily.

    calibration: used instead of the bundle's ``calibration.json`` when given.
    check_images: ``"first"`` decodes the first frame of every camera (and the first mask,
        and each background plate) and compares its size with the calibration; ``"all"``
        decodes every frame and mask (and counts video frames by decoding); ``"none"`` only
        lists files (with ``size_mismatch="crop"`` it still decodes each camera's first frame,
        to find the crops).
    size_mismatch: ``"error"`` refuses frames whose size is not the calibrated size;
        ``"crop"`` accepts frames at most MAX_CROP_PX wider / taller than calibrated and crops
        them at the right and bottom (pixel coordinates and intrinsics unchanged; the
        Bundle's ``crops`` and ``warnings`` say so). A refusal that "crop" would accept says
        so in the error's ``hint``.

    Raises BundleError listing every problem found: no calibration, cameras without a
    calibration entry or calibrated cameras without frames, frame sets or video frame counts
    that differ per camera, unreadable images, image or mask size != calibration size, a path
    that is not a bundle folder.
    """
    root = _bundle_root(path, check_images, size_mismatch)
    loader = _Loader(root, check_images, size_mismatch)
    cal = loader.calibration(calibration)
    if not (root / "cameras").is_dir():
        loader.problems.append(
            "not a bundle: no cameras/ folder (expected cameras/<cam>/<frame>.png or "
            "cameras/<cam>.mp4)"
        )
        raise BundleError(loader.problems, root)
    sources = loader.camera_sources()
    templates = loader.templates()
    if cal is None:
        raise BundleError(loader.problems, root)

    cameras = loader.match_cameras(cal, sources)
    loader.video_counts(cameras, sources)
    frames = loader.frame_ids(cameras, sources)
    loader.check_frames(cal, cameras, sources, frames)
    loader.check_masks(cal, cameras, frames)
    loader.check_backgrounds(cal, cameras)
    if loader.problems:
        _refuse(loader, sources, root)

    initial = root / INITIAL_POSES_FILE
    return Bundle(
        root=root,
        calibration=cal,
        cameras=cameras,
        frames=frames,
        templates=templates,
        has_ground_truth=(root / "ground_truth").is_dir(),
        initial_poses=initial if initial.is_file() else None,
        crops=dict(loader.crops),
        warnings=list(loader.warnings),
        _sources={c: sources[c] for c in cameras},
    )


def _bundle_root(path: Path | str, check_images: str, size_mismatch: str) -> Path:
    """The bundle folder ``path``, resolved, after checking the load options and that it is
    a folder (a zip is refused with a hint)."""
    if check_images not in CHECK_MODES:
        raise ValueError(f"check_images must be one of {CHECK_MODES}, got {check_images!r}")
    if size_mismatch not in SIZE_MISMATCH_MODES:
        raise ValueError(
            f"size_mismatch must be one of {SIZE_MISMATCH_MODES}, got {size_mismatch!r}"
        )
    root = Path(path).expanduser()
    if not root.exists():
        raise BundleError([f"{root}: no such folder"], root)
    if not root.is_dir():
        hint = " (a zip: unpack it first)" if root.suffix.lower() == ".zip" else ""
        raise BundleError([f"{root}: not a bundle folder{hint}"], root)
    return root.resolve()


def _refuse(loader: _Loader, sources: dict[str, _CameraFrames], root: Path) -> None:
    """Close the opened videos and raise BundleError with every problem the loader found,
    with a hint when size_mismatch="crop" would accept the frames."""
    for source in sources.values():
        if source.video is not None:
            source.video.close()
    hint = (
        f"hint: frames at most {MAX_CROP_PX} px larger than calibrated can be used with "
        "load_bundle(..., size_mismatch='crop'), which crops them to the calibrated size"
        if loader.croppable
        else None
    )
    raise BundleError(loader.problems, root, hint, croppable=loader.croppable)
