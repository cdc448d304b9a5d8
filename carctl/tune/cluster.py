"""Dask workers: a :class:`~distributed.LocalCluster` on loopback, or an existing scheduler.

A trial is one Dask task; Dask places it on a free worker, and the study's storage is what
the workers share (each task loads the study, asks for a trial, drives it and tells the
result). So one machine or fifty run the same code, and there is no pool or queue of our
own.
"""

from __future__ import annotations

import contextlib
import logging
import signal
from collections.abc import Iterator
from contextlib import contextmanager

from distributed import Client, LocalCluster, WorkerPlugin

from carctl.errors import UsageError


class IgnoreInterrupt(WorkerPlugin):
    """Ctrl-C in the terminal reaches every process of the group; the workers leave it to
    the command, which stops them in order (the trial under way fails cleanly first)."""

    name = "carctl-ignore-sigint"

    def setup(self, worker: object) -> None:
        # Outside the main thread of a worker process there is nothing to guard.
        with contextlib.suppress(ValueError):
            signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextmanager
def connect(workers: int, address: str | None = None) -> Iterator[Client]:
    """A client on ``address`` (``tcp://HOST:8786``) or on ``workers`` local processes
    listening on 127.0.0.1 only, without the dashboard."""
    if address:
        try:
            client = Client(address, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise UsageError("--cluster", address, f"no Dask scheduler answers: {exc}") from None
        try:
            yield client
        finally:
            client.close()
        return
    if workers < 1:
        raise UsageError("--workers", str(workers), "must be at least 1")
    cluster = LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
        # The scheduler's HTTP server (health routes) still starts: on loopback too.
        scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
        silence_logs=logging.ERROR,
    )
    client = Client(cluster)
    try:
        client.register_plugin(IgnoreInterrupt())
        yield client
    finally:
        client.close()
        cluster.close()


def slots(client: Client) -> int:
    """Tasks the cluster runs at once (its worker threads)."""
    return max(1, sum(client.nthreads().values()))
