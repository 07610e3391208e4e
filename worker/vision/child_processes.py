"""Lifetime of worker processes started from a fork server: they end with their caller.

Used by the segmentation view pool (worker.vision.segmentation.segment.view_pool) and the per-person
tracking processes (worker.vision.tracking.person_process).
"""

from __future__ import annotations

import os
import threading
import time

#: How often a worker checks that the process that started it still exists, seconds.
PARENT_POLL_S = 1.0


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity where the system tells it)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def process_exists(pid: int) -> bool:
    """Whether process ``pid`` exists and has not exited (a zombie, exited but not yet reaped
    by its parent, counts as gone; Linux /proc tells, elsewhere only the signal test)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, another user's
        return True
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            state = f.read().rsplit(b")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True
    return state not in (b"Z", b"X")


def exit_with(pid: int) -> None:
    """Start a daemon thread that ends this process (``os._exit``) once process ``pid`` no
    longer exists. Workers started from a fork server are its children, not the caller's, so
    neither the parent-death signal nor a closed pipe reaches an idle one."""

    def watch() -> None:
        while True:
            time.sleep(PARENT_POLL_S)
            if not process_exists(pid):
                os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()
