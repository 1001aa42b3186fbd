"""Independent episodes in parallel: in this process, on a local process pool, or on Ray.

One seam for every command that runs many episodes (``experiment``, ``train evaluate``,
``finetune labels``).  A *job* is a picklable ``WorkerFactory`` (called once per worker
with the worker's index; it loads what the worker needs and returns the function that
runs one task) and a list of picklable tasks.  ``run_tasks`` returns the results in task
order whatever ran them, so a parallel run equals the sequential one episode by episode
as long as each task is deterministic on its own (the simulator is; no task reads
another's state).

* ``workers == 1`` and no Ray: the tasks run here, one after another;
* ``workers > 1``: a ``concurrent.futures`` process pool with the *spawn* start method
  (a forked child of a process holding torch / FAISS / httpx threads can deadlock);
* ``ray``: one Ray actor per worker (``ray.util.ActorPool``) on the cluster at that
  address (``"auto"``: the running cluster this machine knows; ``"local"``: start one
  in this process).  The project must be installed on every node (the Docker image is).

Results reach ``on_result`` as they arrive, so a caller can save each finished episode
(``sim.journal``); a worker that dies loses only the tasks it had not finished.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from multiprocessing import get_context
from typing import Any, Generic, Protocol, TypeVar

from tqdm.auto import tqdm

from sim.journal import Journal

log = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")
T_contra = TypeVar("T_contra", contravariant=True)
R_co = TypeVar("R_co", covariant=True)


class WorkerFactory(Protocol[T_contra, R_co]):
    """Picklable; ``factory(index)`` builds worker ``index``'s task runner (once per worker)."""

    def __call__(self, index: int) -> Callable[[T_contra], R_co]: ...


class WorkerDied(RuntimeError):
    """A worker process or actor died; the finished tasks were already handed to ``on_result``."""


@dataclass(frozen=True)
class Parallelism:
    """Where the tasks run: ``workers`` processes here, or ``workers`` actors on Ray at ``ray``."""

    workers: int = 1  # processes here, or Ray actors (0 with Ray: one per CPU of the cluster)
    ray: str | None = None  # "auto", "local" or "HOST:PORT" of a running cluster's GCS

    def __post_init__(self) -> None:
        if self.ray is None and self.workers < 1:
            raise ValueError(f"--workers must be at least 1, got {self.workers}")
        if self.ray is not None and self.workers < 0:
            raise ValueError(f"--workers must be at least 0 (0 = one per CPU of the cluster), got {self.workers}")

    def describe(self) -> str:
        if self.ray is not None:
            return f"Ray at {self.ray}, {self.workers or 'one per CPU'} worker(s)"
        return "in this process" if self.workers == 1 else f"{self.workers} local worker processes"


