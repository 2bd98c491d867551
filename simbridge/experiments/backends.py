"""Where a sweep's episodes run: a local process pool (one BLAS thread per worker) or a Dask
distributed cluster. Both run :func:`run_task`, which is :func:`simbridge.sim.episode.run_episode`
plus the row bookkeeping, so the backend changes nothing but the timing columns."""


from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

from simbridge.errors import ExperimentError
from simbridge.experiments.tasks import (
    EpisodeTask,
    row_from_summary,
)

__all__ = [
    "run_task",
    "run_task_result",
    "run_tasks",
]

# --------------------------------------------------------------------------- execution


_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
_blas_limited = False


def _set_thread_env() -> None:
    for var in _THREAD_VARS:
        os.environ[var] = "1"


def _limit_threads() -> None:
    """One BLAS/OpenMP thread in this process: the environment variables (for processes started
    from here, read when numpy loads) and, when ``threadpoolctl`` is installed, the already
    loaded BLAS too.  Episodes are 4x4 algebra: threads only contend (and can change rounding)."""
    global _blas_limited
    _set_thread_env()
    if not _blas_limited:
        try:
            from threadpoolctl import threadpool_limits
        except ImportError:
            return
        threadpool_limits(limits=1)
        _blas_limited = True


def run_task(task: EpisodeTask) -> dict[str, Any]:
    """Run one grid cell with :func:`simbridge.sim.episode.run_episode`; returns its row."""
    from simbridge.sim.episode import run_episode
    from simbridge.sim.scenario import episode_streams

    _limit_threads()
    scenario = task.spec.resolve(episode_streams(task.seed), noise_std=task.noise_std)
    result = run_episode(
        scenario,
        task.pilot,
        seed=task.seed,
        burn_in_steps=task.burn_in_steps,
        burn_in_source=task.burn_in_source,
        truth=task.truth,
        keep_records=True,
        autopilot=scenario.autopilot or "ideal",
    )
    return row_from_summary(task, result.summary())


def run_task_result(task: EpisodeTask):  # -> EpisodeResult (for figures)
    """Like :func:`run_task` but returns the full :class:`EpisodeResult` (trajectories)."""
    from simbridge.sim.episode import run_episode
    from simbridge.sim.scenario import episode_streams

    scenario = task.spec.resolve(episode_streams(task.seed), noise_std=task.noise_std)
    return run_episode(
        scenario,
        task.pilot,
        seed=task.seed,
        burn_in_steps=task.burn_in_steps,
        burn_in_source=task.burn_in_source,
        truth=task.truth,
        autopilot=scenario.autopilot or "ideal",
    )


def _worker_init() -> None:
    _limit_threads()


def _run_local(
    tasks: Sequence[EpisodeTask], workers: int, on_row: Callable[[dict[str, Any]], None]
) -> None:
    if workers == 1 or len(tasks) <= 1:
        for task in tasks:
            on_row(run_task(task))
        return
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    _set_thread_env()  # inherited by the spawned workers before they import numpy
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init) as pool:
        pending = set()
        queue = iter(tasks)
        # keep a bounded number in flight: memory stays small and an interrupt is prompt
        for task in queue:
            pending.add(pool.submit(run_task, task))
            if len(pending) >= 4 * workers:
                break
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    on_row(fut.result())
                    nxt = next(queue, None)
                    if nxt is not None:
                        pending.add(pool.submit(run_task, nxt))
        except BaseException:
            for fut in pending:
                fut.cancel()
            # a lone SIGINT/SIGTERM to this process does not reach the workers: stop them
            for proc in list(getattr(pool, "_processes", {}).values()):
                proc.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def _run_dask(
    tasks: Sequence[EpisodeTask], address: str, on_row: Callable[[dict[str, Any]], None]
) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ExperimentError(
            "--scheduler needs dask.distributed: pip install 'auv-mpc-companion[dask]'"
        ) from None
    try:
        client = Client(address, timeout="10s")
    except (OSError, TimeoutError, ValueError) as exc:  # ValueError: no port, a bad scheme
        raise ExperimentError(f"--scheduler {address}: cannot connect: {exc}") from None
    try:
        client.run(_limit_threads)
        futures = client.map(run_task, list(tasks), pure=False)
        for fut in as_completed(futures):
            on_row(fut.result())
            fut.release()
    finally:
        client.close()


def run_tasks(
    tasks: Sequence[EpisodeTask],
    on_row: Callable[[dict[str, Any]], None],
    *,
    workers: int = 1,
    scheduler: str | None = None,
) -> None:
    """Run ``tasks`` on local processes (``workers``) or a Dask cluster (``scheduler``)."""
    if scheduler is not None:
        _run_dask(tasks, scheduler, on_row)
    else:
        _run_local(tasks, workers, on_row)


