"""Where the tasks of a sweep run: here, on a local process pool, or on a Dask cluster.

Each backend has ``imap_unordered(fn, items)``, yielding ``fn(item)`` as each finishes, and
``close()``. Tasks are deterministic (seeded) and carry their index, so the order in which
they finish does not change the sweep's rows. At most a few tasks per worker are in flight,
so that an interrupted sweep stops soon and a long one does not queue all its tasks at once.
"""
from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from collections import deque
from functools import partial
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

#: Tasks in flight per worker: enough to keep each busy while a result travels back.
IN_FLIGHT_PER_WORKER = 3
#: Modules every pool worker imports before its first task: the sweep and its numerics, and
#: numpy's own lazily imported submodules the first simulation would import in each worker.
WORKER_PRELOAD = ('adl_slew.tools.sweep', 'numpy.random', 'numpy.fft')
#: Thread counts of the numerical libraries in pool workers unless set already: one per
#: process, as Dask's nanny sets them, since a pool already has a process per core and BLAS
#: threads that spin-wait on a shared machine slow the small matrices of a run down severalfold.
WORKER_ENVIRON = {'OMP_NUM_THREADS': '1', 'MKL_NUM_THREADS': '1', 'OPENBLAS_NUM_THREADS': '1'}
#: How often a pool worker checks that the sweep that started it still runs [s].
PARENT_POLL_S = 1.0
#: How long to wait for a Dask scheduler to answer [s].
CONNECT_TIMEOUT_S = 10.0
#: A Dask task carries up to this many sweep tasks (:func:`dask_batch_size`): each Dask task
#: costs the scheduler, the client and the worker ~2-3 ms of CPU, a sweep task (one plant
#: and seed, every controller) 30-60 ms; on two cores a LocalCluster of two workers went
#: from 0.87x the pool to 1.0x with 4 (`scripts/bench_sweep.py`, 2026-12-22).
DASK_BATCH_MAX = 4
#: ... while every worker still gets at least this many Dask tasks of the sweep.
DASK_BATCHES_PER_WORKER = 4


def local_cores() -> int:
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


class SerialBackend:
    """Every task in this process, in order."""

    name = 'serial'
    workers = 1

    def imap_unordered(self, fn, items):
        for item in items:
            yield fn(item)

    def close(self) -> None:
        pass


class PoolBackend:
    """A local ``ProcessPoolExecutor``.

    Workers come from a fork server that has imported the sweep module, so they start in
    milliseconds and never inherit the threads of the parent (a Dask client, a progress
    display), which a plain fork could deadlock on.

    Parameters
    ----------
    workers : int
        Worker processes (default: every local core).
    """

    name = 'pool'

    def __init__(self, workers: int | None = None):
        self.workers = local_cores() if workers is None else int(workers)
        if self.workers < 1:
            raise ValueError(f'--workers = {self.workers} is out of range; allowed range '
                             '[1, inf)')
        self._context = multiprocessing.get_context('forkserver')

    def _start_server(self) -> None:
        """Start the fork server (once per process) with :data:`WORKER_ENVIRON`."""
        from multiprocessing import forkserver

        self._context.set_forkserver_preload(list(WORKER_PRELOAD))
        saved = {name: os.environ.get(name) for name in WORKER_ENVIRON}
        for name, value in WORKER_ENVIRON.items():
            os.environ.setdefault(name, value)
        try:
            forkserver.ensure_running()
        finally:
            for name, value in saved.items():
                if value is None:
                    os.environ.pop(name, None)

    def imap_unordered(self, fn, items):
        self._start_server()
        pool = ProcessPoolExecutor(self.workers, mp_context=self._context,
                                   initializer=_init_worker, initargs=(os.getpid(),))
        try:
            yield from _bounded(pool.submit, fn, items, self.workers, _done_first)
        finally:
            # On an interrupt: wait only for the tasks running now (one per worker).
            pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        pass


