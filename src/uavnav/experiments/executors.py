"""Where jobs run: a local process pool (default) or Ray tasks. Same jobs -> same results on both.

Both take the list of job dicts, skip those already done, run the rest with ``run_job``, and yield
(job, result) as jobs finish, so progress shows and finished results are on disk before the next.
A job that fails does not stop the others: when every job has ended, ``JobsFailed`` names the
failed ones (their results are simply missing, so a rerun retries exactly those). ``needs`` says which
jobs read the results of which (an evaluation, the model its training job writes): those start once
what they need has finished, and the local pool starts the job heading the longest chain of waiting
jobs first. The local pool's workers fork from a server that has imported PyTorch and the job modules
once (:mod:`uavnav.experiments.worker`), where the platform has one.
"""

from __future__ import annotations

import atexit
import multiprocessing as mp
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from functools import partial

from uavnav.errors import UavnavError
from uavnav.experiments.jobs import is_done, run_job

EXECUTORS = ("local", "ray")

_POOLS: dict[int, ProcessPoolExecutor] = {}
"""The local process pool of each size, started once a process and kept for the next batch of jobs (an
experiment's training and evaluation jobs share its workers and their loaded libraries)."""


class JobsFailed(UavnavError, RuntimeError):
    """Some jobs raised; ``failures`` holds (job, error text) pairs (the command line prints it and exits 1)."""

    def __init__(self, failures: list[tuple[dict, str]]) -> None:
        self.failures = failures
        lines = "; ".join(f"{j.get('label', j.get('kind'))}: {e}" for j, e in failures[:5])
        super().__init__(f"{len(failures)} job(s) failed (rerun to retry them): {lines}")


def _settle(finished: Iterable[tuple[dict, Callable[[], dict]]]) -> Iterator[tuple[dict, dict]]:
    """Yield (job, result) for each finished job; collect failures and raise them once all have ended."""
    failures: list[tuple[dict, str]] = []
    for job, get in finished:
        try:
            res = get()
        except Exception as e:  # noqa: BLE001 - reported below, the other jobs go on
            failures.append((job, f"{type(e).__name__}: {e}"))
            continue
        yield job, res
    if failures:
        raise JobsFailed(failures)


def _cached(jobs: list[dict]) -> Iterator[tuple[dict, dict]]:
    for j in jobs:
        if is_done(j):
            yield j, run_job(j)                     # reads the cached result


WEIGHTS = {"figure": 4}
"""A job kind's rough cost against a training or evaluation job's 1, for the order jobs start in."""


def _order(jobs: list[dict], needs: dict[int, list[int]]) -> list[float]:
    """Each job's rank: the largest sum of weights (:data:`WEIGHTS`) along a chain from it through the jobs that
    need it (the critical path first), so the job that unlocks the longest chain starts first."""
    users: dict[int, list[int]] = {}
    for i, ks in needs.items():
        for k in ks:
            users.setdefault(k, []).append(i)
    rank: dict[int, float] = {}

    def of(i: int, seen: frozenset = frozenset()) -> float:
        if i not in rank:
            if i in seen:
                raise ValueError(f"needs: job {i} ({jobs[i].get('label')}) needs itself through other jobs")
            rank[i] = WEIGHTS.get(jobs[i].get("kind", ""), 1) + max(
                (of(u, seen | {i}) for u in users.get(i, ())), default=0)
        return rank[i]

    return [of(i) for i in range(len(jobs))]


