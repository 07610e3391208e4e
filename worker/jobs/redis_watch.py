"""Watching the service's Redis: is it answering, and, for the embedded server this process
started, restarting it from its append-only file when it died.

:class:`RedisWatch` is a daemon thread that PINGs Redis every ``interval_s`` seconds with a
short timeout and keeps the answer in ``available`` (the API server answers 503 at once
while it is False, instead of waiting on a dead connection). Given the EmbeddedRedis this
process owns, it also restarts a server that exited or was killed, on the same port and data
dir, so the AOF is reloaded and every client reconnects to the address it had.
"""

from __future__ import annotations

import logging
import threading
import time

import redis

from worker.jobs.embedded_redis import EmbeddedRedis, EmbeddedRedisError

log = logging.getLogger(__name__)

WATCH_INTERVAL_S = 0.2
"""Seconds between two checks (PING, and whether the owned server process still runs)."""

PING_TIMEOUT_S = 0.5
"""Connect and read timeout of one PING, seconds."""

RESTART_BACKOFF_S = 1.0
"""Seconds to wait after a failed restart of the owned server before the next attempt."""


class RedisWatch(threading.Thread):
    """Availability of the Redis at ``url`` (``available``), and supervision of ``owner``.

    url: the Redis to PING.
    owner: the embedded server this process started, restarted when its process is gone;
        None: only watched (a Redis run by someone else, or joined).
    interval_s: seconds between checks.
    """

    def __init__(
        self, url: str, owner: EmbeddedRedis | None = None, interval_s: float = WATCH_INTERVAL_S
    ) -> None:
        super().__init__(name="troupe-redis-watch", daemon=True)
        self.url, self.owner, self.interval_s = url, owner, interval_s
        self._client = redis.Redis.from_url(
            url, socket_timeout=PING_TIMEOUT_S, socket_connect_timeout=PING_TIMEOUT_S
        )
        self._available = threading.Event()
        self._halt = threading.Event()
        self.restarts = 0
        self.last_error: str | None = None
        self._checked = False

    @property
    def available(self) -> bool:
        """Whether the last check found Redis answering."""
        return self._available.is_set()

    def check(self) -> bool:
        """Restart the owned server if its process is gone, then PING; returns (and
        records) whether Redis answered."""
        if self.owner is not None and not self.owner.running() and not self._halt.is_set():
            self._restart()
        try:
            ok = bool(self._client.ping())
            self.last_error = None
        except redis.RedisError as exc:
            ok = False
            self.last_error = f"{type(exc).__name__}: {exc}"
        if self._checked and ok != self.available:
            log.warning("redis at %s %s", self.url, "answers again" if ok else "does not answer")
        self._checked = True
        if ok:
            self._available.set()
        else:
            self._available.clear()
        return ok

    def _restart(self) -> None:
        assert self.owner is not None
        self._available.clear()
        log.warning("embedded redis (port %s) is gone; restarting it from its AOF", self.owner.port)
        started = time.monotonic()
        try:
            self.owner.start()
        except EmbeddedRedisError as exc:
            log.error("embedded redis did not restart: %s", exc)
            self._halt.wait(RESTART_BACKOFF_S)
            return
        self.restarts += 1
        log.warning("embedded redis restarted in %.2f s", time.monotonic() - started)

    def run(self) -> None:
        while not self._halt.wait(self.interval_s):
            try:
                self.check()
            except Exception:  # noqa: BLE001 - the watch must outlive one bad check
                log.exception("redis watch: check failed")

    def stop(self) -> None:
        """End the thread (before the owned server is stopped, so it is not restarted)."""
        self._halt.set()
        if self.is_alive() and threading.current_thread() is not self:
            self.join(timeout=5.0 + self.interval_s)
        self._client.close()
