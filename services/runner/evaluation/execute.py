"""Running episodes on Dask (``distributed``).

By default a ``LocalCluster`` on this machine: one worker process per ``--workers``, one
thread each, scheduler and workers bound to 127.0.0.1, the dashboard off (or on
127.0.0.1 with ``dashboard=True``). With ``--scheduler tcp://HOST:PORT`` the same tasks
go to an existing cluster whose workers have semnav installed and see the output
directory at the same path (a shared file system).

A task is a batch of episodes run one after another by one worker on stacks of its own
(free loopback ports, its own supervisor, Zenoh router and ports): one stack per set of
services (the planner on or off), started once and reset over the wire (Reset/1) before
each episode (:mod:`services.runner.shared`), which gives the trajectory of a fresh stack
without its start-up; after an episode that ends in ``error`` its stack is replaced. With
``reuse=False`` every episode starts a stack of its own. A finished episode leaves ``episode.json``
in its folder, so a batch that is retried (its worker was lost: Dask reschedules it on
another worker, up to ``retries`` times) skips the episodes already done, and each
finished row is also put on a Dask queue at once, for the progress line.
"""

from __future__ import annotations

import contextlib
import os
import socket
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import asdict
from pathlib import Path
from typing import Any

from services.runner.evaluation.episodes import Episode, error_row
from services.runner.evaluation.running import done_row, guard, run_episode
from services.runner.shared import SharedStack
from services.runner.stack import available_services, stack_services

Row = dict[str, Any]
STACK_READY_TIMEOUT = 120.0
"""s of wall time a shared stack may take to come up (the services' imports, loaded)"""


class StackPool:
    """The shared stacks of one task: one per set of services, started on first use."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.stacks: dict[tuple[str, ...], SharedStack] = {}
        self.started = 0

    def for_episode(self, ep: Episode) -> SharedStack:
        """The running stack for ``ep``'s services (started, and guarded, if need be)."""
        names = stack_services(ep.run_settings(), available_services())
        stack = self.stacks.get(names)
        if stack is None:
            self.started += 1
            stack = SharedStack(self.fresh_directory(), names, STACK_READY_TIMEOUT)
            try:
                stack.start()
            except Exception:
                stack.stop()
                raise
            if stack.stack is not None and stack.stack.proc is not None:
                guard(stack.stack.proc.pid)
            self.stacks[names] = stack
        return stack

    def fresh_directory(self) -> Path:
        """A new folder ``<pid>-<unique>`` for one stack's files, in :attr:`directory`.

        Made atomically, so that no two stacks share one: a worker runs many tasks (a
        pool each) one after another, and a worker with several threads runs them at once.
        """
        self.directory.mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(prefix=f"{os.getpid()}-", dir=self.directory))

    def discard(self, stack: SharedStack) -> None:
        """Stop ``stack`` (its episode failed); the next episode gets a fresh one."""
        for k, v in list(self.stacks.items()):
            if v is stack:
                del self.stacks[k]
        stack.stop()

    def close(self) -> None:
        """Stop every stack."""
        for stack in self.stacks.values():
            stack.stop()
        self.stacks.clear()


def _run_on(pool: StackPool | None, ep: Episode, worker: str) -> Row:
    """``ep`` on a stack of the pool (a fresh one without a pool)."""
    if pool is None:
        return run_episode(ep, worker)
    try:
        shared = pool.for_episode(ep)
    except Exception as exc:  # the stack did not come up: this episode is lost
        return error_row(ep, f"shared stack: {type(exc).__name__}: {exc}"[:300])
    row = run_episode(ep, worker, shared)
    if row.get("end_reason") == "error":
        pool.discard(shared)
    return row


def _pool(batch: list[Episode], reuse: bool) -> StackPool | None:
    return StackPool(Path(batch[0].out).parent.parent / "stacks") if reuse and batch else None


def run_batch(
    batch: list[dict[str, Any]], queue_name: str | None = None, reuse: bool = True
) -> list[Row]:
    """A Dask task: run each episode (``Episode`` as a dict) unless it is done already."""
    worker = f"{socket.gethostname()}:{os.getpid()}"
    queue = None
    if queue_name is not None:
        with contextlib.suppress(ValueError, ImportError):  # not inside a Dask worker
            from distributed import Queue

            queue = Queue(queue_name)
    episodes = [Episode(**d) for d in batch]
    pool = _pool([e for e in episodes if done_row(e) is None], reuse)
    rows = []
    try:
        for ep in episodes:
            row = done_row(ep) or _run_on(pool, ep, worker)
            rows.append(row)
            if queue is not None:
                queue.put(row)
    finally:
        if pool is not None:
            pool.close()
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


def run_serial(episodes: list[Episode], on_row: Callable[[Row], None], reuse: bool = True) -> None:
    """Run the episodes in this process, one after another (no Dask).

    In this process, one after another (no Dask; ``--workers 1`` without a scheduler
    uses the LocalCluster all the same, this is for tests of the bookkeeping).
    """
    worker = f"{socket.gethostname()}:{os.getpid()}"
    pool = _pool([e for e in episodes if done_row(e) is None], reuse)
    try:
        for ep in episodes:
            on_row(done_row(ep) or _run_on(pool, ep, worker))
    finally:
        if pool is not None:
            pool.close()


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
    reuse: bool = True,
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
                reuse,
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
