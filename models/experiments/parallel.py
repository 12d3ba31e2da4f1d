"""Running independent tasks in parallel, the runner of ``cbfqp table1`` (its jobs) and of
``cbfqp evaluate`` (its rounds): :func:`run_tasks` runs a picklable function on each task in
spawned local processes or as tasks on a Ray cluster, and hands each result back to this
process as it comes.

Each worker limits its torch and OpenMP threads first (:func:`set_threads`); the numba kernels
are compiled with ``cache=True``, so a fresh worker loads them from the on-disk cache instead of
compiling them again.

Standard library at import time; multiprocessing, torch (in the workers) and ray (the ``ray``
extra) when run.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

__all__ = ["run_tasks", "set_threads"]

T = TypeVar("T")
R = TypeVar("R")


def set_threads(threads: int) -> None:
    """Limit this process's torch and OpenMP threads (a worker's first act)."""
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[name] = str(threads)
    import torch

    torch.set_num_threads(threads)


def run_tasks(
    func: Callable[[T], R],
    tasks: Sequence[T],
    finish: Callable[[int, R], None],
    *,
    workers: int,
    threads: int = 1,
    ray: str | None = None,
    failed: Callable[[int, BaseException], R] | None = None,
) -> None:
    """Run ``func(task)`` for every task in parallel; call ``finish(index in tasks, result)`` in
    this process as each one ends (in the order they end).

    Args:
        func: a module-level function (it is pickled by reference).
        tasks: picklable arguments, one call each.
        finish: called with each result.
        workers: local processes (spawned, each limited to ``threads``; at most one per task).
            With ``ray = "local"``: the CPUs of the local Ray instance (``workers x threads``).
        threads: torch / OpenMP threads of each worker (a Ray task takes that many CPUs).
        ray: None for local processes; ``"local"`` starts a local Ray instance (shut down at
            the end); ``"auto"`` or an address connects to a running cluster (whose workers
            must have this project installed). Each call is a task of ``threads`` CPUs.
        failed: the result that stands for a task whose worker died (killed, out of memory,
            or ``func`` raised), from the exception; None re-raises that exception.

    Interrupted (Ctrl-C), the queued tasks are dropped and the exception propagates.

    Raises:
        ImportError: ``ray`` given but the package is missing (the ``ray`` extra).
    """
    if not tasks:
        return
    if ray is not None:
        _run_ray(func, tasks, finish, ray, workers, threads, failed)
    else:
        _run_processes(func, tasks, finish, workers, threads, failed)


def _run_processes(
    func: Callable[[T], R],
    tasks: Sequence[T],
    finish: Callable[[int, R], None],
    workers: int,
    threads: int,
    failed: Callable[[int, BaseException], R] | None,
) -> None:
    """The tasks in ``workers`` spawned local processes (at most one per task)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    context = multiprocessing.get_context("spawn")  # no forked torch / OpenMP state
    pool = ProcessPoolExecutor(
        max_workers=max(1, min(workers, len(tasks))), mp_context=context,
        initializer=set_threads, initargs=(threads,),
    )  # fmt: skip
    try:
        futures = {pool.submit(func, task): index for index, task in enumerate(tasks)}
        for future in as_completed(futures):
            index = futures[future]
            try:
                result = future.result()
            except Exception as exc:
                if failed is None:
                    raise
                result = failed(index, exc)
            finish(index, result)
    except BaseException:  # Ctrl-C or a failure: drop the queued tasks, leave
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()


def _import_ray() -> Any:
    """The ``ray`` package (ImportError naming the extra when it is missing)."""
    try:
        import ray
    except ImportError as exc:
        raise ImportError(
            '--ray needs the ray package, the project\'s `ray` extra: pip install -e ".[ray]"'
        ) from exc
    return ray


def _run_ray(
    func: Callable[[T], R],
    tasks: Sequence[T],
    finish: Callable[[int, R], None],
    address: str,
    workers: int,
    threads: int,
    failed: Callable[[int, BaseException], R] | None,
) -> None:
    """The tasks as Ray tasks of ``threads`` CPUs each, on the cluster at ``address`` (or a
    local instance of ``workers x threads`` CPUs for ``"local"``, shut down at the end)."""
    ray = _import_ray()
    started = not ray.is_initialized()
    if started:
        if address == "local":
            ray.init(
                num_cpus=max(workers, 1) * threads, include_dashboard=False,
                log_to_driver=False,
            )  # fmt: skip
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=threads, max_retries=0)(_threaded)
        refs = {remote.remote(func, task, threads): index for index, task in enumerate(tasks)}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                index = refs[ref]
                try:
                    result = ray.get(ref)
                except Exception as exc:
                    if failed is None:
                        raise
                    result = failed(index, exc)
                finish(index, result)
    finally:
        if started:
            ray.shutdown()


def _threaded(func: Callable[[T], R], task: T, threads: int) -> R:
    """``func(task)`` after limiting the threads (a Ray task's body)."""
    set_threads(threads)
    return func(task)
