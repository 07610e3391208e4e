"""Multi-person segmentation (paper Sec. 5, Algorithm 2 before the per-person tracking).

Every foreground pixel of every view is given to a person, fusing per-part appearance and a 3D
shape prior from the previous frame's poses in an MRF:

* ``state``: PersonState, a person at the previous frame (template, pose, surface).
* ``appearance``: RGB Gaussian mixtures per body part, eq. (16)-(17).
* ``shape_prior``: pose samples rendered with all persons' parts, eq. (18)-(23), Sec. 5.2.2;
  ``proxy`` (decimated render meshes), ``prior_view`` (the per-view result), ``labels``.
* ``mrf``: eq. (12)-(14) solved by alpha-expansion (PyMaxflow).
* ``contours``: Sec. 5.3, outline pixels between persons to the nearer one.
* ``segment``: ``segment_view`` / ``segment_frame``, the per-view driver and the frame driver.
* ``evaluate``: labelling accuracy (Sec. 6.2.2) and identity swaps.
* ``ground_truth``: PersonStates of a synthetic bundle's frame (tests, benchmarks, eval).
* ``settings``: SegmentationSettings, every parameter with its unit.

Nothing is imported here, so that worker processes that only segment views do not load the
renderer (Open3D).
"""
