"""Algorithm 2's per-person loop in parallel processes: each person's Algorithm 1 state lives in
a long-lived worker process.

``PersonProcesses(n)`` starts n worker processes from a fork server (``multiprocessing``
"forkserver" context, never ``fork``: the parent runs Open3D's and OpenCV's thread pools, whose
locks a forked child could inherit held). Each worker owns the ``PersonTracker`` objects of the
persons given to it (round-robin over the workers); those hold Open3D renderers, the previous
frame's SIFT features and the autoregressive history, which never leave the worker.
``RemotePersonTracker`` is the parent's handle of one of them, with the interface
``SequenceTracker`` uses (``start``, ``step``, ``remember_pending``, ``state_arrays``,
``load_state``, ``theta``, ``vertices``, ``others``) plus ``submit(method, ...)``, which sends
a call without waiting so that the persons run at the same time.

Per call the parent sends the frame's images (C x (H, W, 3) uint8), the person's silhouettes and
occlusion masks (C x (H, W) bool) and the other persons' meshes (``others``, set like on a
``PersonTracker``); the worker answers the result plus the person's new theta (D,) and vertices
(V, 3), mirrored in the handle. The worker runs the same code on the same inputs with one BLAS
thread (as ``SequenceTracker.process`` does in-process), so the results equal the in-process
path's exactly (tests/test_tracking_parallel.py).

Shutdown: ``close()`` (or leaving the ``with`` block) asks every worker to exit and joins it,
terminating (then killing) one that does not answer within ``JOIN_TIMEOUT_S``; the workers are
daemonic and a finaliser closes them when the ``PersonProcesses`` is garbage-collected or the
interpreter exits, so no worker outlives its parent. An exception in a worker is raised in the
parent as ``PersonProcessError`` with the worker's traceback; a worker that died raises it too.
A worker whose parent was killed (SIGKILL: no finaliser runs) exits by itself within about a
second (``worker.vision.child_processes.exit_with``).
"""

from __future__ import annotations

import os
import time
import traceback
import weakref
from collections import deque
from collections.abc import Sequence
from multiprocessing import get_context
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from worker.vision.cameras import Camera
from worker.vision.tracking.settings import TrackingSettings

#: Seconds to wait for a worker to exit after the exit message (then terminate, then kill).
JOIN_TIMEOUT_S = 10.0
#: Calls a worker accepts (everything else is refused there).
METHODS = ("start", "step", "remember_pending", "state_arrays", "load_state")


class PersonProcessError(RuntimeError):
    """A person's worker process failed (its traceback is in the message) or died."""


# --------------------------------------------------------------------------- worker side
def _worker_main(
    conn: Connection,
    persons: dict[str, tuple[str, int]],
    cameras: list[Camera],
    settings: TrackingSettings,
    parent: int,
) -> None:
    """The worker loop: build the trackers of ``persons`` (pid -> (template path, person id)),
    then answer (pid, method, args, kwargs, others) messages until None arrives, the pipe
    closes, or process ``parent`` is gone."""
    from threadpoolctl import threadpool_limits

    from worker.vision.child_processes import exit_with
    from worker.vision.tracking.rig_dof import tracking_template
    from worker.vision.tracking.tracker import PersonTracker

    exit_with(parent)

    with threadpool_limits(limits=1, user_api="blas"):
        trackers = {}
        try:
            for pid, (path, person_id) in persons.items():
                template = tracking_template(path, pid, settings.rig)
                trackers[pid] = PersonTracker(template, cameras, settings, person_id=person_id)
            conn.send(("ok", {pid: (t.theta, t.vertices) for pid, t in trackers.items()}))
        except Exception:
            conn.send(("error", traceback.format_exc()))
            return
        while True:
            try:
                message = conn.recv()
            except EOFError:  # the parent went away
                return
            if message is None:
                return
            pid, method, args, kwargs, others = message
            try:
                tracker = trackers[pid]
                if method not in METHODS:
                    raise PersonProcessError(f"unknown call {method!r}")
                if others is not None:
                    tracker.others = others
                # Again per call: threadpoolctl limits only the BLAS libraries loaded so far,
                # and scipy's own OpenBLAS loads with the tracker's modules (unlimited, its
                # threads round differently from the parent's single thread).
                with threadpool_limits(limits=1, user_api="blas"):
                    value = getattr(tracker, method)(*args, **kwargs)
                conn.send(("ok", (value, tracker.theta, tracker.vertices)))
            except Exception:
                conn.send(("error", traceback.format_exc()))


