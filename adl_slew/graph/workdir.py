"""Temporary work folders of graph runs that do not outlive their run.

A run removes its folder however it ends (:func:`remove_work_dir` in a ``finally``; SIGINT
and SIGTERM reach that ``finally`` through the bringup's handlers). Only SIGKILL leaves one
behind: each folder holds the pid and start time of its process, so the next run removes the
folders whose process is gone (:func:`remove_stale_work_dirs`), and never one whose process
still runs.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

OWNER_FILE = 'owner.pid'


def _start_time(pid: int) -> str | None:
    """The start time of process ``pid`` (clock ticks since boot, Linux), None if unknown."""
    try:
        stat = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return None
    # The command name (field 2) may hold spaces; the fields after its ')' are fixed.
    return stat.rpartition(')')[2].split()[19]


def _alive(pid: int, start: str | None) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's process: not ours to judge
    # The pid may have been reused by a newer process: the start time tells them apart.
    return start is None or _start_time(pid) in (None, start)


def remove_stale_work_dirs(prefix: str, folder: str | None = None) -> list:
    """Remove the ``prefix*`` folders in ``folder`` (default the temporary directory) whose
    owner process no longer exists; folders without an owner file are left alone (nothing
    proves they are stale). Returns the folders removed."""
    removed = []
    for path in Path(folder or tempfile.gettempdir()).glob(prefix + '*'):
        try:
            pid_text, _, start = (path / OWNER_FILE).read_text().partition(' ')
            pid = int(pid_text)
        except (OSError, ValueError):
            continue
        if path.is_dir() and not path.is_symlink() and not _alive(pid, start.strip() or None):
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    return removed


def make_work_dir(prefix: str) -> Path:
    """A new temporary folder owned by this process (stale ones of ``prefix`` removed)."""
    remove_stale_work_dirs(prefix)
    work = Path(tempfile.mkdtemp(prefix=prefix))
    (work / OWNER_FILE).write_text(f'{os.getpid()} {_start_time(os.getpid()) or ""}')
    return work


def remove_work_dir(work: Path) -> None:
    """Remove a folder made by :func:`make_work_dir`, with whatever is left in it."""
    shutil.rmtree(work, ignore_errors=True)
