"""Checks of output files before a run writes them (no ROS)."""
from __future__ import annotations

import os
import shutil
from pathlib import Path


def check_output_path(path, min_free_bytes: int = 0, overwrite: bool = False,
                      what: str = 'output path') -> Path:
    """Refuse an output file that cannot be written, or must not be, before a run starts.

    Parameters
    ----------
    path : path-like
        The file to be written.
    min_free_bytes : int
        Free space the file system must have [bytes].
    overwrite : bool
        Whether an existing regular file may be replaced (the user asked, ``--overwrite``).
    what : str
        What the path is, for the messages (e.g. ``--record``).

    Returns
    -------
    Path
        The path with its directory resolved (the file name itself is never resolved: a
        symbolic link is refused, not followed into another file).

    Raises
    ------
    ValueError
        If the path is a symbolic link, a directory or not a regular file, exists and
        ``overwrite`` is false, its directory does not exist or is not writable, or the file
        system has less than ``min_free_bytes`` free; the message names the path and the
        figures.
    """
    given = Path(path).expanduser()
    if given.name in ('', '.', '..') or str(path).endswith(os.sep):
        raise ValueError(f'{what} = {str(path)!r} is a directory; give a file name')
    if given.is_symlink():
        raise ValueError(f'{what} = {str(path)!r} is a symbolic link (to '
                         f'{os.readlink(given)!r}); give the file itself, links are not '
                         'followed')
    folder = given.parent.resolve()
    out = folder / given.name
    if out.is_dir():
        raise ValueError(f'{what} = {str(out)!r} is a directory; give a file name')
    if out.exists() and not out.is_file():
        raise ValueError(f'{what} = {str(out)!r} is not a regular file')
    if out.exists() and not overwrite:
        raise ValueError(f'{what} = {str(out)!r} exists; give --overwrite to replace it, or '
                         'another name')
    if not folder.is_dir():
        raise ValueError(f'{what} = {str(out)!r}: directory {str(folder)!r} does not exist')
    if not os.access(folder, os.W_OK | os.X_OK) or (out.exists() and not os.access(out, os.W_OK)):
        raise ValueError(f'{what} = {str(out)!r} is not writable')
    probe = folder / f'.{out.name}.probe-{os.getpid()}'
    try:
        with open(probe, 'wb') as stream:
            stream.write(b'\0' * 4096)
            stream.flush()
            os.fsync(stream.fileno())
    except OSError as exc:
        raise ValueError(f'{what} = {str(out)!r} cannot be written: {exc.strerror}') from None
    finally:
        try:
            probe.unlink()
        except OSError:
            pass
    free = shutil.disk_usage(folder).free
    if free < min_free_bytes:
        raise ValueError(f'{what} = {str(out)!r}: {free} bytes free on its file system, '
                         f'{min_free_bytes} needed (allowed range [{min_free_bytes}, inf))')
    return out


def check_output_dir(path, names, overwrite: bool = False, what: str = '--out') -> Path:
    """Refuse an output directory, before a run, if writing ``names`` in it must not happen.

    The directory may exist (it is created otherwise, with its parents); each of ``names``
    is checked by :func:`check_output_path` (an existing one is refused unless
    ``overwrite``), so that a run never stops half-way through its outputs.

    Returns
    -------
    Path
        The directory.
    """
    folder = Path(path).expanduser()
    if folder.is_symlink():
        raise ValueError(f'{what} = {str(path)!r} is a symbolic link (to '
                         f'{os.readlink(folder)!r}); give the directory itself')
    if folder.exists() and not folder.is_dir():
        raise ValueError(f'{what} = {str(path)!r} is not a directory; give a directory')
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f'{what} = {str(path)!r} cannot be created: {exc.strerror}') from None
    for name in names:
        check_output_path(folder / name, overwrite=overwrite, what=f'{what} file')
    return folder


def partial_path(out: Path) -> Path:
    """A temporary name beside ``out`` to write it under before renaming it into place."""
    return out.with_name(f'.{out.name}.partial-{os.getpid()}')