class _Graph:
    """The jobs still to run and what each waits for: which start next, and who fails with a job that failed."""

    def __init__(self, jobs: list[dict], todo: list[int], needs: dict[int, list[int]]) -> None:
        for i, ks in needs.items():
            if not 0 <= i < len(jobs) or any(not 0 <= k < len(jobs) for k in ks):
                raise ValueError(f"needs: {i}: {ks} names a job outside the {len(jobs)} given")
        self.jobs = jobs
        self.rank = _order(jobs, needs)
        left = set(todo)
        self.waits = {i: {k for k in needs.get(i, ()) if k in left} for i in todo}
        self.users: dict[int, list[int]] = {}
        for i, ks in self.waits.items():
            for k in ks:
                self.users.setdefault(k, []).append(i)
        self.ready = [i for i in todo if not self.waits[i]]
        self.lost: set[int] = set()

    def take(self) -> int:
        """The ready job to start now: the highest rank, then the first given."""
        best = min(self.ready, key=lambda i: (-self.rank[i], i))
        self.ready.remove(best)
        return best

    def finished(self, i: int, ok: bool) -> list[int]:
        """Job ``i`` has ended; the jobs that now cannot run (it failed, or a job it needed failed)."""
        lost, stack = [], [] if ok else list(self.users.get(i, ()))
        if ok:
            for u in self.users.get(i, ()):
                self.waits[u].discard(i)
                if not self.waits[u]:
                    self.ready.append(u)
        while stack:
            u = stack.pop()
            if u not in self.lost:
                self.lost.add(u)
                lost.append(u)
                stack += self.users.get(u, ())
        return lost


def _needs_failed(graph: _Graph, i: int) -> Callable[[], dict]:
    def fail() -> dict:
        failed = [graph.jobs[k].get("label", k) for k in sorted(graph.waits[i])]
        raise RuntimeError(f"not run: it needs {', '.join(map(str, failed))}, which did not finish")
    return fail


def run_local(jobs: list[dict], workers: int = 2,
              needs: dict[int, list[int]] | None = None) -> Iterator[tuple[dict, dict]]:
    """Run jobs in a process pool of ``workers`` processes (1: in this process). ``needs``: {index of a job:
    indices of the jobs it reads}; it starts once they have finished, and fails without running if one failed.
    Of the jobs ready, the one heading the longest chain of jobs that wait starts first (:func:`_order`)."""
    todo = [i for i, j in enumerate(jobs) if not is_done(j)]
    yield from _cached(jobs)
    if not todo:
        return
    graph = _Graph(jobs, todo, needs or {})
    if workers <= 1:
        yield from _settle(_in_process(graph))
        return
    pool = _pool(workers)
    pending: dict = {}

    def finished() -> Iterator[tuple[dict, Callable[[], dict]]]:
        while graph.ready or pending:
            while graph.ready and len(pending) < workers:   # the rest wait here, so a job that gets ready
                i = graph.take()                             # meanwhile can start before them
                try:
                    pending[pool.submit(run_job, jobs[i])] = i
                except Exception as e:  # noqa: BLE001 - a broken pool: this job fails, and so do the next
                    yield from _ended(graph, i, partial(_raise, e), False)
            if pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    yield from _ended(graph, pending.pop(f), f.result, f.exception() is None)

    try:
        yield from _settle(finished())
    except BaseException:
        for f in pending:
            f.cancel()
        if any(f.running() for f in pending):      # interrupted: do not leave workers running
            _POOLS.pop(workers, None)
            pool.shutdown(wait=False, cancel_futures=True)
        raise


def _ended(graph: _Graph, i: int, get: Callable[[], dict], ok: bool) -> Iterator[tuple[dict, Callable[[], dict]]]:
    """Job ``i`` has ended (``get`` returns its result or raises its error): it, and the jobs lost with it."""
    for u in graph.finished(i, ok):
        yield graph.jobs[u], _needs_failed(graph, u)
    yield graph.jobs[i], get


def _in_process(graph: _Graph) -> Iterator[tuple[dict, Callable[[], dict]]]:
    """The jobs one after the other in this process, in the order :meth:`_Graph.take` gives."""
    while graph.ready:
        i = graph.take()
        try:
            res = run_job(graph.jobs[i])
        except Exception as e:  # noqa: BLE001 - _settle reports it
            yield from _ended(graph, i, partial(_raise, e), False)
        else:
            yield from _ended(graph, i, partial(_value, res), True)


def _raise(e: BaseException) -> dict:
    raise e


def _value(res: dict) -> dict:
    return res


