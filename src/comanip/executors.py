"""One interface for running many independent jobs: a local process pool or a Dask cluster.

``get_executor()`` gives a local pool of processes; ``get_executor("tcp://host:8786")``
a client of a running Dask scheduler (the extra 'dask': ``pip install -e '.[dask]'`` in a
checkout). Both offer
``map(fn, items, desc=...)``, which yields ``(index, result)`` pairs as jobs finish
and shows a progress bar, so a caller can write results as they come and resume.
``fn`` and the items must be picklable (module-level functions, plain data).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Callable, Iterable, Iterator

from tqdm.auto import tqdm

from comanip import lifeline
from comanip.config import ConfigError

__all__ = ["LocalExecutor", "DaskExecutor", "SerialExecutor", "get_executor", "progress_bar", "die_with_parent",
           "cores"]


def cores() -> int:
    """The cores this process may run on (its CPU affinity where the system says it, else all)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def progress_bar(iterable=None, *, total: int | None = None, desc: str = "", progress: bool = True,
                 initial: int = 0):
    """A tqdm bar on stderr: redrawn as it goes on a terminal; into a log file (not a
    terminal), a line every 30 s and one at the end, not a redraw every 0.1 s."""
    tty = hasattr(sys.stderr, "isatty") and sys.stderr.isatty()
    return tqdm(iterable, total=total, desc=desc, disable=not progress, initial=initial,
                mininterval=0.1 if tty else 30.0, maxinterval=10.0 if tty else 60.0)


def die_with_parent(owner: int | None = None, use_prctl: bool = True, period_s: float = 0.2) -> None:
    """Make this process (a pool worker) end when its parent does, even by ``kill -9``:
    :func:`comanip.lifeline.die_with_parent` with SIGKILL (a worker has nothing to clean up).

    A worker of a killed pool otherwise waits for jobs for ever. The kernel's signal comes
    when the *thread* that started the worker ends: the pool's processes start in the thread
    that first maps. ``owner``: the pid of the process that started this one (None for a fork
    server's child); ``period_s``: how often the fallback thread polls ``os.getppid()``.
    """
    lifeline.die_with_parent(owner, signal.SIGKILL, grace_s=0.0, poll_s=period_s, use_prctl=use_prctl)


class SerialExecutor:
    """Runs jobs one by one in this process (for tests, debugging and ``--workers 1``)."""

    def map(self, fn: Callable, items: Iterable, desc: str = "", progress: bool = True) -> Iterator[tuple[int, Any]]:
        items = list(items)
        for i, item in enumerate(progress_bar(items, desc=desc, progress=progress)):
            yield i, fn(item)

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class LocalExecutor(SerialExecutor):
    """A pool of ``workers`` local processes (default: every core), which end with this one
    (:func:`die_with_parent`)."""

    def __init__(self, workers: int | None = None):
        self.workers = workers or cores()
        context = multiprocessing.get_context()
        # fork and spawn: the workers' parent is this process; forkserver: the server
        owner = os.getpid() if context.get_start_method() in ("fork", "spawn") else None
        self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=context,
                                         initializer=die_with_parent, initargs=(owner,))

    def map(self, fn, items, desc="", progress=True):
        items = list(items)
        futures = {self._pool.submit(fn, item): i for i, item in enumerate(items)}
        with progress_bar(total=len(items), desc=desc, progress=progress) as bar:
            for fut in as_completed(futures):
                bar.update(1)
                yield futures[fut], fut.result()

    def close(self) -> None:
        self._pool.shutdown(cancel_futures=True)


class DaskExecutor(SerialExecutor):
    """Jobs sent to a Dask scheduler at ``address`` (``tcp://host:port``)."""

    def __init__(self, address: str, timeout_s: float = 10.0):
        try:
            from dask.distributed import Client
        except ImportError:
            raise ImportError("--scheduler: a Dask scheduler needs dask: install the extra 'dask' "
                              "(pip install -e '.[dask]' in a checkout)") from None
        try:
            self._client = Client(address, timeout=timeout_s)
        except (OSError, ValueError) as exc:       # no scheduler there, or not an address
            reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise ConfigError(f"--scheduler {address}: {reason}") from None

    @property
    def workers(self) -> int:
        """Threads across the cluster's workers: how many jobs run at once."""
        info = self._client.scheduler_info()["workers"]
        return max(sum(int(w.get("nthreads", 1)) for w in info.values()), 1)

    def wait_for_workers(self, n: int, timeout_s: float = 30.0) -> None:
        """Block until ``n`` workers have joined (TimeoutError after ``timeout_s``)."""
        self._client.wait_for_workers(n, timeout=timeout_s)

    def worker_pids(self) -> list[int]:
        """The process ids of the workers (they run where the cluster runs them)."""
        return sorted(int(pid) for pid in self._client.run(os.getpid).values())

    def map(self, fn, items, desc="", progress=True):
        from dask.distributed import as_completed as dask_completed
        items = list(items)
        futures = self._client.map(fn, items, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        with progress_bar(total=len(items), desc=desc, progress=progress) as bar:
            for fut in dask_completed(futures):
                bar.update(1)
                yield index[fut.key], fut.result()

    def close(self) -> None:
        self._client.close()


#: The most local worker processes a pool starts (each is a Python with the engine loaded):
#: 512, or four a core on a larger machine.
WORKERS_MAX = 512


def check_workers(workers) -> None:
    """``--workers``: None (every core) or a whole number within 1..max(:data:`WORKERS_MAX`,
    4 a core); one-line ConfigError otherwise."""
    most = max(WORKERS_MAX, 4 * cores())
    if workers is not None and not 1 <= workers <= most:
        raise ConfigError(f"--workers must be within 1..{most}, got {workers}")


def get_executor(scheduler: str | None = None, workers: int | None = None):
    """A Dask executor for a scheduler address, else a local pool (serial for ``workers=1``)."""
    check_workers(workers)
    if scheduler:
        return DaskExecutor(scheduler)
    if workers == 1:
        return SerialExecutor()
    return LocalExecutor(workers)
