"""Where the training environment's slots step (:class:`~dynamoma.train.vec_env.DommVecEnv`):
in this process, in worker processes (``workers_backend = "process"``) or in Ray actors
(``"ray"``, on a cluster or a Ray instance started on this machine).

Each worker holds the :class:`~dynamoma.train.vec_env.EnvSlots` of its share of the
slots, built there by ``factory(indices)`` (picklable: ``functools.partial(EnvSlots, ...)``).
:meth:`call` sends one request to every worker and returns their replies in worker order
(:func:`serve` says which requests there are). The slots hold their episodes' state, so
where they step changes nothing: the same seed gives the same rollout on every kind.

A worker that dies (a crash, ``kill -9``, the OOM killer, a lost node) or fails makes the
next :meth:`call` raise :class:`WorkerError` -- a killed process's pipe reaches its end, a
dead actor is reported by Ray -- instead of waiting for it. Nothing is restarted: a fresh
worker would not continue its slots' episodes; the training run stops, and its last
checkpoint (``--resume``) continues it exactly.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import traceback
from typing import Any, Callable, Sequence

__all__ = ["WORKERS_BACKENDS", "InProcessWorkers", "ProcessWorkers", "RayWorkers", "WorkerError", "serve",
           "start_workers"]

WORKERS_BACKENDS = ("process", "ray")

Factory = Callable[[list[int]], Any]  # slot indices -> the EnvSlots of those slots


class WorkerError(RuntimeError):
    """A training-env worker died or failed; the message says which and why."""


def serve(slots: Any, request: str, payload: Any) -> Any:
    """Answer one request with ``slots`` (an ``EnvSlots``): ``"ready"`` -> ``(dims,
    horizon, observations)``; ``"step"`` (this worker's rows of actions) -> what
    ``EnvSlots.step`` returns; ``"restart"`` (episode counters, or ``None``) ->
    ``(observations, counters)``."""
    if request == "ready":
        return slots.dims, slots.horizon, slots.observations()
    if request == "step":
        return slots.step(payload)
    if request == "restart":
        return slots.restart(payload), slots.counters()
    raise ValueError(f"unknown request {request!r}")


def _setup_worker() -> None:
    """One BLAS / torch thread per worker: they would only contend with the other workers."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("MUJOCO_GL", "egl")  # before MuJoCo makes a context (a cluster node may not set it)
    import torch

    torch.set_num_threads(1)


# ---------------------------------------------------------------------- in this process
class InProcessWorkers:
    """The slots stepped in this process (``workers = 0``), one ``EnvSlots`` per chunk."""

    def __init__(self, factory: Factory, chunks: Sequence[list[int]]) -> None:
        self._slots = [factory(list(c)) for c in chunks]

    def call(self, request: str, payloads: Sequence[Any]) -> list[Any]:
        """Every worker's reply to ``request`` (``payloads``: one per worker)."""
        return [serve(s, request, p) for s, p in zip(self._slots, payloads)]

    def pids(self) -> list[int]:
        """The process id of each worker (here: this process's)."""
        return [os.getpid()] * len(self._slots)

    def close(self) -> None:
        self._slots = []


# ---------------------------------------------------------------------- worker processes
def _process_main(conn, factory: Factory, indices: list[int]) -> None:
    _setup_worker()
    try:
        slots = factory(indices)
    except Exception:  # reported to the parent, which raises it
        conn.send(("error", traceback.format_exc()))
        return
    conn.send(("ok", None))
    while True:
        request, payload = conn.recv()
        if request == "close":
            break
        try:
            conn.send(("ok", serve(slots, request, payload)))
        except Exception as e:
            conn.send(("error", traceback.format_exc()))
            raise SystemExit(1) from e


class ProcessWorkers:
    """One ``forkserver`` process per chunk of slots, talking over a pipe."""

    def __init__(self, factory: Factory, chunks: Sequence[list[int]]) -> None:
        ctx = mp.get_context("forkserver")  # not fork: this process may hold torch's thread pool
        self._conns: list = []
        self._procs: list = []
        try:
            for chunk in chunks:
                parent, child = ctx.Pipe()
                p = ctx.Process(target=_process_main, args=(child, factory, list(chunk)), daemon=True)
                p.start()
                child.close()  # only the worker holds its end now: its death is an end-of-file here
                self._conns.append(parent)
                self._procs.append(p)
            for k in range(len(self._conns)):
                self._recv(k)  # built, or the worker's error
        except BaseException:
            self.close()
            raise

    def call(self, request: str, payloads: Sequence[Any]) -> list[Any]:
        """Every worker's reply to ``request`` (``payloads``: one per worker)."""
        for k, (conn, payload) in enumerate(zip(self._conns, payloads)):
            try:
                conn.send((request, payload))
            except OSError:  # its end is closed: the worker is gone
                raise WorkerError(self._died(k)) from None
        return [self._recv(k) for k in range(len(self._conns))]

    def _recv(self, k: int) -> Any:
        try:
            status, reply = self._conns[k].recv()
        except (EOFError, OSError):
            raise WorkerError(self._died(k)) from None
        if status == "error":
            raise WorkerError(f"training-env worker {k} failed:\n{reply}")
        return reply

    def _died(self, k: int) -> str:
        p = self._procs[k]
        p.join(timeout=1)
        code = p.exitcode
        how = "still running" if code is None else f"signal {-code}" if code < 0 else f"exit code {code}"
        return f"training-env worker {k} (pid {p.pid}) died ({how}); see its output above"

    def pids(self) -> list[int]:
        """The process id of each worker."""
        return [p.pid for p in self._procs]

    def close(self) -> None:
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except OSError:
                pass
        for p in self._procs:
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()
        self._conns, self._procs = [], []


# ---------------------------------------------------------------------- Ray actors
class _SlotsActor:
    """The body of one Ray actor: a worker's slots (``ray.remote`` is applied at start)."""

    def __init__(self, factory: Factory, indices: list[int]) -> None:
        _setup_worker()
        self.slots = factory(indices)

    def call(self, request: str, payload: Any) -> Any:
        return serve(self.slots, request, payload)

    def pid(self) -> int:
        return os.getpid()


class RayWorkers:
    """One Ray actor (one CPU) per chunk of slots, on the cluster at ``address``, else on
    a Ray instance started on this machine with one CPU per actor (and shut down by
    :meth:`close`); Ray already initialised in this process is used as it is. Actors are
    not restarted (module docstring); a dead one raises :class:`WorkerError`."""

    def __init__(self, factory: Factory, chunks: Sequence[list[int]], address: str | None = None) -> None:
        from dynamoma.sim.backends import connect_ray, require_ray

        self.ray = require_ray()
        self._actors: list = []
        self._started = connect_ray(len(chunks), address)
        try:
            cpus = self.ray.cluster_resources().get("CPU", 0)
            if cpus < len(chunks):  # the actors would wait for CPUs forever
                raise WorkerError(f"{len(chunks)} training-env actors need {len(chunks)} CPUs; the Ray cluster "
                                  f"has {cpus:g}: lower env.workers")
            actor = self.ray.remote(_SlotsActor).options(num_cpus=1, max_restarts=0, max_task_retries=0)
            self._actors = [actor.remote(factory, list(c)) for c in chunks]
            self.pids()  # every actor built, or the first one's error
        except BaseException:
            self.close()
            raise

    def call(self, request: str, payloads: Sequence[Any]) -> list[Any]:
        """Every worker's reply to ``request`` (``payloads``: one per worker)."""
        return self._get([a.call.remote(request, p) for a, p in zip(self._actors, payloads)])

    def pids(self) -> list[int]:
        """The process id of each actor (on its node)."""
        return self._get([a.pid.remote() for a in self._actors])

    def _get(self, refs: list) -> list[Any]:
        E = self.ray.exceptions
        out = []
        for k, ref in enumerate(refs):
            try:
                out.append(self.ray.get(ref))
            except E.RayActorError as exc:  # it died, or its constructor raised (the text has the traceback)
                raise WorkerError(f"training-env worker {k} (a Ray actor) died or could not start: {exc}") from exc
            except E.RayTaskError as exc:
                raise WorkerError(f"training-env worker {k} failed:\n{exc}") from exc
        return out

    def close(self) -> None:
        for a in self._actors:
            try:
                self.ray.kill(a)
            except Exception:  # already dead, or the cluster is gone
                pass
        self._actors = []
        if self._started:
            self._started = False
            self.ray.shutdown()


def start_workers(backend: str | None, factory: Factory, chunks: Sequence[list[int]],
                  address: str | None = None) -> InProcessWorkers | ProcessWorkers | RayWorkers:
    """The workers of ``chunks`` (one list of slot indices each): ``None`` in this process,
    else one of :data:`WORKERS_BACKENDS` (``address``: a Ray cluster, with ``"ray"``)."""
    if backend is None:
        return InProcessWorkers(factory, chunks)
    if backend == "process":
        return ProcessWorkers(factory, chunks)
    if backend == "ray":
        return RayWorkers(factory, chunks, address)
    raise ValueError(f"workers_backend must be one of {list(WORKERS_BACKENDS)}, got {backend!r}")
