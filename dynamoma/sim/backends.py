"""Where independent, seeded jobs run: a local process pool (the default) or a Ray cluster.

A backend runs jobs and hands each job's result to a ``sink`` as it finishes; it owns no
results, no files and no resume logic -- those stay with the caller (the benchmark's
:func:`dynamoma.sim.runner.run_benchmark`, which sends :class:`~dynamoma.sim.runner.TrialJob`
jobs, and the predictor data collection of ``dynamoma.train.collect``). A job is any
picklable object with the two methods of :class:`Job`: ``run(env_cache)`` gives its result
(a job carries its own seed: nothing depends on which worker runs it, so a job gives the
same result on every backend) and ``failed(error, tb)`` the result to record when the
worker running it died every try.

- :class:`LocalBackend`: serial with one worker, else a ``forkserver`` process pool.
  A worker process that dies (a crash, ``kill -9``, the OOM killer) breaks the pool; the
  jobs that were running then are each retried once alone in a fresh one-worker pool
  (:data:`LOCAL_TRIAL_RETRIES`) and recorded as failed if that worker dies too; the other
  jobs go on in a fresh pool. Every job gets a result.
- :class:`RayBackend`: one Ray task per job (``ray.remote`` with ``num_cpus=1``); Ray
  reuses its worker processes, each keeping its environments between jobs like a local
  worker. A worker that dies (a crash, the OOM killer, a lost node) costs only its
  current job, which Ray retries once (``max_retries``); if the retry dies too, the
  job is recorded as failed with the error. Losing the cluster itself raises
  :class:`BackendError` (finished jobs kept, the benchmark's ``--resume`` continues).

Ray is an optional dependency (``pip install -e '.[cluster]'``); it is imported only when
the Ray backend (or :func:`connect_ray`) runs.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Protocol, Sequence

__all__ = ["BACKENDS", "LOCAL_TRIAL_RETRIES", "RAY_TASK_RETRIES", "BackendError", "BackendUnavailable", "Job",
           "LocalBackend", "RayBackend", "connect_ray", "make_backend", "require_ray"]

BACKENDS = ("local", "ray")
RAY_TASK_RETRIES = 1  # a job whose worker died is run once more, then recorded as failed
LOCAL_TRIAL_RETRIES = 1  # the same on the local backend (the retry runs alone in a fresh pool)
_RAY_LOCAL_OBJECT_STORE = 256 * 1024**2  # results are small or fetched at once: a local Ray needs little shared memory

Sink = Callable[[Any], None]


class Job(Protocol):
    """One unit of work for a backend: picklable, and seeded by its own fields."""

    def run(self, env_cache: dict) -> Any:
        """Run in this process; ``env_cache`` is this process's store of environments,
        kept between jobs (a key names what its environment was built from)."""

    def failed(self, error: str, tb: str | None = None) -> Any:
        """The result to record when the worker running this job died on every try."""


class BackendError(RuntimeError):
    """The backend lost what runs the jobs (not one job); finished jobs are kept."""


class BackendUnavailable(ImportError):
    """The backend's optional dependency is not installed (the message says how to)."""


# ------------------------------------------------------------------ in a worker
_WORKER_ENVS: dict = {}  # this process's environments, kept between jobs (Job.run's env_cache)
_STARTED = None  # the pool's queue of started job numbers (a local pool's worker)


def _init_worker(started=None) -> None:
    """Worker processes leave Ctrl-C to the parent, which terminates them; ``started``
    (a ``SimpleQueue``) gets the number of each job as it starts."""
    global _STARTED
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ.setdefault("MUJOCO_GL", "egl")
    _STARTED = started


def _run_numbered(number: int, job: Job) -> Any:
    """:func:`run_job` after telling the parent that job ``number`` starts (a synchronous
    pipe write: it is out before anything can kill this worker mid-job)."""
    if _STARTED is not None:
        _STARTED.put(number)
    return run_job(job)


def run_job(job: Job) -> Any:
    """Run one job in this process (reusing this process's environments); its result."""
    return job.run(_WORKER_ENVS)


def _ray_job(job: Job) -> Any:
    """The body of the Ray task: one job in a Ray worker process."""
    os.environ.setdefault("MUJOCO_GL", "egl")  # before MuJoCo makes a context (a cluster may not set it)
    return run_job(job)