def default_workers() -> int:
    """Workers of the local pool by default: the CPUs this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def run_tasks(factory: WorkerFactory[T, R], tasks: Sequence[T], parallel: Parallelism = Parallelism(),
              on_result: Callable[[int, R], None] | None = None) -> list[R]:
    """Run every task; the results in task order.  ``on_result(index, result)`` as each arrives."""
    results: dict[int, R] = {}

    def arrived(i: int, r: R) -> None:
        results[i] = r
        if on_result is not None:
            on_result(i, r)

    if not tasks:
        return []
    if parallel.ray is not None:
        _run_ray(factory, tasks, parallel, arrived)
    elif parallel.workers == 1 or len(tasks) == 1:
        run = factory(0)
        try:
            for i, t in enumerate(tasks):
                arrived(i, run(t))
        finally:
            close = getattr(run, "close", None)  # e.g. a worker's HTTP client
            if close is not None:
                close()
    else:
        _run_pool(factory, tasks, min(parallel.workers, len(tasks)), arrived)
    return [results[i] for i in range(len(tasks))]


def run_resumable(factory: WorkerFactory[T, R], tasks: Sequence[T], parallel: Parallelism = Parallelism(),
                  journal: Journal[R] | None = None, desc: str = "tasks", progress: bool = True) -> list[R]:
    """``run_tasks`` with a progress bar, skipping the tasks ``journal`` already holds and
    saving each new result there as it arrives; the results in task order."""
    done: dict[int, R] = journal.load() if journal is not None else {}
    done = {i: r for i, r in done.items() if i < len(tasks)}
    todo = [i for i in range(len(tasks)) if i not in done]
    if done:
        log.info("resuming: %d of %d %s already finished in %s", len(done), len(tasks), desc,
                 journal.dir if journal is not None else "")
    with tqdm(total=len(tasks), initial=len(done), desc=desc, unit="ep", disable=not progress) as bar:
        bar.set_postfix_str(parallel.describe())

        def arrived(j: int, r: R) -> None:
            done[todo[j]] = r
            if journal is not None:
                journal.save(todo[j], r)
            bar.update()

        run_tasks(factory, [tasks[i] for i in todo], parallel, arrived)
    return [done[i] for i in range(len(tasks))]


# --- local process pool ------------------------------------------------------------------

_worker_run: Callable[[Any], Any] | None = None  # this worker process's runner (set by _init)


def _init(factory: WorkerFactory[Any, Any], counter: Any) -> None:
    global _worker_run
    with counter.get_lock():  # each process its own index (spreads service URLs over workers)
        index = counter.value
        counter.value += 1
    _worker_run = factory(index)


def _call(i: int, task: Any) -> tuple[int, Any]:
    assert _worker_run is not None, "worker not initialised"
    return i, _worker_run(task)


def _run_pool(factory: WorkerFactory[T, R], tasks: Sequence[T], workers: int,
              arrived: Callable[[int, R], None]) -> None:
    ctx = get_context("spawn")
    counter = ctx.Value("i", 0)
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init, initargs=(factory, counter)) as pool:
        pending: set[Future[tuple[int, R]]] = {pool.submit(_call, i, t) for i, t in enumerate(tasks)}
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    i, r = f.result()
                    arrived(i, r)
        except BrokenProcessPool as exc:
            raise WorkerDied(f"a worker process died ({exc}); the tasks finished before it were kept") from exc
        except BaseException:  # Ctrl-C, a failing task: do not wait for the queued tasks
            pool.shutdown(wait=False, cancel_futures=True)
            raise


# --- Ray -----------------------------------------------------------------------------------

class _RayWorker:
    """A Ray actor holding one worker's runner."""

    def __init__(self, factory: WorkerFactory[Any, Any], index: int) -> None:
        self._run = factory(index)

    def run(self, i: int, task: Any) -> tuple[int, Any]:
        return i, self._run(task)


def check_ray_address(address: str, timeout_s: float = 3.0) -> None:
    """Fail fast, naming the address, when a ``HOST:PORT`` Ray address does not answer
    (``ray.init`` would otherwise wait for a minute before its own error)."""
    if address in ("auto", "local") or address.startswith("ray://"):
        return
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"--ray: {address!r} is not auto, local or HOST:PORT")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ValueError(f"--ray: no Ray cluster answers at {address} ({exc}); start one with "
                         "`ray start --head` or pass --ray auto / local") from exc


def _init_ray(address: str) -> Any:
    try:
        import ray
    except ImportError as exc:
        raise ValueError("--ray needs Ray: pip install -e '.[scale]'") from exc
    check_ray_address(address)
    if ray.is_initialized():
        return ray
    try:
        ray.init(address=None if address == "local" else address, logging_level=logging.WARNING,
                 log_to_driver=False, include_dashboard=False if address == "local" else None)
    except ConnectionError as exc:
        raise ValueError(f"--ray {address}: {exc}") from exc
    return ray


def _run_ray(factory: WorkerFactory[T, R], tasks: Sequence[T], parallel: Parallelism,
             arrived: Callable[[int, R], None]) -> None:
    assert parallel.ray is not None
    ray = _init_ray(parallel.ray)
    from ray.exceptions import RayActorError
    from ray.util import ActorPool

    cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
    if parallel.workers > cpus:  # an actor holds a CPU: the ones beyond would wait for ever
        log.warning("--workers %d > the cluster's %d CPUs: %d Ray workers", parallel.workers, cpus, cpus)
    n = min(parallel.workers or cpus, cpus, len(tasks))
    actor = ray.remote(num_cpus=1)(_RayWorker)
    ref = ray.put(factory)  # one copy in the object store, not one per actor
    pool = ActorPool([actor.remote(ref, i) for i in range(n)])
    log.info("Ray: %d actors on %s", n, parallel.ray)
    try:
        for i, r in _unordered(pool, tasks):
            arrived(i, r)
    except RayActorError as exc:
        raise WorkerDied(f"a Ray worker died ({exc}); the tasks finished before it were kept") from exc


def _unordered(pool: Any, tasks: Sequence[T]) -> Iterator[tuple[int, Any]]:
    yield from pool.map_unordered(lambda a, it: a.run.remote(*it), list(enumerate(tasks)))


@dataclass(frozen=True)
class Spread(Generic[T]):
    """Worker ``index`` gets ``items[index % len(items)]`` (e.g. one service URL per worker)."""

    items: tuple[T, ...]

    def __call__(self, index: int) -> T:
        return self.items[index % len(self.items)]
