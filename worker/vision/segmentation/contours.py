"""Contour labelling of paper Sec. 5.3: boundary pixels between persons go to the nearer person.

"After having labeled each pixel in the input images (Fig. 1(c)), we assign boundary pixels of
the segmented regions to the correct person (Fig. 1(d)). There are two types of boundary pixels
to be assigned. The first type of pixels lies on the boundary between a person and the
background, which can be easily assigned to the correct person."
"Boundary pixels in regions where two or more persons overlap get the label of the person whose
boundary region is closest to the camera. To this end, we evaluate the depth values of the
projected models in a neighborhood of the boundary pixel and take the label with the lowest
average depth."

Here a boundary pixel between persons is a pixel labelled k > 0 with an 8-neighbour labelled
m > 0, m != k. Its candidates are the person labels of its 3 x 3 neighbourhood; for each the
depth of that person's previous model rendered alone (``ViewPrior.depth``) is averaged over the
(2 radius + 1)^2 window around the pixel, where the model covers it, and the candidate with the
lowest average wins (candidates whose model does not reach the window are skipped; with none
left the label stays).

The result is a contour map (what each person's tracking matches its model contour to, Sec.
4.1.1), not a change of the pixel labels: a boundary pixel of the occluded person stays labelled
with that person (relabelling the band would move 1 px of every occluded edge to the wrong
person), but as a contour pixel it belongs to the occluder, whose silhouette edge it is.
"""

from __future__ import annotations

import cv2
import numpy as np

from worker.vision.segmentation.state import SegmentationError, expect_shape


def _shifted_neighbours(labels: np.ndarray, connectivity: int):
    """Yield (H, W) arrays of each neighbour's label (0 outside the image)."""
    offsets = [(0, 1), (0, -1), (1, 0), (-1, 0)]
    if connectivity == 8:
        offsets += [(1, 1), (1, -1), (-1, 1), (-1, -1)]
    padded = np.pad(labels, 1)
    h, w = labels.shape
    for dy, dx in offsets:
        yield padded[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]


def person_boundaries(labels: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels labelled k > 0 with an 8-neighbour labelled m > 0, m != k."""
    labels = np.asarray(labels)
    if labels.ndim != 2:
        raise expect_shape("person_boundaries labels", labels.shape, "(H, W)")
    out = np.zeros(labels.shape, dtype=bool)
    for nb in _shifted_neighbours(labels, 8):
        out |= (labels > 0) & (nb > 0) & (nb != labels)
    return out


def window_mean_depth(depth: np.ndarray, radius: int) -> np.ndarray:
    """Mean of the finite depths over the (2 radius + 1)^2 window of every pixel.

    depth: (H, W) float32 metres, inf where the model does not cover the pixel.
    Returns (H, W) float32 metres, inf where the window holds no finite depth.
    """
    finite = np.isfinite(depth)
    size = (2 * radius + 1, 2 * radius + 1)
    values = np.where(finite, depth, 0.0).astype(np.float32)
    sums = cv2.boxFilter(values, -1, size, normalize=False, borderType=cv2.BORDER_CONSTANT)
    counts = cv2.boxFilter(
        finite.astype(np.float32), -1, size, normalize=False, borderType=cv2.BORDER_CONSTANT
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(counts > 0.5, sums / np.maximum(counts, 1.0), np.inf).astype(np.float32)


def label_contours(
    labels: np.ndarray, depths: np.ndarray, person_ids: np.ndarray, radius: int
) -> np.ndarray:
    """The contour map of a person labelling (module doc).

    labels: (H, W) uint8 person labels (0 = background). depths: (K, H, W) float32 metres, the
    depth of each person's model rendered alone (inf where not covered), in ``person_ids``
    order. person_ids: (K,) person ids 1..255. radius: half side of the averaging window, px.
    Returns contours (H, W) uint8: on every outline pixel the person it belongs to (the
    pixel's own person next to the background; the nearest candidate on a boundary between
    persons), 0 elsewhere. The labels themselves are not changed.
    """
    labels = np.asarray(labels)
    person_ids = np.asarray(person_ids, dtype=np.int64)
    if labels.ndim != 2:
        raise expect_shape("label_contours labels", labels.shape, "(H, W)")
    expected = (len(person_ids),) + labels.shape
    if depths.shape != expected:
        raise expect_shape("label_contours depths", depths.shape, str(expected))
    if person_ids.size and (person_ids.min() < 1 or person_ids.max() > 255):
        raise SegmentationError(f"label_contours: person ids must be 1..255, got {person_ids}")
    # mean[r] = windowed mean depth of the person in row r; row K (no person) is inf.
    k = len(person_ids)
    mean = np.full((k + 1,) + labels.shape, np.inf, dtype=np.float32)
    for i in range(k):
        mean[i] = window_mean_depth(depths[i], radius)
    lut = np.full(256, k, dtype=np.int64)
    lut[person_ids] = np.arange(k)

    contours = np.zeros(labels.shape, dtype=np.uint8)
    against_bg = np.zeros(labels.shape, dtype=bool)
    for nb in _shifted_neighbours(labels, 4):
        against_bg |= (labels > 0) & (nb == 0)
    contours[against_bg] = labels[against_bg]

    boundary = person_boundaries(labels)
    if np.any(boundary):
        ys, xs = np.nonzero(boundary)
        best_depth = np.full(ys.shape, np.inf, dtype=np.float32)
        best_label = labels[ys, xs].copy()
        padded = np.pad(labels, 1)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                cand = padded[ys + 1 + dy, xs + 1 + dx]
                d = mean[lut[cand], ys, xs]
                better = (cand > 0) & (d < best_depth)
                best_depth = np.where(better, d, best_depth)
                best_label = np.where(better, cand, best_label)
        contours[ys, xs] = best_label
    return contours