# ------------------------------------------------------------------ local
class LocalBackend:
    """Serial with ``workers <= 1`` (or one job), else a pool of ``workers`` processes.
    A dead worker costs a retry of the jobs it broke, never the run (module docstring)."""

    name = "local"

    def __init__(self, workers: int = 1, retries: int = LOCAL_TRIAL_RETRIES) -> None:
        self.workers, self.retries = int(workers), int(retries)

    def __enter__(self) -> "LocalBackend":
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def run(self, jobs: Sequence[Job], sink: Sink) -> None:
        """Run ``jobs`` and pass each result to ``sink`` as it finishes. A worker that dies
        breaks the pool: the jobs running then are retried alone (``retries`` times), then
        recorded as failed; the others go on in a fresh pool. On any other exception
        (Ctrl-C included) pending jobs are cancelled and worker processes terminated."""
        jobs = list(jobs)
        if self.workers <= 1 or len(jobs) <= 1:
            for job in jobs:
                sink(run_job(job))
            return
        pending = dict(enumerate(jobs))
        while pending:
            broken, suspects, progressed = self._pool_run(pending, sink)
            if broken is None:
                return
            if not suspects and not progressed:  # workers die before any job starts
                raise broken
            for number in sorted(suspects):  # one of them killed its worker; the rest were killed with it
                sink(self._retry_alone(pending.pop(number)))

    @staticmethod
    def _context():
        # forkserver: workers start from a clean process, not a fork of this one, which may
        # hold torch's thread pool (built agents) -- a forked child then deadlocks in torch.
        return multiprocessing.get_context("forkserver")

    def _pool_run(self, pending: dict[int, Job], sink: Sink):
        """Run ``pending`` (job number -> job) in one pool, removing each finished job.
        Returns ``(None, set(), True)`` when all finished, else the pool's
        :class:`BrokenProcessPool`, the numbers of the jobs that had started and not
        finished when it broke, and whether any job finished in this pool."""
        ctx = self._context()
        started_queue = ctx.SimpleQueue()
        started: set[int] = set()
        broken: BrokenProcessPool | None = None
        progressed = False

        def drain() -> None:
            while not started_queue.empty():
                started.add(started_queue.get())

        with _Pool(min(self.workers, len(pending)), ctx, started_queue) as pool:
            futures = {pool.submit(_run_numbered, n, job): n for n, job in pending.items()}
            for fut in as_completed(futures):  # every future completes, broken ones with the error
                drain()
                try:
                    record = fut.result()
                except BrokenProcessPool as exc:
                    broken = exc
                    continue
                sink(record)
                del pending[futures[fut]]
                progressed = True
        drain()
        return broken, started & set(pending), progressed

    def _retry_alone(self, job: Job) -> Any:
        """``job`` in a fresh one-worker pool, up to ``retries`` times; its result, or its
        failed result if the worker dies every time."""
        ctx = self._context()
        for _ in range(self.retries):
            with _Pool(1, ctx, None) as pool:
                try:
                    return pool.submit(run_job, job).result()
                except BrokenProcessPool:
                    pass
        return job.failed(f"BrokenProcessPool: the worker process died running this trial "
                          f"({1 + self.retries} tries)")


class _Pool:
    """A ``ProcessPoolExecutor`` of ``workers`` worker processes that, on any exception
    in its block (Ctrl-C included), cancels its pending jobs and terminates its workers."""

    def __init__(self, workers: int, ctx, started) -> None:
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                                        initargs=(started,))

    def __enter__(self) -> ProcessPoolExecutor:
        return self.pool

    def __exit__(self, kind, exc, tb) -> None:
        if kind is not None:
            for p in list((getattr(self.pool, "_processes", None) or {}).values()):  # no public API before 3.14
                if p.is_alive():
                    p.terminate()
        self.pool.shutdown(wait=True, cancel_futures=True)


# ------------------------------------------------------------------ Ray
def require_ray() -> Any:
    """The ``ray`` module, or :class:`BackendUnavailable` (an ``ImportError``) that says
    how to install it."""
    try:
        import ray
    except ImportError as exc:
        raise BackendUnavailable("the Ray backend needs Ray, an optional dependency: pip install -e '.[cluster]' "
                          "(or pip install -c constraints.txt ray)") from exc
    return ray


def connect_ray(workers: int = 1, address: str | None = None) -> bool:
    """Initialise Ray in this process unless it is: connect to the cluster at ``address``,
    or without one start a local instance with ``workers`` CPUs. True if this call started
    or joined it (the caller then shuts it down), False if Ray was already initialised
    (the caller's own ``ray.init``: used as it is). :class:`BackendError` if it cannot."""
    ray = require_ray()
    if ray.is_initialized():
        return False
    try:
        if address:
            ray.init(address=address, log_to_driver=True)
        else:  # "local": start a fresh instance even if RAY_ADDRESS points elsewhere
            ray.init(address="local", num_cpus=int(workers), include_dashboard=False,
                     object_store_memory=_RAY_LOCAL_OBJECT_STORE)
    except Exception as exc:
        where = f"the Ray cluster at {address}" if address else "a local Ray instance"
        raise BackendError(f"cannot start or reach {where}: {type(exc).__name__}: {exc}") from exc
    return True


