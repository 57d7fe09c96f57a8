"""Where the episode-parallel commands fly their jobs: a local process pool or a Ray cluster (issue 19).

    coop-aerial evaluate ... --backend ray                         # a Ray instance on this machine
    coop-aerial evaluate ... --backend ray --address HOST:6379     # an existing cluster (docs/ray.md)

A backend runs independent jobs (a chunk of episode indices, a mission-check job of seeds, ...) and
hands each job's result back to the caller, in this process, as the job finishes:

    with make_backend("ray", address=None, workers=2) as backend:
        backend.map(fly, jobs, on_result, describe)   # on_result(job, result) here, in finishing order

`fly(job)` must be a picklable, module-level callable (or a `functools.partial` of one) that returns a
picklable result; it runs in another process, so everything it needs comes in `job` or is rebuilt there.
The results do not depend on the backend: every episode is seeded on its own (`runner.py`), so which
process flies it, in what order, does not matter.

| backend | where the jobs run | a process that dies | a job that hangs |
|---|---|---|---|
| `LocalPool(workers)` | `workers` spawned processes on this machine (1: in this process) | `WorkerDied` naming the jobs not finished | - |
| `RayBackend(address, workers)` | Ray tasks (1 CPU each): a Ray started here with `workers` CPUs, or the cluster at `address` | retried (`max_retries`, default 2), then `WorkerDied` naming the lost jobs; the others are collected first | `WorkerDied` when no job finished for `task_timeout` s (default 1800; 0: wait forever) |

An exception raised by `fly` (a bad policy, say) is not retried: it is raised here, the jobs not started
are cancelled. The Ray backend starts Ray when entered (or joins the one already initialised in this
process) and shuts down only a Ray it started. Ray is the optional extra `ray` (`pip install
'coop-aerial-env[ray]'`); without it `make_backend("ray")` raises `MissingExtra` naming that extra.
`add_backend_options(parser)` adds `--backend`, `--address` and `--task-timeout` to a command;
`backend_from_args(args, workers)` checks them (a ValueError naming the bad value) and builds the backend.
"""

from __future__ import annotations

import os
from typing import Any, Callable, Sequence

from coop_aerial_env.cli import require_extra

__all__ = ["BACKENDS", "DEFAULT_TASK_TIMEOUT", "DEFAULT_MAX_RETRIES", "LocalPool", "RayBackend", "make_backend",
           "check_backend", "add_backend_options", "backend_from_args"]

BACKENDS = ("local", "ray")
DEFAULT_TASK_TIMEOUT = 1800.0   # s without any job finishing before a Ray run is declared stuck
DEFAULT_MAX_RETRIES = 2         # Ray re-runs a job whose worker process died this many times


def _describe_lost(lost: Sequence[str]) -> str:
    return ", ".join(lost[:8]) + (" ..." if len(lost) > 8 else "") if lost else "none"


def _worker_died(message: str, lost_indices=()):
    from baselines.evaluation.runner import WorkerDied

    return WorkerDied(message, lost=lost_indices)


class LocalPool:
    """Jobs in `workers` spawned processes of this machine (`concurrent.futures`, so that a process
    that dies raises instead of hanging); workers == 1 runs them here, one after the other."""

    name = "local"

    def __init__(self, workers: int | None = None):
        self.workers = int(workers or os.cpu_count() or 1)

    def __enter__(self) -> "LocalPool":
        return self

    def __exit__(self, *exc) -> None:
        pass

    def parallelism(self) -> int:
        return self.workers

    def map(self, fly: Callable[[Any], Any], jobs: Sequence, on_result: Callable[[Any, Any], None],
            describe: Callable[[Any], str] = str) -> None:
        jobs = list(jobs)
        if self.workers == 1 or len(jobs) <= 1:
            for job in jobs:
                on_result(job, fly(job))
            return
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from concurrent.futures.process import BrokenProcessPool

        from coop_aerial_env.cli import import_pybullet_quietly

        with ProcessPoolExecutor(min(self.workers, len(jobs)), mp_context=mp.get_context("spawn"),
                                 initializer=import_pybullet_quietly) as pool:
            futures = {pool.submit(fly, job): job for job in jobs}
            try:
                for fut in as_completed(futures):
                    on_result(futures[fut], fut.result())
            except BrokenProcessPool:
                for fut in futures:
                    fut.cancel()
                lost = [describe(job) for fut, job in futures.items()
                        if not fut.done() or fut.cancelled() or fut.exception() is not None]
                raise _worker_died(f"a worker process died (a signal: segfault or out-of-memory kill); "
                                   f"{len(lost)} job(s) not finished: {_describe_lost(lost)}") from None
            except BaseException:
                for fut in futures:
                    fut.cancel()
                raise


def _run_job(fly, job):
    """A Ray task's body: pybullet's import banner kept off the worker's output, then the job."""
    from coop_aerial_env.cli import import_pybullet_quietly

    import_pybullet_quietly()
    return fly(job)


