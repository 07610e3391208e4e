"""BlazePose's landmark model (``pose_landmark_full.tflite``): crop, landmarks, soft mask.

The conventions are those of MediaPipe's published landmark graphs
(``pose_landmark_by_roi_cpu.pbtxt``, ``pose_landmarks_to_roi.pbtxt``) and model card:

* **Input**: the ROI (:class:`~worker.vision.learned.roi.Roi`, rotated square) cropped by an
  affine warp to 256x256, RGB mapped to [0, 1], the image's border replicated. When the ROI is
  more than twice the crop's size the region is first shrunk by box averaging, so the warp
  does not alias.
* **Landmarks**: 195 values = 39 x (x, y, z, visibility, presence); x, y in crop px of the
  256^2 input (0 at the left/top edge), z on the same scale (relative depth, the hips near 0,
  smaller is nearer the camera). Visibility and presence are logits: ``sigmoid(v)``.
  Landmarks 0-32 are the body (MediaPipe's BlazePose topology, :data:`LANDMARK_NAMES`), 33 and
  34 the alignment points (hip centre and body-circle point) that give the next frame's ROI.
  A crop point at normalised ``(x, y) / 256`` lies at ``Roi.normalised_to_image`` in the image.
* **Heatmap refinement** (``RefineLandmarksFromHeatmapCalculator``, kernel 7, min confidence
  0.5): in the 64x64x39 heatmap, the 7x7 window around each landmark's cell; when the largest
  ``sigmoid(heatmap)`` there is >= 0.5, x, y become the ``sigmoid(heatmap)``-weighted mean of
  the window's cell indices over the heatmap's size (``col / 64``, as MediaPipe decodes it:
  cell ``col`` stands for normalised ``col / 64``, not its centre ``(col + 0.5) / 64``).
* **Pose presence**: the 1x1 output, a probability that the ROI holds a person.
* **Segmentation**: the 256x256 output holds logits of "person" over the crop;
  ``sigmoid`` gives the soft mask, warped back into the image by the crop's affine map
  (zero outside the ROI).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from worker.vision.learned.detector import sigmoid
from worker.vision.learned.imaging import compose, integer_shrink
from worker.vision.learned.roi import DEFAULT_SCALE, Roi
from worker.vision.learned.runtime import TfliteModel

INPUT_SIZE = 256
NUM_OUTPUT_LANDMARKS = 39
NUM_LANDMARKS = 33
ALIGNMENT_LANDMARKS = (33, 34)
HEATMAP_KERNEL = 7
HEATMAP_MIN_CONFIDENCE = 0.5
#: The pasted mask is 0 outside the box of the crop's pixels with at least this value.
MASK_FLOOR = 1e-3
#: Shrink the ROI region before the warp when it is more than this many times the crop.
MAX_WARP_SHRINK = 2.0

#: The 33 body landmarks, in the model's order.
LANDMARK_NAMES: tuple[str, ...] = (
    "nose",
    "left_eye_inner",
    "left_eye",
    "left_eye_outer",
    "right_eye_inner",
    "right_eye",
    "right_eye_outer",
    "left_ear",
    "right_ear",
    "mouth_left",
    "mouth_right",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_pinky",
    "right_pinky",
    "left_index",
    "right_index",
    "left_thumb",
    "right_thumb",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
    "left_heel",
    "right_heel",
    "left_foot_index",
    "right_foot_index",
)
LANDMARK_INDEX: dict[str, int] = {name: i for i, name in enumerate(LANDMARK_NAMES)}

#: Each landmark's other-side twin (the nose is its own): BlazePose's labels of a person seen
#: from behind are sometimes mirrored.
SIDE_SWAP: tuple[int, ...] = tuple(
    LANDMARK_INDEX[n.replace("left", "@").replace("right", "left").replace("@", "right")]
    for n in LANDMARK_NAMES
)


def swapped_sides(values: np.ndarray) -> np.ndarray:
    """Per-landmark values (33, ...) with left and right exchanged."""
    return np.asarray(values)[list(SIDE_SWAP)]


@dataclass(frozen=True, eq=False)
class PersonEvidence:
    """The landmark model's result for one person in one view, in full-image px.

    ``landmarks`` (33, 2) px; ``depth`` (33,) relative depth in px units; ``visibility`` and
    ``presence`` (33,) in [0, 1]; ``score`` the pose presence in [0, 1]; ``alignment`` (2, 2)
    px, the hip centre and body-circle point; ``mask_crop`` (256, 256) float32 in [0, 1], the
    soft mask over the ROI's crop; ``image_size`` (width, height) px.
    """

    roi: Roi
    landmarks: np.ndarray
    depth: np.ndarray
    visibility: np.ndarray
    presence: np.ndarray
    score: float
    alignment: np.ndarray
    mask_crop: np.ndarray = field(repr=False)
    image_size: tuple[int, int]

    def next_roi(self, scale: float = DEFAULT_SCALE) -> Roi:
        """The ROI for the next frame from this frame's alignment landmarks (no detector)."""
        return Roi.from_alignment(self.alignment[0], self.alignment[1], scale=scale)

    def mask_region(self) -> tuple[tuple[int, int, int, int], np.ndarray] | None:
        """The soft mask where it can be non-zero: ``((x0, y0, x1, y1), values)`` with values
        float32 of shape (y1 - y0, x1 - x0); None when the mask is empty in the image.

        Only the part of the ROI where the crop's mask reaches :data:`MASK_FLOOR` is pasted
        (its bounding box, one crop pixel wider); the rest of the image is 0.
        """
        rows = np.flatnonzero((self.mask_crop >= MASK_FLOOR).any(axis=1))
        cols = np.flatnonzero((self.mask_crop >= MASK_FLOOR).any(axis=0))
        if rows.size == 0:
            return None
        to_image = self.roi.crop_to_image(INPUT_SIZE)
        corners = np.array(
            [[cols[0], rows[0]], [cols[-1], rows[0]], [cols[-1], rows[-1]], [cols[0], rows[-1]]],
            dtype=np.float64,
        ) + np.array([[-1.5, -1.5], [1.5, -1.5], [1.5, 1.5], [-1.5, 1.5]])
        image_corners = corners @ to_image[:, :2].T + to_image[:, 2]
        width, height = self.image_size
        x0, y0 = np.maximum(np.floor(image_corners.min(axis=0)), 0).astype(int)
        x1, y1 = np.minimum(np.ceil(image_corners.max(axis=0)) + 1, (width, height)).astype(int)
        if x0 >= x1 or y0 >= y1:
            return None
        to_image[:, 2] -= (x0, y0)
        region = cv2.warpAffine(
            self.mask_crop,
            to_image,
            (int(x1 - x0), int(y1 - y0)),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0.0,
        )
        return (int(x0), int(y0), int(x1), int(y1)), region

    @property
    def mask(self) -> np.ndarray:
        """The soft mask pasted into the full image, float32 (height, width) in [0, 1].

        Pasted on first access and kept; every access returns the same array.
        """
        # functools.cached_property (3.11) holds one lock for all instances, which would
        # serialise the pool's pastes; dict.setdefault keeps the first paste instead
        found = self.__dict__.get("_mask")
        if found is None:
            found = self.__dict__.setdefault("_mask", self._paste())
        return found

    def _paste(self) -> np.ndarray:
        width, height = self.image_size
        full = np.zeros((height, width), dtype=np.float32)
        found = self.mask_region()
        if found is not None:
            (x0, y0, x1, y1), region = found
            full[y0:y1, x0:x1] = region
        return full

    def landmark(self, name: str) -> np.ndarray:
        """One body landmark by MediaPipe's name, px, shape (2,)."""
        return self.landmarks[LANDMARK_INDEX[name]]


