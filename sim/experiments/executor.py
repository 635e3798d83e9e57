"""The one execution path of the simulated experiments: independent tasks, here or on a cluster.

``sonarservo sweep`` and ``sonarservo tune`` hand a list of independent, picklable tasks to an
:class:`Executor`, which runs them

* in this process (``jobs`` 1, no scheduler),
* in ``jobs`` local worker processes (spawned, not forked: no fork of a process with threads),
* or on a **Dask distributed** cluster, through Dask's own ``distributed.Client(address)``
  (``--scheduler tcp://host:8786``). The workers there must import this same code (install
  the project on each worker host, as on this one); a function is sent by reference.

Results come back in the order of the tasks, whatever order they finish in, so a run's
output does not depend on where or in how many workers it ran: each task carries its own
seed. ``progress(done, total, index, result)`` is called in this process as each finishes.
"""
from __future__ import annotations

import concurrent.futures
import multiprocessing
from typing import Any, Callable, Sequence

Progress = Callable[[int, int, int, Any], None]

#: seconds to wait for a Dask scheduler to answer and to have at least one worker
CONNECT_TIMEOUT_S = 30.0


class ExecutorError(ValueError):
    """The execution back end cannot be used (e.g. no scheduler at the address); the message
    names the option (``--scheduler``, ``--jobs``)."""


class Executor:
    """Runs lists of independent tasks; a context manager holding its workers between lists.

    Parameters
    ----------
    jobs : int
        Local worker processes (1: in this process). Ignored with ``scheduler``. Workers are
        spawned, so a script that uses ``jobs > 1`` needs the ``if __name__ == "__main__":``
        guard, as for any :mod:`multiprocessing` program; ``sonarservo`` has it.
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:8786``), or anything
        ``distributed.Client`` accepts as its first argument.

    Examples
    --------
    >>> with Executor(jobs=2) as ex:                                # doctest: +SKIP
    ...     squares = ex.map(pow2, [1, 2, 3])
    """

    def __init__(self, jobs: int = 1, scheduler: Any | None = None) -> None:
        if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
            raise ExecutorError(f"--jobs: {jobs!r} must be a positive integer")
        self.jobs = jobs
        self.scheduler = scheduler
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None
        self._client: Any = None

    # ------------------------------------------------------------------ lifetime
    def __enter__(self) -> "Executor":
        if self.scheduler is not None:
            self._client = _dask_client(self.scheduler)
        elif self.jobs > 1:
            ctx = multiprocessing.get_context("spawn")
            self._pool = concurrent.futures.ProcessPoolExecutor(self.jobs, mp_context=ctx)
        return self

    def __exit__(self, exc_type: Any, *exc: Any) -> None:
        self.close(wait=exc_type is None)

    def close(self, wait: bool = True) -> None:
        """Stop the local workers (``wait``: for the running tasks to end), or disconnect from
        the scheduler (the cluster keeps running)."""
        if self._pool is not None:
            self._pool.shutdown(wait=wait, cancel_futures=True)
            self._pool = None
        if self._client is not None:
            self._client.close()
            self._client = None

    def describe(self) -> str:
        """E.g. "1 process", "2 local processes", "Dask at tcp://127.0.0.1:8786 (2 workers)"."""
        if self.scheduler is not None:
            n = self.workers()
            return f"Dask at {self.scheduler} ({n} worker{'s' if n != 1 else ''})"
        return "1 process" if self.jobs == 1 else f"{self.jobs} local processes"

    def workers(self) -> int:
        """How many tasks can run at once (Dask: the cluster's threads over all workers now)."""
        if self._client is not None:
            info = self._client.scheduler_info()
            return max(1, sum(w.get("nthreads", 1) for w in info.get("workers", {}).values()))
        return self.jobs

    # ------------------------------------------------------------------ work
    def map(self, fn: Callable[[Any], Any], tasks: Sequence[Any],
            progress: Progress | None = None) -> list:
        """``[fn(t) for t in tasks]``, run on this executor's workers.

        Parameters
        ----------
        fn : callable
            A module-level function (workers import it by name).
        tasks : sequence
            Picklable arguments, one call each.
        progress : callable, optional
            ``progress(done, total, index, result)`` in this process after each task, in the
            order they finish (``index`` is the task's position).

        Returns
        -------
        list
            The results in the order of ``tasks``. An exception in a task is raised here
            (the remaining tasks are cancelled).
        """
        tasks = list(tasks)
        if self._client is None and self._pool is None and (self.scheduler is not None or self.jobs > 1):
            raise RuntimeError("Executor.map outside 'with Executor(...)'")
        if self._client is not None:
            return _map_dask(self._client, fn, tasks, progress)
        if self._pool is None or len(tasks) <= 1:
            out = []
            for i, t in enumerate(tasks):
                out.append(fn(t))
                if progress:
                    progress(i + 1, len(tasks), i, out[-1])
            return out
        return _map_pool(self._pool, fn, tasks, progress)


def run_tasks(fn: Callable[[Any], Any], tasks: Sequence[Any], jobs: int = 1, scheduler: Any | None = None,
              progress: Progress | None = None) -> list:
    """One list of tasks on a fresh :class:`Executor` (see :meth:`Executor.map`)."""
    with Executor(jobs, scheduler) as ex:
        return ex.map(fn, tasks, progress)


def _map_pool(pool: concurrent.futures.ProcessPoolExecutor, fn: Callable, tasks: list,
              progress: Progress | None) -> list:
    out: list = [None] * len(tasks)
    futs = {pool.submit(fn, t): i for i, t in enumerate(tasks)}
    try:
        for n, fut in enumerate(concurrent.futures.as_completed(futs), 1):
            i = futs[fut]
            out[i] = fut.result()
            if progress:
                progress(n, len(tasks), i, out[i])
    except BaseException:
        for f in futs:
            f.cancel()
        raise
    return out


def _dask_client(address: Any) -> Any:
    """``distributed.Client(address)`` with at least one worker, or ExecutorError naming it."""
    try:
        from distributed import Client
    except ImportError as exc:  # a dependency of the project; only a broken install lacks it
        raise ExecutorError(f"--scheduler: Dask distributed is not installed ({exc})") from None
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ExecutorError(f"--scheduler: cannot connect to {address!r}: {exc}") from None
    try:
        client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
    except (TimeoutError, OSError) as exc:
        client.close()
        raise ExecutorError(f"--scheduler: {address!r} has no worker after {CONNECT_TIMEOUT_S:g} s ({exc})") from None
    return client


def _map_dask(client: Any, fn: Callable, tasks: list, progress: Progress | None) -> list:
    from distributed import as_completed

    out: list = [None] * len(tasks)
    # pure=False: every task runs (two equal tasks are still two runs), keys unique per call
    futs = client.map(fn, tasks, pure=False)
    index = {f.key: i for i, f in enumerate(futs)}
    try:
        for n, fut in enumerate(as_completed(futs, loop=client.loop), 1):
            i = index[fut.key]
            out[i] = fut.result()
            if progress:
                progress(n, len(tasks), i, out[i])
    except BaseException:
        client.cancel(futs)
        raise
    finally:
        del futs
    return out
