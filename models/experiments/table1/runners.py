"""Running the jobs of a Table I sweep: :func:`run_job` runs one (in a worker process, a Ray
task or this process) and :func:`run_jobs` runs many in parallel, in local processes or as
tasks on a Ray cluster.

A job trains (or resumes) its run in its scratch folder unless a finished run was shipped with
it, then evaluates the policy on the job's scenarios (resumable: one file per finished round
under ``eval/<policy sha>/<scenario>/`` of the run). A failing job never raises: it comes back
as a :class:`~models.experiments.table1.jobs.JobOutcome` with its ``error`` and
``traceback``, and the others go on. Nothing here writes to the results folder.

Standard library at import time; torch, the simulator and :mod:`models` in the job; tqdm
and the shared runner of :mod:`models.experiments.parallel` (multiprocessing, ray: the ``ray``
extra) in :func:`run_jobs`.
"""

from __future__ import annotations

import hashlib
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from models.experiments.parallel import run_tasks, set_threads
from models.experiments.table1.config import RUN_FILES
from models.experiments.table1.jobs import Job, JobOutcome, check_run_config
from models.experiments.table1.storage import write_bytes_if_changed

__all__ = ["run_job", "run_jobs", "set_threads"]


def _sha(data: bytes) -> str:
    """The first 16 hex digits of the SHA-256 of ``data`` (a policy's evaluation folder)."""
    return hashlib.sha256(data).hexdigest()[:16]


def run_job(job: Job) -> JobOutcome:
    """Run one job (in a worker process, a Ray task or this process): train (or resume) unless
    the run was shipped, then evaluate the policy on the job's scenarios. Never raises: a
    failure comes back as the outcome's ``error`` and ``traceback``."""
    start = time.perf_counter()
    try:
        set_threads(job.threads)
        outcome = _run_job(job)
    except Exception as exc:
        return JobOutcome(
            job.name, error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc(),
            seconds=time.perf_counter() - start,
        )  # fmt: skip
    outcome.seconds = time.perf_counter() - start
    return outcome


def _policy_file(job: Job) -> Path:
    """The policy the job evaluates: the shipped run's, unpacked under ``from_results/`` of the
    run folder (kept apart from the run's own files), or the one its training writes."""
    from models.rl.train import train

    out = job.run_dir
    if job.shipped:
        source = out / "from_results"
        for name, data in job.shipped.items():
            write_bytes_if_changed(source / name, data)
        return source / "policy.pt"
    config = job.train_config()
    progress = train(config)
    if progress["episode"] < config.episodes:
        raise RuntimeError(f"training stopped at episode {progress['episode']}")
    return out / "policy.pt"


def _evaluate(job: Job, policy_path: Path) -> dict[str, dict[str, Any]]:
    """Scenario label -> evaluation summary of the policy, with the safety layer it was
    trained with, on each of the job's scenarios."""
    from models.experiments.evaluation import evaluate, scenario_label
    from models.experiments.methods import policy_method

    eval_dir = job.run_dir / "eval" / _sha(policy_path.read_bytes())
    method = policy_method(policy_path)
    summaries = {}
    for scenario in job.eval_scenarios:
        label = scenario_label(scenario)
        result = evaluate(
            method.policy, scenario, job.eval_seeds, env_wrapper=method.env_wrapper,
            out_dir=eval_dir / label, progress=False, method=method.name,
            **method.env_kwargs, **job.eval_env,
        )  # fmt: skip
        summaries[label] = result.summary()
    return summaries


def _run_job(job: Job) -> JobOutcome:
    job.train_config()  # an unknown method fails before any file is touched
    check_run_config(job.run_dir / "config.json", job)
    summaries = _evaluate(job, _policy_file(job))
    out = job.run_dir
    files = {} if job.shipped else {name: (out / name).read_bytes() for name in RUN_FILES}
    return JobOutcome(job.name, trained=not job.shipped, files=files, summaries=summaries)


def _failed(job: Job, exc: BaseException) -> JobOutcome:
    """The outcome of a job whose worker died (``exc``: what the pool or Ray raised)."""
    text = "".join(traceback.format_exception(exc))
    return JobOutcome(job.name, error=f"{type(exc).__name__}: {exc}", traceback=text)


def run_jobs(
    jobs: Sequence[Job],
    *,
    workers: int = 2,
    ray: str | None = None,
    progress: bool = True,
    on_outcome: Callable[[Job, JobOutcome], None] | None = None,
) -> list[JobOutcome]:
    """Run the jobs in parallel and return their outcomes in the order of ``jobs``.

    Args:
        jobs: the jobs (:func:`~models.experiments.table1.jobs.table1_jobs`).
        workers: local processes (spawned, each limited to its job's threads); 0 runs the jobs
            one after the other in this process. With ``ray = "local"``: the CPUs of the local
            Ray instance (``workers x threads``).
        ray: None for local processes; ``"local"`` starts a local Ray instance (shut down at
            the end); ``"auto"`` or an address connects to a running cluster (whose workers
            must have this project installed). Each job is a task of ``threads`` CPUs.
        progress: a tqdm bar over the jobs (stderr).
        on_outcome: called in this process with each (job, outcome) as it finishes (e.g. to
            store its results at once).

    Raises:
        ImportError: ``ray`` given but the package is missing (the ``ray`` extra).
    """
    from tqdm import tqdm

    outcomes: dict[int, JobOutcome] = {}
    bar = tqdm(total=len(jobs), desc="table1 jobs", disable=not progress, file=sys.stderr)

    def finish(index: int, outcome: JobOutcome) -> None:
        outcomes[index] = outcome
        if on_outcome is not None:
            on_outcome(jobs[index], outcome)
        bar.update(1)
        failed = sum(o.error is not None for o in outcomes.values())
        bar.set_postfix_str(f"last {outcome.name}" + (f", {failed} failed" if failed else ""))

    try:
        if not jobs:
            pass
        elif workers == 0 and ray is None:
            for index, job in enumerate(jobs):
                finish(index, run_job(job))
        else:
            run_tasks(
                run_job, jobs, finish, workers=workers, ray=ray,
                threads=max(job.threads for job in jobs),
                failed=lambda index, exc: _failed(jobs[index], exc),
            )  # fmt: skip
    finally:
        bar.close()
    return [outcomes[i] for i in range(len(jobs))]
