"""Stand-in benchmark episodes for the backend tests: no simulator, an outcome that
depends on the seed only, and tries that hang or kill their own worker process.

The callables are pickled by reference to this module, so the worker processes (a local
pool or Ray) import it as the tests do (``tests/sim`` is on their ``sys.path``)."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path


def quick_episode(scenario, controller, seed, grasp_source, cache_dir, env_cache, pause: float = 0.0):
    """The record fields of a trial whose outcome depends on the seed only; ``pause`` (s)
    keeps a worker busy (so that several hold a trial at once)."""
    grasp = seed % 2 == 0
    if pause:
        time.sleep(pause)
    return dict(object=f"obj{seed % 3}", steps=50 + seed, closed=True, gaze=grasp, grasp=grasp,
                grasp_strict=False, hold=grasp, outcome="held" if grasp else "missed", episode_steps=60 + seed,
                release_step=None, pos_error=0.01 * seed, rot_error_deg=1.5 * seed, timing_ms={"controller": 1.0})


def paused_episode(scenario, controller, seed, grasp_source, cache_dir, env_cache):
    """:func:`quick_episode` taking 0.05 s."""
    return quick_episode(scenario, controller, seed, grasp_source, cache_dir, env_cache, pause=0.05)


class Tries:
    """Counts each trial's tries in files under ``folder`` (the tries run in other
    processes); trial ``victim`` = ``(controller, seed)`` misbehaves (subclasses say how),
    every other try plays ``episode``."""

    def __init__(self, folder: Path, victim: tuple[str, int], episode=quick_episode) -> None:
        self.folder, self.victim, self.episode = folder, victim, episode

    def note(self, controller, seed) -> int:
        path = self.folder / f"tries_{controller}_{seed}"
        with open(path, "a") as f:
            f.write(f"{os.getpid()}\n")
        return len(path.read_text().split())

    def pids(self, controller, seed) -> list[int]:
        path = self.folder / f"tries_{controller}_{seed}"
        return [int(x) for x in path.read_text().split()] if path.exists() else []


class HangOnFirstTry(Tries):
    """The victim publishes its worker's PID (``victim.pid``) on its first try and hangs:
    the test kills that process from outside."""

    def __call__(self, scenario, controller, seed, *args):
        n = self.note(controller, seed)
        if (controller, seed) == self.victim and n == 1:
            tmp = self.folder / "victim.pid.tmp"
            tmp.write_text(str(os.getpid()))
            tmp.rename(self.folder / "victim.pid")
            time.sleep(120)
        return self.episode(scenario, controller, seed, *args)


class DieEveryTry(Tries):
    """The victim kills its own worker process on every try."""

    def __call__(self, scenario, controller, seed, *args):
        self.note(controller, seed)
        if (controller, seed) == self.victim:
            os.kill(os.getpid(), signal.SIGKILL)
        return self.episode(scenario, controller, seed, *args)


def kill_the_victim(folder: Path, timeout: float = 60.0) -> tuple[threading.Thread, list[int]]:
    """Start a thread that waits (at most ``timeout`` s) for :class:`HangOnFirstTry`'s
    ``victim.pid`` in ``folder`` and kills that process (``kill -9``, from outside,
    mid-trial); the thread and the list it appends the killed PID to."""
    killed: list[int] = []

    def killer() -> None:
        pid_file = folder / "victim.pid"
        deadline = time.monotonic() + timeout
        while not pid_file.exists() and time.monotonic() < deadline:
            time.sleep(0.02)
        if pid_file.exists():
            pid = int(pid_file.read_text())
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    thread = threading.Thread(target=killer, daemon=True)
    thread.start()
    return thread, killed
