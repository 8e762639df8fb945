"""Where independent tasks run: in this process (serial) or on a Dask cluster.

The one place that talks to Dask (an optional dependency, ``pip install terragp[dask]``: it is
imported only when a cluster is asked for). A *scheduler* is

* ``None`` or ``"serial"``: every task runs here, one after the other (the default; no Dask);
* ``"local"`` or ``"local:N"``: a ``dask.distributed.LocalCluster`` of this machine, ``N``
  worker processes (default 2) of one thread each, started for the call and closed after it;
* ``"tcp://HOST:PORT"`` (or ``tls://``): the scheduler of a running cluster
  (``dask scheduler`` on one host, ``dask worker tcp://HOST:PORT`` on the others;
  docs/scale-out.md), reached through a ``dask.distributed.Client``;
* a ``dask.distributed.Client`` the caller made (used as it is, never closed here);
* a :class:`TaskRunner` (so that a function passes its own runner to the functions it calls).

Every task is a module-level function of picklable arguments that derives all of its randomness
from the seed it is given, never from the order in which tasks run: a cluster gives exactly the
serial result. Each task runs with at most ``blas_threads`` BLAS threads
(:func:`terragp._threads.limit_blas_threads`, counted across the threads of a worker so that the
first task in sets the cap and the last one out lifts it).

* :func:`check_scheduler`: validate a scheduler (the CLI's ``--scheduler``);
* :func:`task_runner`: a context manager giving a :class:`TaskRunner`;
* :meth:`TaskRunner.map`: run ``fn(*args, **shared)`` for each ``args``, results in order.
"""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from terragp._progress import progress_bar, progress_enabled
from terragp._threads import limit_blas_threads
from terragp.errors import InputError

__all__ = ["DASK_MISSING", "SCHEDULER_HELP", "TaskRunner", "check_scheduler", "task_runner"]

#: Worker processes of ``"local"`` when no ``:N`` is given.
DEFAULT_LOCAL_WORKERS = 2
#: What the CLI's ``--scheduler`` says of its values.
SCHEDULER_HELP = ("where the independent fits run: serial (default, this process), local[:N] "
                  "(a Dask LocalCluster of N worker processes, default 2, one thread each) or "
                  "tcp://HOST:PORT (a running Dask scheduler); needs pip install terragp[dask] "
                  "except for serial")
#: The error when Dask is asked for but not installed.
DASK_MISSING = ("a Dask scheduler needs dask.distributed: pip install 'terragp[dask]' (or run "
                "without --scheduler for the serial run)")

_ADDRESS = re.compile(r"^(tcp|tls)://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.\-]+):(\d{1,5})$")
_LOCAL = re.compile(r"^local(?::(\d{1,3}))?$")


def check_scheduler(scheduler: Any) -> Any:
    """``scheduler`` in its canonical form, or an :class:`~terragp.errors.InputError`.

    Parameters
    ----------
    scheduler : None, str, dask.distributed.Client or TaskRunner
        See the module's docstring.

    Returns
    -------
    None, str, Client or TaskRunner
        ``None`` for the serial run (``None`` or ``"serial"``), ``"local:N"`` for a local
        cluster, the address for a cluster's scheduler, anything else as given.

    Raises
    ------
    InputError
        A string that is none of the accepted forms, ``local:0``, a port outside 1..65535, or
        a cluster asked for where Dask is not installed.
    """
    if scheduler is None or isinstance(scheduler, TaskRunner):
        return scheduler
    if not isinstance(scheduler, str):
        if hasattr(scheduler, "submit") and hasattr(scheduler, "gather"):  # a Client
            return scheduler
        raise InputError(f"scheduler must be None, 'serial', 'local[:N]', 'tcp://HOST:PORT' or "
                         f"a dask.distributed.Client, got {type(scheduler).__name__}")
    s = scheduler.strip()
    if s in ("", "serial"):
        return None
    m = _LOCAL.match(s)
    if m:
        n = int(m.group(1)) if m.group(1) else DEFAULT_LOCAL_WORKERS
        if not 1 <= n <= 256:
            raise InputError(f"scheduler {scheduler!r}: a local cluster needs 1 to 256 workers")
        _require_dask()
        return f"local:{n}"
    m = _ADDRESS.match(s)
    if m:
        if not 1 <= int(m.group(3)) <= 65535:
            raise InputError(f"scheduler {scheduler!r}: port {m.group(3)} is not in 1..65535")
        _require_dask()
        return s
    raise InputError(f"unknown scheduler {scheduler!r}; expected serial, local, local:N or "
                     "tcp://HOST:PORT (the address a 'dask scheduler' prints)")


def _require_dask() -> None:
    """An :class:`~terragp.errors.InputError` unless ``dask.distributed`` imports."""
    try:
        import distributed  # noqa: F401  (only whether it imports)
    except ImportError as e:
        raise InputError(DASK_MISSING) from e


# --------------------------------------------------------------------------- BLAS in workers

_blas_lock = threading.Lock()
_blas_depth = 0
_blas_ctx: Any = None


def _enter_blas(n: int | None) -> None:
    global _blas_depth, _blas_ctx
    with _blas_lock:
        if _blas_depth == 0 and n is not None:
            _blas_ctx = limit_blas_threads(n)
            _blas_ctx.__enter__()
        _blas_depth += 1


def _exit_blas() -> None:
    global _blas_depth, _blas_ctx
    with _blas_lock:
        _blas_depth -= 1
        if _blas_depth == 0 and _blas_ctx is not None:
            ctx, _blas_ctx = _blas_ctx, None
            ctx.__exit__(None, None, None)


