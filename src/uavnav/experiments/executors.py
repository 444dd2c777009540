"""Where jobs run: a local process pool (default) or Ray tasks. Same jobs -> same results on both.

Both take the list of job dicts, skip those already done, run the rest with ``run_job``, and yield
(job, result) as jobs finish, so progress shows and finished results are on disk before the next.
A job that fails does not stop the others: when every job has ended, ``JobsFailed`` names the
failed ones (their results are simply missing, so a rerun retries exactly those).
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


def run_local(jobs: list[dict], workers: int = 2) -> Iterator[tuple[dict, dict]]:
    """Run jobs in a process pool of ``workers`` processes (1: in this process)."""
    todo = [j for j in jobs if not is_done(j)]
    yield from _cached(jobs)
    if workers <= 1:
        yield from _settle((j, partial(run_job, j)) for j in todo)
        return
    if not todo:
        return
    pool = _pool(workers)
    pending = {pool.submit(run_job, j): j for j in todo}

    def finished() -> Iterator[tuple[dict, Callable[[], dict]]]:
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                yield pending.pop(f), f.result

    try:
        yield from _settle(finished())
    except BaseException:
        for f in pending:
            f.cancel()
        if any(f.running() for f in pending):      # interrupted: do not leave workers running
            _POOLS.pop(workers, None)
            pool.shutdown(wait=False, cancel_futures=True)
        raise


def _pool(workers: int) -> ProcessPoolExecutor:
    """The process pool of ``workers`` processes, started on first use (a broken one is replaced)."""
    pool = _POOLS.get(workers)
    if pool is None or getattr(pool, "_broken", False):
        pool = _POOLS[workers] = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"))
    return pool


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


def run(jobs: list[dict], executor: str = "local", workers: int = 2,
        address: str | None = None) -> Iterator[tuple[dict, dict]]:
    """Dispatch to the named executor."""
    if executor not in EXECUTORS:
        raise ValueError(f"executor={executor!r} is not allowed; choose one of {', '.join(EXECUTORS)}")
    if executor == "ray":
        return run_ray(jobs, workers, address)
    if address:
        raise ValueError("--ray-address needs --executor ray")
    return run_local(jobs, workers)
