"""Which pipeline a job runs, chosen by the job option ``pipeline``: the capture driver
(``worker.capture.driver.run_capture``, the default) or the foreground-only pass
(``worker.capture.foreground_pass``).

Both have the seam signature::

    run(job_dir, bundle_dir, *, persons, options, start_frame, checkpoint_dir, on_frame,
        should_stop, size_mismatch="error") -> dict   # result file names under
                                                      # job_dir/results; {} when stopped

``size_mismatch`` is the sequence's (``api.sequences.SizeMismatch``), for ``load_bundle``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

OPTION_PIPELINE = "pipeline"
"""Job option naming the pipeline: one of PIPELINES; absent: DEFAULT_PIPELINE."""

CAPTURE = "capture"
FOREGROUND = "foreground"
PIPELINES = (CAPTURE, FOREGROUND)
DEFAULT_PIPELINE = CAPTURE

#: pipeline -> (module, function); imported when a job runs, so that the server, which reads
#: only the names above, does not load the tracker.
_RUN = {
    CAPTURE: ("worker.capture.driver", "run_capture"),
    FOREGROUND: ("worker.capture.foreground_pass", "run_foreground_pass"),
}


def resolve_pipeline(name: str | None) -> Callable[..., dict]:
    """The run function of pipeline ``name`` (None: DEFAULT_PIPELINE).

    Raises ValueError for an unknown name."""
    name = DEFAULT_PIPELINE if name is None else name
    if name not in _RUN:
        raise ValueError(f"unknown pipeline {name!r}; expected one of {PIPELINES}")
    module, function = _RUN[name]
    return getattr(importlib.import_module(module), function)
