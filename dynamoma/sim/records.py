"""Trial records of the DOMM benchmark on disk: one JSON object per line (JSONL), appended
as each trial ends, plus the checks and the lock that keep a run's file safe.

A record is flat and self-contained: ``controller``, ``setting`` (the scenario's name),
``seed`` (the episode seed), ``grasp_source``, the scenario's ``scenario_setting``,
``scenario_episode_steps`` and ``scenario_digest``, the episode result's fields, ``wall_s``
and ``error`` (see ``docs/benchmark/README.md`` for the full schema). A trial is
identified by :func:`trial_key`: ``(controller, setting, seed)``.

Writes are line-atomic in practice: each line is written with one ``write`` call, flushed
and fsynced with SIGINT blocked, and a torn last line (a killed process) is ignored by
:func:`load_records` and cut off by :class:`RecordFile` before it appends again.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import math
import os
import signal
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "RECORD_SCHEMA",
    "OutputError",
    "RecordFile",
    "check_output",
    "load_records",
    "scenario_digest",
    "to_json",
    "trial_key",
]

RECORD_SCHEMA = 2

TrialKey = tuple[str, str, int]


class OutputError(ValueError):
    """The output path cannot be used (not writable, a folder, exists, locked...)."""


def trial_key(record: dict[str, Any]) -> TrialKey:
    """``(controller, setting, seed)``: what makes a trial unique in a run's file."""
    return (str(record["controller"]), str(record["setting"]), int(record["seed"]))


def scenario_digest(scenario_dict: dict[str, Any]) -> str:
    """A short hash of a scenario's fields except ``seed`` (episodes depend on the seed
    given to ``reset``, not on the scenario's own seed): two runs with the same digest
    play the same episode for the same seed."""
    fields = {k: v for k, v in scenario_dict.items() if k != "seed"}
    text = json.dumps(fields, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def to_json(x: Any) -> Any:
    """``x`` with numpy scalars/arrays turned into Python values and non-finite floats
    into ``None`` (strict JSON has no NaN)."""
    if isinstance(x, dict):
        return {str(k): to_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_json(v) for v in x]
    if isinstance(x, np.ndarray):
        return to_json(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def check_output(path: str | Path, exists_ok: bool) -> Path:
    """Fail with :class:`OutputError` unless ``path`` can be written: not a folder, its
    parent an existing writable folder (created if missing and its own parent allows),
    and not an existing file unless ``exists_ok``. Returns the path."""
    p = Path(path)
    if p.is_dir():
        raise OutputError(f"{p} is a directory; give a file path")
    parent = p.parent
    if not parent.exists():
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"cannot create the folder {parent}: {exc.strerror or exc}") from None
    if not parent.is_dir():
        raise OutputError(f"{parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"the folder {parent} is not writable")
    if p.exists():
        if not exists_ok:
            raise OutputError(f"{p} exists; pass --resume to continue it or --overwrite to replace it")
        if not os.access(p, os.R_OK | os.W_OK):
            raise OutputError(f"{p} is not readable and writable")
    return p


def load_records(path: str | Path) -> list[dict[str, Any]]:
    """The records of a JSONL file, in file order. A torn last line (no newline, not
    valid JSON: the writer was killed mid-line) is skipped; a bad line elsewhere raises
    ``ValueError`` naming the line."""
    p = Path(path)
    text = p.read_text()
    lines = text.split("\n")
    out = []
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as exc:
            if i == len(lines):  # last line, no newline after it: torn write
                break
            raise ValueError(f"{p}:{i}: not a JSON record ({exc.msg})") from None
        if not isinstance(rec, dict) or not {"controller", "setting", "seed"} <= set(rec):
            raise ValueError(f"{p}:{i}: a record needs controller, setting and seed")
        out.append(rec)
    return out


class RecordFile:
    """A JSONL record file held by one run: ``open()`` takes ``<path>.lock`` with a
    non-blocking ``flock`` (a second run on the same file fails with
    :class:`OutputError`), truncates the file (``overwrite``) or cuts a torn last line;
    :meth:`append` writes one record durably; ``close()`` releases the lock.
    Use it as a context manager."""

    def __init__(self, path: str | Path, overwrite: bool = False) -> None:
        self.path = Path(path)
        self.lock_path = self.path.with_name(self.path.name + ".lock")
        self.overwrite = overwrite
        self._lock_fd: int | None = None
        self._fh = None

    def __enter__(self) -> "RecordFile":
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        """Take the lock, then open the file for appending."""
        self._lock_fd = _take_lock(self.lock_path, self.path)
        try:
            if self.overwrite or not self.path.exists():
                self.path.write_text("")
            else:
                _cut_torn_tail(self.path)
            self._fh = open(self.path, "a", encoding="utf-8")
        except BaseException:
            self._release()
            raise

    def append(self, record: dict[str, Any]) -> None:
        """Write ``record`` as one line, flushed and fsynced; Ctrl-C and SIGTERM wait until it is."""
        if self._fh is None:
            raise RuntimeError("RecordFile is not open")
        line = json.dumps(to_json(record), allow_nan=False) + "\n"
        old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        try:
            self._fh.write(line)
            self._fh.flush()
            os.fsync(self._fh.fileno())
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)

    def close(self) -> None:
        """Close the file and release the lock (idempotent)."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        self._release()

    def _release(self) -> None:
        if self._lock_fd is not None:
            try:  # unlink while still holding it: a waiting opener re-checks the inode
                os.unlink(self.lock_path)
            except OSError:
                pass
            os.close(self._lock_fd)
            self._lock_fd = None


def _take_lock(lock_path: Path, target: Path) -> int:
    for _ in range(10):
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise OutputError(
                    f"another run is writing {target} (it holds {lock_path}); wait for it or choose another --out"
                ) from None
            raise
        try:  # the holder we waited on may have unlinked the file: lock the current one
            same = os.fstat(fd).st_ino == os.stat(lock_path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
            return fd
        os.close(fd)
    raise OutputError(f"could not take the lock {lock_path}")


def _cut_torn_tail(path: Path) -> None:
    with open(path, "rb+") as fh:
        data = fh.read()
        if data and not data.endswith(b"\n"):
            fh.truncate(data.rfind(b"\n") + 1)

