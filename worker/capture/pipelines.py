"""Which pipeline a job runs: the capture pipeline (``worker.capture.driver.run_capture``) or the
stand-in foreground pass, chosen by the job option ``pipeline``.

Both have the seam signature::

    run(job_dir, bundle_dir, *, persons, options, start_frame, checkpoint_dir, on_frame,
        should_stop, size_mismatch="error") -> dict   # result file names under
                                                      # job_dir/results; {} when stopped

``size_mismatch`` is the sequence's (``api.sequences.SizeMismatch``), for ``load_bundle``.
"""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable

OPTION_PIPELINE = "pipeline"
"""Job option naming the pipeline: one of PIPELINES; absent: DEFAULT_PIPELINE."""

CAPTURE = "capture"
FOREGROUND = "foreground"
PIPELINES = (CAPTURE, FOREGROUND)


class PipelineUnavailable(RuntimeError):
    """The named pipeline is not installed in this worker."""


def capture_available() -> bool:
    """Whether ``worker.capture.driver`` exists (it is being written alongside this package)."""
    return importlib.util.find_spec("worker.capture.driver") is not None


def default_pipeline() -> str:
    """``capture`` once ``worker.capture.driver`` exists, the foreground pass until then."""
    return CAPTURE if capture_available() else FOREGROUND


def resolve_pipeline(name: str | None) -> Callable[..., dict]:
    """The run function of pipeline ``name`` (None: :func:`default_pipeline`).

    Raises ValueError for an unknown name and PipelineUnavailable when ``capture`` is asked
    for but ``worker.capture.driver`` does not exist. An import error inside an existing
    ``worker.capture.driver`` propagates (it must not silently fall back).
    """
    name = default_pipeline() if name is None else name
    if name == CAPTURE:
        if not capture_available():
            raise PipelineUnavailable("the capture pipeline (worker.capture.driver) is not installed")
        return importlib.import_module("worker.capture.driver").run_capture
    if name == FOREGROUND:
        from worker.capture.foreground_pass import run_foreground_pass

        return run_foreground_pass
    raise ValueError(f"unknown pipeline {name!r}; expected one of {PIPELINES}")