class RayBackend:
    """One Ray task per job on the cluster at ``address``; without an address (and with
    no Ray already initialised in this process) a local Ray instance with ``workers`` CPUs
    is started for the run and shut down after it. Ray schedules the tasks (one CPU each).

    Used as a context manager (``with backend: backend.run(jobs, sink)``), it connects
    once on entry (:class:`BackendError` if it cannot) and disconnects on exit; ``run``
    alone connects for its own duration. Ray already initialised in this process (the
    caller's ``ray.init``) is used as it is and left running."""

    name = "ray"

    def __init__(self, workers: int = 1, address: str | None = None, retries: int = RAY_TASK_RETRIES) -> None:
        self.ray = require_ray()
        self.workers, self.address, self.retries = int(workers), address, int(retries)
        self._entered = self._started = False

    def _connect(self) -> bool:
        """Initialise Ray unless it is; True if this call started it (and must shut it down)."""
        return connect_ray(self.workers, self.address)

    def __enter__(self) -> "RayBackend":
        self._started = self._connect()
        self._entered = True
        return self

    def __exit__(self, *exc: object) -> None:
        self._entered = False
        if self._started:
            self._started = False
            self.ray.shutdown()

    def _job_error(self, exc: BaseException) -> bool:
        """True if ``exc`` (from ``ray.get``) is this job's failure (record it), False if
        it is the cluster's (stop the run)."""
        E = self.ray.exceptions
        if isinstance(exc, E.RayTaskError):  # the task raised outside the job's own handling (e.g. unpickling it)
            return True
        return isinstance(exc, (E.WorkerCrashedError, E.NodeDiedError, E.OutOfMemoryError))

    def run(self, jobs: Sequence[Job], sink: Sink) -> None:
        """Submit every job as a task and pass each result to ``sink`` as it finishes. A
        job whose worker died after its retry is recorded as failed (:meth:`Job.failed`).
        On any exception (Ctrl-C included) the pending tasks are cancelled (their workers
        killed)."""
        ray = self.ray
        jobs = list(jobs)
        if not jobs:
            return
        started = False if self._entered else self._connect()
        try:
            task = ray.remote(_ray_job).options(num_cpus=1, max_retries=self.retries, retry_exceptions=False)
            pending = {task.remote(job): job for job in jobs}
            try:
                while pending:
                    ready, _ = ray.wait(list(pending), num_returns=1)
                    if len(pending) > 1:  # take every other finished one too
                        more, _ = ray.wait([r for r in pending if r not in ready], num_returns=len(pending) - 1,
                                           timeout=0)
                        ready = list(ready) + list(more)
                    for ref in ready:
                        job = pending.pop(ref)
                        sink(self._result(ref, job))
            except BaseException:
                for ref in pending:
                    try:
                        ray.cancel(ref, force=True)
                    except Exception:  # the cluster may be gone already
                        pass
                raise
        finally:
            if started:
                ray.shutdown()

    def _result(self, ref: Any, job: Job) -> Any:
        try:
            return self.ray.get(ref)
        except self.ray.exceptions.RayError as exc:
            if isinstance(exc, (KeyboardInterrupt, self.ray.exceptions.TaskCancelledError)):
                # Ctrl-C reached the worker (Ray reports it as a cancelled task), or the task was
                # cancelled: the run stops as interrupted; the job stays unrecorded (--resume).
                raise KeyboardInterrupt(f"job cancelled: {type(exc).__name__}") from exc
            if not self._job_error(exc):
                raise BackendError(f"the Ray cluster failed: {type(exc).__name__}: {exc}") from exc
            if isinstance(exc, self.ray.exceptions.RayTaskError):
                cause = getattr(exc, "cause", None) or exc
                error = f"{type(cause).__name__}: {cause}"
            else:
                lines = str(exc).strip().splitlines()
                error = (f"{type(exc).__name__}: the worker died running this trial ({1 + self.retries} tries)"
                         + (f": {lines[0]}" if lines else ""))
            return job.failed(error, tb=str(exc)[-4000:])


def make_backend(name: str, workers: int = 1, address: str | None = None) -> LocalBackend | RayBackend:
    """The backend called ``name`` (one of :data:`BACKENDS`). ``address`` (a Ray cluster)
    goes with ``ray`` only. Raises :class:`BackendUnavailable` (an ``ImportError``) for
    ``ray`` without Ray installed."""
    if name not in BACKENDS:
        raise ValueError(f"backend must be one of {list(BACKENDS)}, got {name!r}")
    if name == "local":
        if address:
            raise ValueError("an address is for the ray backend (--backend ray)")
        return LocalBackend(workers)
    return RayBackend(workers, address)
