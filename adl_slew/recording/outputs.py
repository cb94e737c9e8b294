"""Checks of output files before a run writes them (no ROS)."""
from __future__ import annotations

import os
import shutil
from pathlib import Path


def check_output_path(path, min_free_bytes: int = 0) -> Path:
    """Refuse an output file that cannot be written, before a run starts.

    Parameters
    ----------
    path : path-like
        The file to be (over)written.
    min_free_bytes : int
        Free space the file system must have [bytes].

    Returns
    -------
    Path
        The resolved path.

    Raises
    ------
    ValueError
        If the directory does not exist or is not writable, the path is a directory or not
        a regular file, or the file system has less than ``min_free_bytes`` free; the
        message names the path and the figures.
    """
    out = Path(path).expanduser().resolve()
    folder = out.parent
    if out.is_dir():
        raise ValueError(f'output path {str(out)!r} is a directory; give a file name')
    if out.exists() and not out.is_file():
        raise ValueError(f'output path {str(out)!r} is not a regular file')
    if not folder.is_dir():
        raise ValueError(f'output path {str(out)!r}: directory {str(folder)!r} does not exist')
    if not os.access(folder, os.W_OK | os.X_OK) or (out.exists() and not os.access(out, os.W_OK)):
        raise ValueError(f'output path {str(out)!r} is not writable')
    probe = folder / f'.{out.name}.probe-{os.getpid()}'
    try:
        with open(probe, 'wb') as stream:
            stream.write(b'\0' * 4096)
            stream.flush()
            os.fsync(stream.fileno())
    except OSError as exc:
        raise ValueError(f'output path {str(out)!r} cannot be written: {exc.strerror}') from None
    finally:
        try:
            probe.unlink()
        except OSError:
            pass
    free = shutil.disk_usage(folder).free
    if free < min_free_bytes:
        raise ValueError(f'output path {str(out)!r}: {free} bytes free on its file system, '
                         f'{min_free_bytes} needed (allowed range [{min_free_bytes}, inf))')
    return out
