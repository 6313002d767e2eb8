"""Running episodes on Dask (``distributed``).

By default a ``LocalCluster`` on this machine: one worker process per ``--workers``, one
thread each, scheduler and workers bound to 127.0.0.1, the dashboard off (or on
127.0.0.1 with ``dashboard=True``). With ``--scheduler tcp://HOST:PORT`` the same tasks
go to an existing cluster whose workers have semnav installed and see the output
directory at the same path (a shared file system).

A task is a batch of episodes run one after another by one worker; every episode starts
its own stack on free loopback ports under its own supervisor (so its Zenoh router, its
namespace of keys, and its ports are its own). A finished episode leaves ``episode.json``
in its folder, so a batch that is retried (its worker was lost: Dask reschedules it on
another worker, up to ``retries`` times) skips the episodes already done, and each
finished row is also put on a Dask queue at once, for the progress line.
"""

from __future__ import annotations

import contextlib
import os
import socket
from collections.abc import Callable, Iterator
from dataclasses import asdict
from typing import Any

from services.runner.evaluation.episodes import Episode, error_row
from services.runner.evaluation.running import done_row, run_episode

Row = dict[str, Any]


def run_batch(batch: list[dict[str, Any]], queue_name: str | None = None) -> list[Row]:
    """A Dask task: run each episode (``Episode`` as a dict) unless it is done already."""
    worker = f"{socket.gethostname()}:{os.getpid()}"
    queue = None
    if queue_name is not None:
        with contextlib.suppress(ValueError, ImportError):  # not inside a Dask worker
            from distributed import Queue

            queue = Queue(queue_name)
    rows = []
    for d in batch:
        ep = Episode(**d)
        row = done_row(ep) or run_episode(ep, worker)
        rows.append(row)
        if queue is not None:
            queue.put(row)
    return rows


def batches(episodes: list[Episode], workers: int, size: int = 0) -> list[list[Episode]]:
    """Split the episodes into tasks of ``size``, or 2 per worker.

    Split into tasks: ``size`` each, or evenly into 2 per worker (at least 1 each), in
    plan order, interleaved so that each task mixes families (similar durations).
    """
    if not episodes:
        return []
    n = -(-len(episodes) // size) if size > 0 else min(len(episodes), 2 * workers)
    return [episodes[i::n] for i in range(n)]


def run_serial(episodes: list[Episode], on_row: Callable[[Row], None]) -> None:
    """Run the episodes in this process, one after another (no Dask).

    In this process, one after another (no Dask; ``--workers 1`` without a scheduler
    uses the LocalCluster all the same, this is for tests of the bookkeeping).
    """
    for ep in episodes:
        on_row(done_row(ep) or run_episode(ep, f"{socket.gethostname()}:{os.getpid()}"))


@contextlib.contextmanager
def dask_client(workers: int, scheduler: str | None, dashboard: bool) -> Iterator[Any]:
    """A client of the given scheduler, or of a LocalCluster on 127.0.0.1."""
    import dask
    from distributed import Client, LocalCluster

    # dask sends no telemetry. The scheduler always serves HTTP (health, metrics; the
    # dashboard only if asked): on a free loopback port, never a fixed 8787
    with dask.config.set(
        {
            "distributed.scheduler.allowed-failures": 3,
            "distributed.worker.daemon": False,
            "distributed.admin.system-monitor.gil.enabled": False,
        }
    ):
        if scheduler is not None:
            client = Client(scheduler, timeout="30s")
            try:
                yield client
            finally:
                client.close()
            return
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            scheduler_port=0,
            dashboard_address="127.0.0.1:0",
            scheduler_kwargs={"dashboard": dashboard},
            worker_dashboard_address=None,
            memory_limit=0,
            silence_logs=40,
        )
        client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
            cluster.close()


def run_dask(
    episodes: list[Episode],
    workers: int,
    scheduler: str | None,
    dashboard: bool,
    batch_size: int,
    retries: int,
    on_row: Callable[[Row], None],
    on_client: Callable[[Any], None] | None = None,
) -> None:
    """Run every episode on Dask; ``on_row`` gets each row as it is done.

    Run every episode on Dask; ``on_row`` gets each row as soon as it is done (from
    the queue) and again from the task's result (callers deduplicate by episode). A task
    that fails for good (its workers kept dying) gives ``error`` rows for the episodes of
    its batch that had not finished.
    """
    import uuid

    from distributed import Queue, wait

    with dask_client(workers, scheduler, dashboard) as client:
        if on_client is not None:
            on_client(client)
        n_workers = max(1, len(client.scheduler_info(n_workers=-1)["workers"]))
        queue_name = f"semnav-eval-{uuid.uuid4().hex}"
        queue = Queue(queue_name, client=client)
        tasks = batches(episodes, n_workers, batch_size)
        futures = {
            client.submit(
                run_batch,
                [asdict(e) for e in b],
                queue_name,
                retries=retries,
                pure=False,
                key=f"batch-{i}-{queue_name}",
            ): b
            for i, b in enumerate(tasks)
        }
        remaining = set(futures)

        def drain() -> None:
            with contextlib.suppress(TimeoutError, OSError):
                for row in queue.get(batch=True) or []:
                    on_row(row)

        while remaining:
            with contextlib.suppress(TimeoutError):
                wait(list(remaining), timeout=1.0, return_when="FIRST_COMPLETED")
            drain()
            for f in [f for f in remaining if f.done()]:
                remaining.discard(f)
                try:
                    rows = f.result()
                except Exception as exc:  # e.g. KilledWorker: retries used up
                    rows = [
                        done_row(e) or error_row(e, f"task lost: {type(exc).__name__}: {exc}"[:300])
                        for e in futures[f]
                    ]
                for row in rows:
                    on_row(row)
        drain()