# --------------------------------------------------------------------------- parent side
class _Worker:
    """One worker process and its pipe; answers come back in the order of the calls."""

    def __init__(self, ctx, persons, cameras, settings):
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(
            target=_worker_main,
            args=(child, persons, cameras, settings, os.getpid()),
            daemon=True,
            name=f"troupe-person-{'-'.join(persons)}",
        )
        self.process.start()
        child.close()
        self.order: deque[int] = deque()  # ids of the calls not answered yet
        self.answers: dict[int, tuple[str, Any]] = {}
        self.counter = 0

    def ready(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Wait for the worker's trackers: pid -> (theta (D,), vertices (V, 3)) at the start."""
        try:
            status, payload = self._receive()
        except PersonProcessError as exc:
            # The usual cause: a script without a main guard, which the forkserver's child
            # re-runs on import (Python's multiprocessing rule).
            raise PersonProcessError(
                f"{exc} while starting. If this runs from a Python script, put the call under "
                '`if __name__ == "__main__":`, or set tracking.processes = 1 (in-process)'
            ) from exc
        if status != "ok":
            raise PersonProcessError(f"person worker failed to start:\n{payload}")
        return payload

    def _receive(self):
        try:
            return self.conn.recv()
        except (EOFError, OSError) as exc:
            code = self.process.exitcode
            raise PersonProcessError(
                f"person worker {self.process.name} died (exit code {code})"
            ) from exc

    def send(self, message) -> int:
        # One call in flight per worker: a worker blocked writing a large answer (vertices)
        # reads nothing, so sending it a second person's frame (images) would wait forever.
        while self.order:
            self.answers[self.order.popleft()] = self._receive()
        self.counter += 1
        try:
            self.conn.send(message)
        except (BrokenPipeError, OSError) as exc:
            raise PersonProcessError(f"person worker {self.process.name} is gone") from exc
        self.order.append(self.counter)
        return self.counter

    def answer(self, call: int):
        while call not in self.answers:
            if not self.order:
                raise PersonProcessError(f"call {call} was never sent")
            self.answers[self.order.popleft()] = self._receive()
        status, payload = self.answers.pop(call)
        if status != "ok":
            raise PersonProcessError(f"person worker {self.process.name} failed:\n{payload}")
        return payload


def _shutdown(workers: list[_Worker]) -> None:
    """Ask every worker to exit, then join / terminate / kill it (also the finaliser)."""
    for w in workers:
        try:
            w.conn.send(None)
        except (BrokenPipeError, OSError):
            pass
    for w in workers:
        # Read (and drop) answers still on their way: a worker blocked on a full pipe would
        # not get to the exit message.
        deadline = time.monotonic() + JOIN_TIMEOUT_S
        while w.process.is_alive() and time.monotonic() < deadline:
            try:
                if w.conn.poll(0.05):
                    w.conn.recv()
            except (EOFError, OSError):
                w.process.join(JOIN_TIMEOUT_S)
                break
        if w.process.is_alive():
            w.process.terminate()
            w.process.join(JOIN_TIMEOUT_S)
        if w.process.is_alive():
            w.process.kill()
            w.process.join()
        w.conn.close()


class PendingCall:
    """A call sent to a person's worker; ``result()`` waits for its answer."""

    def __init__(self, handle: RemotePersonTracker, worker: _Worker, call: int):
        self._handle, self._worker, self._call = handle, worker, call

    def result(self):
        value, theta, vertices = self._worker.answer(self._call)
        self._handle._mirror(theta, vertices)
        return value


class RemotePersonTracker:
    """The parent's handle of one person's ``PersonTracker`` in a worker (module doc).

    template: the person's BodyTemplate (the parent's copy, for its skeleton and faces).
    theta (D,) and vertices (V, 3): the worker's values after the last answered call.
    others: the other persons' RenderMeshes, sent with the next call.
    """

    def __init__(self, worker: _Worker, pid: str, template, person_id: int, theta, vertices):
        self._worker = worker
        self.pid = pid
        self.template = template
        self.person_id = person_id
        self._theta = np.asarray(theta, dtype=np.float64)
        self._vertices = np.asarray(vertices, dtype=np.float64)
        self._others: list | None = None
        self._others_sent = True

    @property
    def theta(self) -> np.ndarray:
        return self._theta

    @property
    def vertices(self) -> np.ndarray:
        return self._vertices

    @vertices.setter
    def vertices(self, value: np.ndarray) -> None:  # as SequenceTracker.resume sets it
        self._vertices = np.asarray(value, dtype=np.float64)

    @property
    def others(self) -> list:
        return self._others or []

    @others.setter
    def others(self, meshes: list) -> None:
        self._others = list(meshes)
        self._others_sent = False

    def _mirror(self, theta, vertices) -> None:
        self._theta = np.asarray(theta, dtype=np.float64)
        self._vertices = np.asarray(vertices, dtype=np.float64)

    def submit(self, method: str, *args, **kwargs) -> PendingCall:
        """Send ``PersonTracker.<method>(*args, **kwargs)`` to the worker; do not wait."""
        if method not in METHODS:
            raise PersonProcessError(f"unknown call {method!r}; one of {METHODS}")
        others = None if self._others_sent else self._others
        call = self._worker.send((self.pid, method, args, kwargs, others))
        self._others_sent = True
        return PendingCall(self, self._worker, call)

    def start(self, images, silhouettes) -> None:
        return self.submit("start", images, silhouettes).result()

    def step(self, images, silhouettes, occluded=None, landmarks=None, *, remember: bool = True):
        return self.submit(
            "step", images, silhouettes, occluded, landmarks, remember=remember
        ).result()

    def remember_pending(self) -> None:
        return self.submit("remember_pending").result()

    def state_arrays(self) -> dict[str, np.ndarray]:
        return self.submit("state_arrays").result()

    def load_state(self, arrays, images, silhouettes) -> None:
        return self.submit("load_state", arrays, images, silhouettes).result()


class PersonProcesses:
    """n worker processes holding the persons' trackers (module doc).

    templates: pid -> (BodyTemplate, path of its glb file); the worker loads the file, the
    parent keeps the BodyTemplate. person_ids: pid -> label id (1..K). cameras, settings: as
    for ``PersonTracker``. processes: worker processes (at most one per person).
    ``trackers``: pid -> RemotePersonTracker, in the order of ``templates``.
    """

    def __init__(
        self,
        templates: dict[str, tuple[Any, str | Path]],
        person_ids: dict[str, int],
        cameras: Sequence[Camera],
        settings: TrackingSettings,
        processes: int,
    ):
        if processes < 1:
            raise ValueError(f"processes must be >= 1, got {processes}")
        ids = list(templates)
        n = min(int(processes), len(ids))
        groups = [ids[w::n] for w in range(n)]
        ctx = get_context("forkserver")
        self._workers: list[_Worker] = []
        self._finalizer = weakref.finalize(self, _shutdown, self._workers)
        try:
            for group in groups:
                persons = {pid: (str(templates[pid][1]), person_ids[pid]) for pid in group}
                self._workers.append(_Worker(ctx, persons, list(cameras), settings))
            initial = {}
            owner = {}
            for w, group in zip(self._workers, groups, strict=True):
                initial.update(w.ready())
                owner.update({pid: w for pid in group})
        except BaseException:
            self.close()
            raise
        self.trackers: dict[str, RemotePersonTracker] = {
            pid: RemotePersonTracker(
                owner[pid], pid, templates[pid][0], person_ids[pid], *initial[pid]
            )
            for pid in ids
        }

    @property
    def pids(self) -> list[int]:
        """Process ids of the workers (alive or not)."""
        return [w.process.pid for w in self._workers]

    def close(self) -> None:
        """Stop every worker (idempotent)."""
        self._finalizer()

    def __enter__(self) -> PersonProcesses:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