class RayBackend:
    """Jobs as Ray tasks of 1 CPU each (module docstring). address: None starts a Ray on this
    machine with `workers` CPUs (default all cores; no dashboard, no usage reporting, servers on
    127.0.0.1); "auto" or "HOST:PORT" joins a running cluster (`ray.init(address=...)`), whose nodes
    must have this package installed (docs/ray.md)."""

    name = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None,
                 task_timeout: float | None = DEFAULT_TASK_TIMEOUT, max_retries: int = DEFAULT_MAX_RETRIES):
        require_extra("ray", ("ray",), "--backend ray")
        self.address, self.workers = address, workers
        self.task_timeout = None if not task_timeout else float(task_timeout)
        self.max_retries = int(max_retries)
        self._started = False

    def __enter__(self) -> "RayBackend":
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        import ray

        if not ray.is_initialized():
            env = {"env_vars": {"OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}}
            if self.address:
                ray.init(address=self.address, runtime_env=env, log_to_driver=False, configure_logging=False)
            else:
                os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
                ray.init(num_cpus=int(self.workers or os.cpu_count() or 1), include_dashboard=False,
                         log_to_driver=False, configure_logging=False, runtime_env=env,
                         _node_ip_address="127.0.0.1")
            self._started = True
        return self

    def __exit__(self, *exc) -> None:
        if self._started:
            import ray

            ray.shutdown()
            self._started = False

    def parallelism(self) -> int:
        """The jobs wanted at once: `workers` if given, else the cluster's CPUs."""
        if self.workers:
            return int(self.workers)
        import ray

        return max(1, int(ray.cluster_resources().get("CPU", 1)))

    def map(self, fly: Callable[[Any], Any], jobs: Sequence, on_result: Callable[[Any, Any], None],
            describe: Callable[[Any], str] = str) -> None:
        import ray
        from ray.exceptions import GetTimeoutError, RayTaskError, TaskCancelledError

        if not ray.is_initialized():
            raise RuntimeError("RayBackend.map outside `with backend:` (Ray is not initialised)")
        task = ray.remote(num_cpus=1, max_retries=self.max_retries, retry_exceptions=False)(_run_job)
        fly_ref = ray.put(fly)
        refs = {task.remote(fly_ref, job): job for job in jobs}
        pending = list(refs)
        lost: list[str] = []
        why: list[str] = []
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1, timeout=self.task_timeout)
                if not ready:
                    left = [describe(refs[r]) for r in pending]
                    raise _worker_died(f"no Ray task finished in {self.task_timeout:g} s (--task-timeout); "
                                       f"cancelled {len(left)} job(s): {_describe_lost(left)}; the finished "
                                       "episodes are kept: rerun the same command to resume")
                ref = ready[0]
                try:
                    result = ray.get(ref, timeout=self.task_timeout)
                except RayTaskError as exc:   # `fly` raised: its own exception, not retried
                    raise exc.as_instanceof_cause() from None
                except (GetTimeoutError, TaskCancelledError) as exc:
                    lost.append(describe(refs[ref]))
                    why.append(type(exc).__name__)
                    continue
                except ray.exceptions.RayError as exc:   # its worker or node died, after the retries
                    lost.append(describe(refs[ref]))
                    why.append(f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}".strip())
                    continue
                on_result(refs[ref], result)
        except BaseException:
            for r in pending:
                ray.cancel(r, force=True)
            raise
        if lost:
            raise _worker_died(f"{len(lost)} Ray job(s) lost after {self.max_retries} retries "
                               f"({'; '.join(dict.fromkeys(why))}): {_describe_lost(lost)}; the finished "
                               "episodes are kept: rerun the same command to resume")


def check_backend(name: str, address: str | None = None, task_timeout: float | None = None) -> None:
    """ValueError naming the bad value: an unknown backend, an --address without --backend ray,
    a negative --task-timeout."""
    if name not in BACKENDS:
        raise ValueError(f"--backend must be one of {', '.join(BACKENDS)}, got {name!r}")
    if address is not None and name != "ray":
        raise ValueError(f"--address {address!r} needs --backend ray (the {name} backend runs on this machine)")
    if address is not None and not str(address).strip():
        raise ValueError(f"--address must be 'auto' or HOST:PORT of a Ray cluster, got {address!r}")
    if task_timeout is not None and not task_timeout >= 0:
        raise ValueError(f"--task-timeout must be a number of seconds >= 0 (0: no limit), got {task_timeout!r}")


def make_backend(name: str = "local", address: str | None = None, workers: int | None = None,
                 task_timeout: float | None = DEFAULT_TASK_TIMEOUT, max_retries: int = DEFAULT_MAX_RETRIES):
    """The backend `name` ("local" | "ray"), checked (`check_backend`); MissingExtra for "ray"
    without Ray installed."""
    check_backend(name, address, task_timeout)
    if name == "local":
        return LocalPool(workers)
    return RayBackend(address, workers, task_timeout, max_retries)


def add_backend_options(parser) -> None:
    """--backend local|ray, --address ADDR, --task-timeout S (validated by `backend_from_args`, so
    that the error names the bad value in one line)."""
    parser.add_argument("--backend", default="local", metavar="{local,ray}",
                        help="where the episodes fly: local (default: worker processes on this machine) or ray "
                             "(Ray tasks; needs the ray extra; docs/ray.md)")
    parser.add_argument("--address", default=None, metavar="ADDR",
                        help="with --backend ray: a running cluster ('auto' or HOST:PORT); default: start a Ray "
                             "on this machine with --workers CPUs")
    parser.add_argument("--task-timeout", type=float, default=DEFAULT_TASK_TIMEOUT, metavar="S",
                        help=f"with --backend ray: give up when no job finished for S seconds (default "
                             f"{DEFAULT_TASK_TIMEOUT:g}; 0: no limit)")


def backend_from_args(args, workers: int | None = None):
    """The backend of parsed `add_backend_options` arguments (None for the default local backend:
    the command's own pool), checked; `workers` the command's --workers."""
    check_backend(args.backend, args.address, args.task_timeout)
    if args.backend == "local":
        return None
    return make_backend(args.backend, args.address, workers, args.task_timeout)

