"""Run BLAS on one thread around the segmentation's many tiny linear-algebra calls.

EM on 3-D colours (scikit-learn solves 3 x 3 triangular systems thousands of times), 4 x 4
transform stacks and small inverses all call OpenBLAS, which spreads even a 3 x 3 solve over
its threads, which next to Open3D's ray-casting threads makes them many times slower
(docs/notes/segmentation.md). The controller (threadpoolctl) is built once per process (it scans the loaded libraries).
"""

from __future__ import annotations

from threadpoolctl import ThreadpoolController

_CONTROLLER: ThreadpoolController | None = None


def single_threaded_blas():
    """Context manager limiting BLAS libraries to one thread (other thread pools untouched)."""
    global _CONTROLLER
    if _CONTROLLER is None:
        # scipy ships its own OpenBLAS, loaded with scipy.linalg: load it before the scan, or
        # it keeps its default threads (which round differently from one thread).
        import scipy.linalg  # noqa: F401

        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER.limit(limits=1, user_api="blas")
