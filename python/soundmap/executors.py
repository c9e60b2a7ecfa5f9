"""Where independent jobs run: a local process pool or a Dask cluster (issue #19).

An :class:`Executor` runs a picklable top-level function on a list of picklable items (paths,
configs, plain dicts: never bound C++ objects) and yields the results, either as they complete
(:meth:`Executor.as_completed`, with the item's index, an exception standing for the result of
a job that raised or whose worker died) or in the items' order (:meth:`Executor.map`). Every
worker pins BLAS/OpenMP to one thread (:func:`pin_threads`): the parallelism is the workers.

* :class:`SerialExecutor`: every job in this process, one after the other (the serial path of
  ``soundmap data prepare --workers 1``, and a reference for the others' results).
* :class:`LocalExecutor`: the standard library's ``concurrent.futures.ProcessPoolExecutor``
  (spawned processes, so no thread pool of the parent is inherited half-initialised).
* :class:`DaskExecutor`: ``dask.distributed``; a ``LocalCluster`` of ``workers`` one-thread
  worker processes, or an existing cluster at ``address`` (or ``DASK_SCHEDULER_ADDRESS``).
  Needs the ``batch`` extra (``pip install 'soundmap[batch]'``).

Use either as a context manager: leaving it shuts the pool or the client (and a cluster it
started) down.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from soundmap.errors import InputError

#: Environment variables that cap the threads of BLAS / OpenMP / numexpr in a worker.
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
               "BLIS_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")


def pin_threads() -> None:
    """One BLAS / OpenMP thread in this process: the environment for libraries loaded later,
    threadpoolctl for those already loaded."""
    for var in THREAD_VARS:
        os.environ[var] = "1"
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # the environment variables still hold for what loads later
        return
    threadpool_limits(1)


class Executor:
    """Runs ``fn(item)`` for every item; see the module docstring."""

    name = "executor"
    workers = 1

    def as_completed(self, fn: Callable[[Any], Any], items: Sequence[Any]
                     ) -> Iterator[tuple[int, Any]]:
        raise NotImplementedError

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> Iterator[Any]:
        """The results in the items' order (a job's exception is raised when its turn comes)."""
        done: dict[int, Any] = {}
        nxt = 0
        for i, r in self.as_completed(fn, items):
            done[i] = r
            while nxt in done:
                r = done.pop(nxt)
                if isinstance(r, BaseException):
                    raise r
                yield r
                nxt += 1

    def close(self) -> None:
        pass

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def describe(self) -> str:
        return f"{self.name}, {self.workers} worker(s)"


class SerialExecutor(Executor):
    """Every job in this process, in the items' order (no pool, no pinning)."""

    name = "serial"

    def as_completed(self, fn, items):
        for i, item in enumerate(items):
            try:
                r = fn(item)
            except Exception as e:  # the job's own error, as a pool reports it
                r = e
            yield i, r

    def describe(self) -> str:
        return "serial (this process)"


class WorkerDied(RuntimeError):
    """The process running a job ended before the job did (killed, out of memory, ...)."""


class LocalExecutor(Executor):
    """A pool of ``workers`` local processes (``concurrent.futures``)."""

    name = "local"

    def __init__(self, workers: int = 2) -> None:
        if workers < 1:
            raise InputError(f"--workers must be >= 1, got {workers}")
        self.workers = workers
        self._pool = None

    def _get_pool(self):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        if self._pool is None:
            self._pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"),
                                             initializer=pin_threads)
        return self._pool

    def pids(self) -> list[int]:
        """The worker processes' ids (those started so far)."""
        pool = self._pool
        return sorted(getattr(pool, "_processes", None) or {}) if pool is not None else []

    def as_completed(self, fn, items):
        from concurrent.futures import as_completed
        from concurrent.futures.process import BrokenProcessPool

        pool = self._get_pool()
        futures = {pool.submit(fn, item): i for i, item in enumerate(items)}
        for fut in as_completed(futures):
            i = futures[fut]
            try:
                yield i, fut.result()
            except BrokenProcessPool as e:
                yield i, WorkerDied(f"a worker process died ({e})")
            except Exception as e:  # the job's own error, recorded by the caller
                yield i, e

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def _need_dask():
    try:
        import distributed
    except ImportError as e:
        raise InputError("--executor dask needs dask.distributed: install the batch extra, "
                         "pip install 'soundmap[batch]' (tools/setup.sh installs it)") from e
    return distributed


class DaskExecutor(Executor):
    """``dask.distributed``: an existing scheduler at ``address`` (else the
    ``DASK_SCHEDULER_ADDRESS`` environment variable), else a LocalCluster of ``workers``
    single-threaded worker processes started here and closed with the executor."""

    name = "dask"

    def __init__(self, address: str | None = None, workers: int = 2) -> None:
        distributed = _need_dask()
        address = address or os.environ.get("DASK_SCHEDULER_ADDRESS") or None
        self.cluster = None
        if address is None:
            if workers < 1:
                raise InputError(f"--workers must be >= 1, got {workers}")
            # The nanny sets OMP/MKL/OPENBLAS_NUM_THREADS=1 in each worker before it starts;
            # pin_threads() in every job holds it for any other pool.
            self.cluster = distributed.LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True,
                dashboard_address=":0", silence_logs=40)
            self.client = distributed.Client(self.cluster)
            self.address = self.cluster.scheduler_address
        else:
            try:
                self.client = distributed.Client(address, timeout=30)
            except OSError as e:
                raise InputError(f"no Dask scheduler answers at {address} ({e}); start one "
                                 "with `dask scheduler` or leave --address out for a local "
                                 "cluster") from e
            self.address = address
        self.workers = len(self.client.scheduler_info().get("workers", {})) or workers

    def as_completed(self, fn, items):
        from distributed import as_completed

        futures = self.client.map(_pinned, [fn] * len(items), list(items), pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        for fut in as_completed(futures):
            i = index[fut.key]
            try:
                yield i, fut.result()
            except Exception as e:  # KilledWorker, or the job's own error
                if type(e).__name__ == "KilledWorker":
                    yield i, WorkerDied(f"its Dask worker died ({e})")
                else:
                    yield i, e
            fut.release()

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def describe(self) -> str:
        where = "LocalCluster" if self.cluster is not None else self.address
        return f"dask ({where}), {self.workers} worker(s)"


def _pinned(fn: Callable[[Any], Any], item: Any) -> Any:
    pin_threads()
    return fn(item)


def make_executor(kind: str, *, workers: int = 2, address: str | None = None) -> Executor:
    """The executor named on the command line (``local`` or ``dask``)."""
    if kind == "local":
        if address:
            raise InputError("--address needs --executor dask")
        return LocalExecutor(workers)
    if kind == "dask":
        return DaskExecutor(address, workers)
    raise InputError(f"--executor must be local or dask, got {kind!r}")
