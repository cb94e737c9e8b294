"""What every command line of the package shares: the exit status of bad input."""
from __future__ import annotations

import sys


def run_command(prog: str, func, *args) -> int:
    """``func(*args)`` as a command's exit status: its return value (0 for None), or 2 for bad
    input (``ValueError``, ``FileNotFoundError``), printed as ``<prog>: error: <message>``."""
    try:
        status = func(*args)
    except (ValueError, FileNotFoundError) as exc:
        print(f'{prog}: error: {exc}', file=sys.stderr)
        return 2
    return 0 if status is None else status
