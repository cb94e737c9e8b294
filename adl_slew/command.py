"""What every command line of the package shares: the exit status of bad input."""
from __future__ import annotations

import argparse
import sys


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose errors are one line on stderr (exit status 2), like
    every other bad input of the package (the usage is one ``-h`` away)."""

    def error(self, message: str):
        self.exit(2, f'{self.prog}: error: {one_line(message)} (see {self.prog} -h)\n')


def one_line(text) -> str:
    """``text`` with its line breaks and runs of blanks made single spaces."""
    return ' '.join(str(text).split())


def run_command(prog: str, func, *args) -> int:
    """``func(*args)`` as a command's exit status: its return value (0 for None), or 2 for bad
    input (``ValueError``, ``FileNotFoundError``), printed in one line as
    ``<prog>: error: <message>``."""
    try:
        status = func(*args)
    except (ValueError, FileNotFoundError) as exc:
        print(f'{prog}: error: {one_line(exc)}', file=sys.stderr)
        return 2
    return 0 if status is None else status
