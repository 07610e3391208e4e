"""The body-part labels b_k^j of the segmentation: one per body part j of every person k.

The shape prior (eq. (22)) and the appearance models (eq. (16)-(17)) are indexed by these
labels; the MRF (eq. (12)) labels pixels by person. Label ``offsets[k] + j`` is part j of the
k-th person given (person id ``person_ids[k]``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from worker.vision.segmentation.state import PersonState, SegmentationError


@dataclass(frozen=True, eq=False)
class LabelSpace:
    """Index of the labels b_k^j.

    person_ids: (K,) int64 person ids (1..255), in the order of the persons given.
    offsets: (K + 1,) int64; the k-th person's parts are labels offsets[k] .. offsets[k+1] - 1.
    """

    person_ids: np.ndarray
    offsets: np.ndarray

    def __post_init__(self) -> None:
        ids = np.asarray(self.person_ids, dtype=np.int64)
        offsets = np.asarray(self.offsets, dtype=np.int64)
        if offsets.shape != (ids.shape[0] + 1,) or offsets[0] != 0 or np.any(np.diff(offsets) < 1):
            raise SegmentationError(
                f"LabelSpace: offsets {offsets.tolist()} do not fit {ids.shape[0]} persons"
            )
        object.__setattr__(self, "person_ids", ids)
        object.__setattr__(self, "offsets", offsets)

    @classmethod
    def of(cls, persons: Sequence[PersonState]) -> LabelSpace:
        """The labels of ``persons``: each person's template parts, in order."""
        counts = [p.n_parts for p in persons]
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        return cls(np.array([p.person_id for p in persons], dtype=np.int64), offsets)

    @property
    def n_labels(self) -> int:
        """L: number of labels (parts of all persons)."""
        return int(self.offsets[-1])

    @property
    def n_persons(self) -> int:
        """K: number of persons."""
        return int(self.person_ids.shape[0])

    @property
    def label_person(self) -> np.ndarray:
        """(L,) int64 person id of every label."""
        return np.repeat(self.person_ids, np.diff(self.offsets))

    @property
    def label_part(self) -> np.ndarray:
        """(L,) int64 part index (within its person) of every label."""
        return np.concatenate([np.arange(n) for n in np.diff(self.offsets)]).astype(np.int64)

    @property
    def label_person_index(self) -> np.ndarray:
        """(L,) int64 position (0..K-1) of every label's person in ``person_ids``."""
        return np.repeat(np.arange(self.n_persons), np.diff(self.offsets))

    def person_labels(self, k: int) -> slice:
        """Labels of the k-th person (position k in ``person_ids``)."""
        return slice(int(self.offsets[k]), int(self.offsets[k + 1]))

    def same_as(self, other: LabelSpace) -> bool:
        """True when both index the same persons and part counts."""
        return np.array_equal(self.person_ids, other.person_ids) and np.array_equal(
            self.offsets, other.offsets
        )