def crop(image: np.ndarray, roi: Roi, size: int = INPUT_SIZE) -> np.ndarray:
    """The ROI warped to a ``size``^2 crop (uint8, RGB as the image), border replicated.

    When the ROI is more than twice the crop's size, its region is first shrunk by an integer
    factor with box averaging: ``cv2.warpAffine`` samples bilinearly and would alias.
    """
    to_image = roi.crop_to_image(size)
    shrink = roi.size / size
    height, width = image.shape[:2]
    bounds = roi.bounds(width, height) if shrink > MAX_WARP_SHRINK else None
    if bounds is not None:
        x0, y0, x1, y1 = bounds
        image, to_small = integer_shrink(image[y0:y1, x0:x1], shrink)
        to_small[:, 2] -= to_small[:, :2] @ (x0, y0)
        to_image = compose(to_small, to_image)
    return cv2.warpAffine(
        image,
        to_image,
        (size, size),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )


def refine_with_heatmap(xy: np.ndarray, heatmap: np.ndarray) -> np.ndarray:
    """Landmarks ``xy`` normalised to the crop (n, 2) refined with ``heatmap`` logits
    (h, w, n); returns the refined normalised (n, 2)."""
    h, w, n = heatmap.shape
    r = HEATMAP_KERNEL // 2
    out = xy.copy()
    for k in range(n):
        col, row = int(xy[k, 0] * w), int(xy[k, 1] * h)
        r0, r1, c0, c1 = max(row - r, 0), min(row + r + 1, h), max(col - r, 0), min(col + r + 1, w)
        if r0 >= r1 or c0 >= c1:
            continue
        window = sigmoid(heatmap[r0:r1, c0:c1, k].astype(np.float64))
        if window.max() < HEATMAP_MIN_CONFIDENCE:
            continue
        rows, cols = np.mgrid[r0:r1, c0:c1]
        total = window.sum()
        out[k] = ((window * cols).sum() / total / w, (window * rows).sum() / total / h)
    return out


