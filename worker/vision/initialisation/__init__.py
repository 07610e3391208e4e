"""Initialisation without a scan or a hand-placed pose: find the persons, size a
template for each, initialise their first-frame poses.

World frame: z up, floor z = 0, metres (``worker/vision/cameras.py``, ``worker/vision/body/human_skeleton.py``).
Interface between the modules (kept stable for ``first_pose.py`` / ``auto.py``):

``worker.vision.foreground`` (not part of this package; what it uses)
    ``temporal_background(bundle, cam, *, samples=25) -> (H, W, 3) uint8``: per pixel, the
    colour most of ``samples`` evenly spaced frames agree on (cached per bundle folder and
    camera). ``Foreground(bundle, FIND_SILHOUETTE_SETTINGS).by_camera(i) -> {cam: (H, W)
    bool}``: background subtraction against ``backgrounds/<cam>.png`` when present, else the
    temporal background.
``visual_hull.py``
    ``carve(cameras, masks, *, voxel_m=0.02, bounds=None) -> VisualHull`` (``points`` (N, 3)
    m, ``voxel_m``, ``origin``, ``indices``, ``bounds``): coarse-to-fine voxel carving; a voxel
    is kept when it projects onto the foreground in every view that sees it (``max_misses``
    views may disagree); bounds default to the floor area all cameras see, z in 0..2.3 m.
``find_persons.py``
    ``PersonCandidate(centre_xy (2,) m, height_m, points (M, 3) m, voxel_m)``;
    ``find_persons(cameras, masks, *, count=None) -> list[PersonCandidate]``: the hull split
    by k-means on the floor positions of its trunk voxels, the count estimated (1..4) when
    None; sorted by centre x, then y.
``sizing.py``
    ``size_template(candidate, cameras, masks, *, name="person") -> (BodyShape, BodyTemplate)``:
    stature from the hull's top, girth from its volume, ``human_template(shape, name)``.
``first_pose.py``, ``auto.py``, ``split.py``, ``canonical_poses.py``
    first-frame pose search and the ``persons: auto`` job integration (see those modules).

``cameras`` is a Calibration, a sequence of Camera or a name -> Camera mapping everywhere;
``masks`` maps camera names to (H, W) bool foreground of the calibrated size.
"""