def _run_task(fn: Callable[..., Any], blas_threads: int | None, args: tuple,
              kwargs: dict) -> Any:
    """One task on a worker: ``fn(*args, **kwargs)`` under the BLAS cap."""
    _enter_blas(blas_threads)
    try:
        return fn(*args, **kwargs)
    finally:
        _exit_blas()


# --------------------------------------------------------------------------- the runner

class TaskRunner:
    """Runs lists of independent tasks here or on a Dask client.

    Made by :func:`task_runner`; ``client`` is ``None`` for the serial run.

    Attributes
    ----------
    client : dask.distributed.Client or None
    blas_threads : int or None
        BLAS threads of each task (None: the library default).
    description : str
        ``"serial"``, ``"local:N"`` or the scheduler's address (what a report records).
    """

    def __init__(self, client: Any = None, blas_threads: int | None = 1,
                 description: str = "serial") -> None:
        self.client = client
        self.blas_threads = blas_threads
        self.description = description

    @property
    def parallel(self) -> bool:
        """Whether tasks run on a Dask cluster."""
        return self.client is not None

    @property
    def n_slots(self) -> int:
        """Tasks that can run at once: 1 here, the workers' threads on a cluster."""
        if self.client is None:
            return 1
        return max(1, int(sum(self.client.nthreads().values())))

    def chunk_size(self, n_items: int, per_slot: int = 8) -> int:
        """Items per task when ``n_items`` small items are cut into tasks: 1 here; on a cluster
        about ``per_slot`` tasks per slot, so that each task is long next to Dask's round trip
        (about a millisecond on an idle machine, far more on a loaded one) while every worker
        still gets several."""
        if self.client is None or n_items <= 0:
            return 1
        return max(1, n_items // (per_slot * self.n_slots))

    def map(self, fn: Callable[..., Any], tasks: Sequence[tuple], shared: dict | None = None,
            desc: str | None = None, unit: str = "task") -> list:
        """``[fn(*args, **shared) for args in tasks]``, wherever the tasks run.

        Parameters
        ----------
        fn : callable
            A module-level function (a cluster pickles it by name: its module must be
            importable on every worker).
        tasks : sequence of tuple
            The positional arguments of each task.
        shared : dict, optional
            Keyword arguments common to every task (large arrays: on a cluster they are sent
            to each worker once, not once per task).
        desc : str, optional
            A progress bar's label (drawn where :func:`terragp._progress.progress_enabled`).
        unit : str

        Returns
        -------
        list
            The results, in the order of ``tasks``. A task's exception is raised here.
        """
        shared = dict(shared or {})
        tasks = list(tasks)
        bar = (progress_bar(len(tasks), desc, unit=unit)
               if desc is not None and progress_enabled() and tasks else None)
        try:
            if self.client is None:
                out = []
                for args in tasks:
                    out.append(_run_task(fn, self.blas_threads, tuple(args), shared))
                    if bar is not None:
                        bar.update(1)
                return out
            return self._map_dask(fn, tasks, shared, bar)
        finally:
            if bar is not None:
                bar.close()

    def _map_dask(self, fn: Callable[..., Any], tasks: list, shared: dict, bar: Any) -> list:
        from distributed import as_completed

        client = self.client
        # sent once to every worker; small values travel with the tasks
        sent = {k: client.scatter(v, broadcast=True, hash=False) for k, v in shared.items()}
        futures = [client.submit(_run_task, fn, self.blas_threads, tuple(args), sent,
                                 pure=False) for args in tasks]
        try:
            if bar is not None:
                for _ in as_completed(futures):
                    bar.update(1)
            return list(client.gather(futures))
        finally:
            for f in futures:
                f.release()
            for f in sent.values():
                f.release()


@contextmanager
def task_runner(scheduler: Any = None, blas_threads: int | None = 1,
                timeout_s: float = 30.0) -> Iterator[TaskRunner]:
    """A :class:`TaskRunner` for ``scheduler``, its cluster closed on leaving.

    Parameters
    ----------
    scheduler : None, str, dask.distributed.Client or TaskRunner
        See the module's docstring; a runner is yielded as it is.
    blas_threads : int or None
        BLAS threads of each task.
    timeout_s : float
        How long to wait for a cluster's scheduler to answer.

    Yields
    ------
    TaskRunner

    Raises
    ------
    InputError
        An unknown scheduler, Dask missing, or a scheduler that does not answer.
    """
    scheduler = check_scheduler(scheduler)
    if isinstance(scheduler, TaskRunner):
        yield scheduler
        return
    if scheduler is None:
        yield TaskRunner(None, blas_threads)
        return
    if not isinstance(scheduler, str):  # a Client of the caller's
        yield TaskRunner(scheduler, blas_threads, "client")
        return
    import distributed

    if scheduler.startswith("local:"):
        n = int(scheduler.split(":")[1])
        # processes of one thread each (the GP fits hold the GIL in Python between BLAS calls)
        cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                           dashboard_address=None)
        client = distributed.Client(cluster)
        try:
            yield TaskRunner(client, blas_threads, scheduler)
        finally:
            client.close()
            cluster.close()
        return
    t0 = time.perf_counter()
    try:
        client = distributed.Client(scheduler, timeout=timeout_s)
    except (OSError, TimeoutError) as e:
        raise InputError(f"no Dask scheduler answered at {scheduler} within "
                         f"{time.perf_counter() - t0:.0f} s ({e}); start one with "
                         "'dask scheduler' and workers with 'dask worker "
                         f"{scheduler}'") from e
    try:
        try:
            client.wait_for_workers(1, timeout=timeout_s)
        except (OSError, TimeoutError) as e:
            raise InputError(f"the Dask scheduler at {scheduler} has no worker after "
                             f"{timeout_s:.0f} s; start one with 'dask worker {scheduler}'"
                             ) from e
        yield TaskRunner(client, blas_threads, scheduler)
    finally:
        client.close()
