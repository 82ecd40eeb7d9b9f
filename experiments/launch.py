"""Launchers: the separate jobs of sweeps and experiments, through submitit.

    results = launch(jobs, Launch(kind="local", jobs=2))
    results = launch(jobs, Launch(kind="slurm", slurm={"partition": "gpu", "time": 240, "gpus": 1}))

A :class:`Job` is one ``python -m dreamjax <argv>`` stage. ``local`` (the default)
runs each job as a local process (submitit's ``LocalExecutor``), ``jobs`` at a time;
``slurm`` submits them all as one Slurm job array (``SlurmExecutor.map_array``), at
most ``jobs`` of its tasks at once (``array_parallelism``). Either way a job runs the
stage in a fresh Python process and its logs land in ``<folder>/<job id>_*.out|err``.
A job that fails raises :class:`LaunchError` naming the job and its log, after the
others have finished: their work is kept, and rerunning the same sweep continues it
(every stage resumes or reuses what it finished).
"""

from __future__ import annotations

import dataclasses
import os
import time
from typing import NamedTuple

KINDS = ("local", "slurm")
# ``--slurm`` keys and the submitit parameters they set; other keys pass through as
# sbatch options of the same name (e.g. account, qos, constraint).
SLURM_KEYS = {"partition": "partition", "time": "time", "gpus": "gpus_per_node", "cpus": "cpus_per_task",
              "mem": "mem", "nodes": "nodes"}
LOCAL_TIMEOUT_MIN = 7 * 24 * 60  # local jobs are not cut short


class LaunchError(RuntimeError):
    pass


class Job(NamedTuple):
    """One stage: ``name`` for logs and errors, ``argv`` the arguments of ``python -m dreamjax``."""

    name: str
    argv: tuple


@dataclasses.dataclass(frozen=True)
class Launch:
    """Where jobs run: ``kind`` local or slurm; ``jobs`` at once; ``slurm`` options
    (:data:`SLURM_KEYS`; ``time`` in minutes); ``folder`` the submission files and logs."""

    kind: str = "local"
    jobs: int = 1
    slurm: dict = dataclasses.field(default_factory=dict)
    folder: str = "logs/launch"

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"--launcher must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.jobs < 1:
            raise ValueError(f"--jobs must be >= 1, got {self.jobs}")
        if self.slurm and self.kind != "slurm":
            raise ValueError("--slurm options need --launcher slurm")


def parse_slurm(text: str) -> dict:
    """``partition=gpu,time=240,gpus=1`` -> ``{"partition": "gpu", "time": 240, "gpus": 1}``."""
    out = {}
    for item in filter(None, (t.strip() for t in (text or "").split(","))):
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise ValueError(f"--slurm takes key=value pairs separated by commas, e.g. partition=gpu,time=240; "
                             f"got {item!r}")
        out[key] = int(value) if value.isdigit() else value
    return out


def run_stage(argv) -> int:
    """A job's body, in its own process: ``python -m dreamjax <argv>``; raises on failure.
    In a Slurm job of several tasks (``--slurm nodes=N,ntasks_per_node=M``) each task
    first joins the others through ``jax.distributed.initialize()``, which reads Slurm's
    environment: ``jax.devices()`` are then every task's devices (``dreamjax.sharding``)."""
    if int(os.environ.get("SLURM_NTASKS", "1")) > 1:
        import jax

        jax.distributed.initialize()
    from dreamjax.__main__ import main

    code = main(list(argv))
    if code:
        raise RuntimeError(f"python -m dreamjax {' '.join(argv)} exited with {code}")
    return code


def executor(launch: Launch):
    """The submitit executor of ``launch``."""
    import submitit

    if launch.kind == "local":
        ex = submitit.LocalExecutor(folder=launch.folder)
        ex.update_parameters(timeout_min=LOCAL_TIMEOUT_MIN)
        return ex
    ex = submitit.SlurmExecutor(folder=launch.folder)
    params = {SLURM_KEYS.get(k, k): v for k, v in launch.slurm.items()}
    ex.update_parameters(**params, array_parallelism=launch.jobs)
    return ex


def launch(jobs: list, how: Launch = Launch(), progress: bool = True, poll_s: float = 1.0) -> list:
    """Run ``jobs`` (a list of :class:`Job`) as ``how`` says and wait for all; returns
    each job's result in order, or raises :class:`LaunchError` naming every failed job
    and its error log."""
    return wait(jobs, submit(jobs, how, progress, poll_s))


def submit(jobs: list, how: Launch, progress: bool = True, poll_s: float = 1.0) -> list:
    """Submit ``jobs``; returns the submitit jobs (local: once the last has started)."""
    if not jobs:
        return []
    ex = executor(how)
    if how.kind == "local":
        return _local(ex, jobs, how.jobs, progress, poll_s)
    submitted = ex.map_array(run_stage, [j.argv for j in jobs])
    if progress:
        print(f"submitted {len(jobs)} jobs as Slurm array {submitted[0].job_id.split('_')[0]} (logs in {how.folder})",
              flush=True)
    return submitted


def wait(jobs: list, submitted: list) -> list:
    """Each submitted job's result, once all have ended; :class:`LaunchError` names the failed ones."""
    failed = []
    for job, handle in zip(jobs, submitted):
        try:
            handle.result()
        except Exception as e:  # the job's own error, re-raised by submitit with its traceback
            failed.append(f"{job.name} (log {handle.paths.stderr}): {_reason(handle, e)}")
    if failed:
        raise LaunchError(f"{len(failed)} of {len(jobs)} jobs failed; the others' work is kept, and rerunning "
                          f"continues:\n  " + "\n  ".join(failed))
    return [handle.result() for handle in submitted]


def _reason(handle, error: Exception) -> str:
    """Why a job failed: the stage's last ``error:`` line in its log, else the error's last line."""
    try:
        lines = [x for x in open(handle.paths.stderr).read().splitlines() if x.startswith("error: ")]
    except OSError:
        lines = []
    return lines[-1] if lines else str(error).strip().splitlines()[-1]


def _local(ex, jobs: list, at_once: int, progress: bool, poll_s: float) -> list:
    """Submit local jobs, keeping at most ``at_once`` running; returns the submitit jobs."""
    submitted, running = [], []
    for job in jobs:
        while len(running) >= at_once:
            running = [r for r in running if not r.done()]
            if len(running) >= at_once:
                time.sleep(poll_s)
        if progress:
            print(f"[{len(submitted) + 1}/{len(jobs)}] {job.name}: python -m dreamjax {' '.join(job.argv)}",
                  flush=True)
        submitted.append(ex.submit(run_stage, job.argv))
        running.append(submitted[-1])
    return submitted