def _init_worker(parent_pid: int) -> None:
    """Pool worker set-up: Ctrl-C is the sweep's to handle (it stops the pool), and the worker
    ends when the sweep's process is gone (killed), instead of waiting for tasks forever."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while True:
            time.sleep(PARENT_POLL_S)
            try:
                os.kill(parent_pid, 0)
            except ProcessLookupError:
                os._exit(1)
    threading.Thread(target=watch, name='adl-slew-parent-watch', daemon=True).start()


def _done_first(futures):
    done, _ = wait(futures, return_when=FIRST_COMPLETED)
    return done


def _bounded(submit, fn, items, workers: int, wait_some):
    """Submit ``fn(item)`` with at most ``IN_FLIGHT_PER_WORKER * workers`` in flight and
    yield the results as they finish; on an early exit (an interrupt, an error) the ones not
    started are cancelled."""
    pending = deque(items)
    running = set()
    limit = IN_FLIGHT_PER_WORKER * max(1, workers)
    try:
        while pending or running:
            while pending and len(running) < limit:
                running.add(submit(fn, pending.popleft()))
            for future in wait_some(running):
                running.discard(future)
                yield future.result()
    finally:
        for future in running:
            future.cancel()


def dask_batch_size(n_items: int, workers: int) -> int:
    """Sweep tasks per Dask task: up to :data:`DASK_BATCH_MAX`, with at least
    :data:`DASK_BATCHES_PER_WORKER` Dask tasks per worker (1 for a small sweep)."""
    return max(1, min(DASK_BATCH_MAX, n_items // (DASK_BATCHES_PER_WORKER * max(1, workers))))


def run_batch(fn, items: list) -> list:
    """``[fn(item) for item in items]``: one Dask task of several sweep tasks."""
    return [fn(item) for item in items]


class DaskBackend:
    """A Dask cluster (``dask.distributed``): every worker of the scheduler at ``address``.

    The workers must be able to import ``adl_slew`` (the same version) and, with
    ``--record``, write to the recording directory.

    Parameters
    ----------
    address : str or None
        Scheduler address, e.g. ``tcp://127.0.0.1:8786``.
    client : distributed.Client or None
        An existing client instead of ``address`` (kept open by :meth:`close`).
    """

    name = 'dask'

    def __init__(self, address: str | None = None, client=None):
        if client is None:
            try:
                from distributed import Client
            except ImportError:
                raise ValueError(f'--scheduler {address!r} needs dask.distributed; install '
                                 "it with pip install 'dask[distributed]'") from None
            try:
                client = Client(address, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError, ValueError, TypeError) as exc:
                raise ValueError(f'--scheduler {address!r}: no Dask scheduler answered '
                                 f'({type(exc).__name__}: {exc}); allowed: the address of a '
                                 'running scheduler, e.g. tcp://127.0.0.1:8786') from None
            self._own = True
        else:
            self._own = False
        self.client = client
        self.address = client.scheduler.address

    @property
    def workers(self) -> int:
        """Worker threads of the cluster now."""
        return max(1, sum(self.client.nthreads().values()))

    def imap_unordered(self, fn, items):
        """``fn(item)`` for each item, as they finish, several items per Dask task
        (:func:`dask_batch_size`; a batch's results come together)."""
        from distributed import wait as dask_wait

        def wait_some(futures):
            return dask_wait(list(futures), return_when='FIRST_COMPLETED').done

        # pure=False: every task is run, never taken from a result the cluster holds for an
        # equal-looking call of an earlier sweep.
        def submit(f, item):
            return self.client.submit(f, item, pure=False)
        items = list(items)
        workers = self.workers
        size = dask_batch_size(len(items), workers)
        batches = [items[i:i + size] for i in range(0, len(items), size)]
        for results in _bounded(submit, partial(run_batch, fn), batches, workers, wait_some):
            yield from results

    def close(self) -> None:
        if self._own:
            self.client.close()


def make_backend(workers: int | None = None, scheduler: str | None = None):
    """The backend of ``adl-slew sweep``: Dask with a scheduler address, serial with one
    worker, else a process pool on ``workers`` (default every local) cores."""
    if scheduler is not None:
        if workers is not None:
            raise ValueError(f'--workers = {workers} with --scheduler {scheduler!r}: allowed '
                             'one of them (the cluster has its own workers)')
        return DaskBackend(scheduler)
    if workers is not None and workers < 1:
        raise ValueError(f'--workers = {workers} is out of range; allowed range [1, inf)')
    if workers == 1 or (workers is None and local_cores() == 1):
        return SerialBackend()
    return PoolBackend(workers)
