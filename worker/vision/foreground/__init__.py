"""Foreground extraction (paper Sec. 3): given masks, learned person masks, plates, the temporal
background.

``Foreground`` (source.py) is the interface: a frame in, the foreground per camera out.
``subtraction.py`` is Sec. 3's background subtraction, ``background.py`` the plate or the
temporal background, ``learned_masks.py`` the persons' learned masks (``worker.vision.learned``)
and their fusion with the subtraction, ``quick.py`` a cheap difference for the foreground-only
pipeline, ``settings.py`` the thresholds.
"""

from worker.vision.foreground.settings import FIND_SILHOUETTE_SETTINGS, SilhouetteSettings
from worker.vision.foreground.source import Foreground

__all__ = ["FIND_SILHOUETTE_SETTINGS", "Foreground", "SilhouetteSettings"]