def _context() -> mp.context.BaseContext:
    """The workers' start method: a fork server where the platform has one (its preload,
    :mod:`uavnav.experiments.worker`, imports PyTorch and the job modules once, and each worker forks from it
    with them loaded; the workers see this process's environment variables as they were when it started), else
    spawn (each worker imports them itself)."""
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload([WORKER_MODULE])
    return ctx


WORKER_MODULE = "uavnav.experiments.worker"
"""The module a pool's fork server imports before it forks any worker."""


def _pool(workers: int) -> ProcessPoolExecutor:
    """The process pool of ``workers`` processes, started on first use (a broken one is replaced)."""
    pool = _POOLS.get(workers)
    if pool is None or getattr(pool, "_broken", False):
        pool = _POOLS[workers] = ProcessPoolExecutor(max_workers=workers, mp_context=_context())
    return pool


def warm_pool(workers: int = 2) -> None:
    """Start the pool of ``workers`` processes now, so that their imports (PyTorch: seconds) overlap what this
    process does before it hands them jobs. With a fork server this returns at once: the server starts importing
    its preload, and the workers fork once it is done; spawned workers are handed a job that does nothing."""
    if workers <= 1:
        return
    pool = _pool(workers)
    if _context().get_start_method() == "forkserver":
        from multiprocessing import forkserver

        forkserver.ensure_running()
        return
    from uavnav.experiments.worker import ready

    for _ in range(workers):
        pool.submit(ready)


@atexit.register
def shutdown_pools() -> None:
    """Stop the kept process pools (at exit; also callable to free their workers)."""
    while _POOLS:
        _POOLS.popitem()[1].shutdown(wait=True, cancel_futures=True)


def run_ray(jobs: list[dict], workers: int = 2, address: str | None = None) -> Iterator[tuple[dict, dict]]:
    """Run jobs as Ray tasks, on a local Ray instance or the cluster at ``address``."""
    try:
        import ray
    except ImportError as e:
        raise ValueError("--executor ray needs Ray: pip install 'uavnav[ray]'") from e
    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        todo = [j for j in jobs if not is_done(j)]
        yield from _cached(jobs)
        remote = ray.remote(num_cpus=1, max_retries=0)(run_job)
        pending = {remote.remote(j): j for j in todo}

        def finished() -> Iterator[tuple[dict, Callable[[], dict]]]:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for r in ready:
                    yield pending.pop(r), partial(ray.get, r)

        yield from _settle(finished())
    finally:
        if started:
            ray.shutdown()


def run(jobs: list[dict], executor: str = "local", workers: int = 2, address: str | None = None,
        needs: dict[int, list[int]] | None = None) -> Iterator[tuple[dict, dict]]:
    """Dispatch to the named executor; ``needs`` as :func:`run_local` says (Ray: every job needed runs, in an
    earlier round of tasks, before the jobs that need it)."""
    if executor not in EXECUTORS:
        raise ValueError(f"executor={executor!r} is not allowed; choose one of {', '.join(EXECUTORS)}")
    if executor == "ray":
        return _rounds(jobs, needs or {}, lambda part: run_ray(part, workers, address))
    if address:
        raise ValueError("--ray-address needs --executor ray")
    return run_local(jobs, workers, needs)


def _rounds(jobs: list[dict], needs: dict[int, list[int]],
            run_part: Callable[[list[dict]], Iterator[tuple[dict, dict]]]) -> Iterator[tuple[dict, dict]]:
    """Run ``jobs`` in rounds, each job in the round after the last of the jobs it needs (a round with a failed job
    raises :class:`JobsFailed` and the later rounds do not run)."""
    depth: dict[int, int] = {}

    def of(i: int, seen: frozenset = frozenset()) -> int:
        if i not in depth:
            if i in seen:
                raise ValueError(f"needs: job {i} ({jobs[i].get('label')}) needs itself through other jobs")
            depth[i] = 1 + max((of(k, seen | {i}) for k in needs.get(i, ())), default=-1)
        return depth[i]

    rounds: dict[int, list[dict]] = {}
    for i in range(len(jobs)):
        rounds.setdefault(of(i), []).append(jobs[i])
    for d in sorted(rounds):
        yield from run_part(rounds[d])