class PoseLandmarker:
    """The landmark model on one ROI of one image (RGB uint8 in, :class:`PersonEvidence` out)."""

    def __init__(self, model: TfliteModel, heatmap_refinement: bool = True) -> None:
        if model.input_shape != (1, INPUT_SIZE, INPUT_SIZE, 3):
            raise ValueError(f"{model.path.name}: input {model.input_shape}, not a pose landmarker")
        self.model = model
        self.heatmap_refinement = heatmap_refinement
        self._landmarks = model.output_named_by_shape((NUM_OUTPUT_LANDMARKS * 5,))
        self._presence = model.output_named_by_shape((1, 1))
        self._segmentation = model.output_named_by_shape((INPUT_SIZE, INPUT_SIZE, 1))
        self._heatmap = model.output_named_by_shape((64, 64, NUM_OUTPUT_LANDMARKS))

    def __call__(self, image: np.ndarray, roi: Roi) -> PersonEvidence:
        """Landmarks and soft mask of the person in ``roi`` of ``image`` ((h, w, 3) RGB uint8)."""
        tensor = crop(image, roi).astype(np.float32)[None] * (1.0 / 255.0)
        out = self.model(tensor)
        raw = out[self._landmarks].reshape(NUM_OUTPUT_LANDMARKS, 5).astype(np.float64)
        xy = raw[:, :2] / INPUT_SIZE
        if self.heatmap_refinement:
            xy = refine_with_heatmap(xy, out[self._heatmap][0])
        points = roi.normalised_to_image(xy)
        height, width = image.shape[:2]
        return PersonEvidence(
            roi=roi,
            landmarks=points[:NUM_LANDMARKS],
            depth=raw[:NUM_LANDMARKS, 2] * (roi.size / INPUT_SIZE),
            visibility=sigmoid(raw[:NUM_LANDMARKS, 3]),
            presence=sigmoid(raw[:NUM_LANDMARKS, 4]),
            score=float(np.ravel(out[self._presence])[0]),
            alignment=points[list(ALIGNMENT_LANDMARKS)],
            mask_crop=sigmoid(out[self._segmentation][0, :, :, 0]).astype(np.float32),
            image_size=(width, height),
        )
