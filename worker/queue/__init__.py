"""The job queue: RQ tasks on Redis (JSON payloads, never pickle), the worker entry point,
the embedded Redis server, job state and progress in Redis, per-frame checkpoints, lease
heartbeats and the reaper that re-enqueues the jobs of lost workers.

The vision pipeline stays a library (``worker.capture.driver``); this package is the thin layer
that runs it from the queue.
"""
