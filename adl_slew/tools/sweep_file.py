"""A sweep's results file: JSON lines, the sweep's parameters first, then one row per run as
it arrives (no ROS).

Each row is flushed when its task finishes, so a sweep that is interrupted (Ctrl-C, a killed
machine) keeps every run it finished; ``adl-slew sweep --resume`` reads them back, checks that
the file holds the same sweep (its header) and runs only the others. A last line cut short
by the interruption is dropped.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

#: Name of the results file in ``adl-slew sweep --out DIR``.
RESULTS_NAME = 'sweep.jsonl'


def first_difference(there, here, path: str = ''):
    """The first place where two JSON values differ: ``(path, there, here)`` or None."""
    if isinstance(there, dict) and isinstance(here, dict):
        for key in list(there) + [k for k in here if k not in there]:
            if key not in there or key not in here:
                return (f'{path}.{key}'.lstrip('.'), there.get(key), here.get(key))
            found = first_difference(there[key], here[key], f'{path}.{key}')
            if found:
                return found
        return None
    if isinstance(there, list) and isinstance(here, list) and len(there) == len(here):
        for i, (a, b) in enumerate(zip(there, here)):
            found = first_difference(a, b, f'{path}[{i}]')
            if found:
                return found
        return None
    return None if there == here else (path.lstrip('.'), there, here)


def _short(value, limit: int = 80) -> str:
    text = json.dumps(value)
    return text if len(text) <= limit else text[:limit - 3] + '...'


def read_results(path) -> tuple:
    """Header and rows of a results file.

    Returns
    -------
    (dict, list of dict, int)
        The header, the complete rows in file order, and the byte length of the complete
        lines (a last line without its newline, cut by an interruption, is not counted).

    Raises
    ------
    ValueError
        If the file is not a sweep's results file, or a complete line is not JSON.
    """
    path = Path(path)
    data = path.read_bytes()
    end = data.rfind(b'\n') + 1
    lines = data[:end].split(b'\n')[:-1]
    try:
        header = json.loads(lines[0]) if lines else None
    except ValueError:
        header = None
    if not isinstance(header, dict) or 'adl_slew_sweep' not in header:
        raise ValueError(f'{str(path)!r} is not a sweep results file (no header line; '
                         'allowed: a file adl-slew sweep --out wrote)')
    rows = []
    for number, line in enumerate(lines[1:], start=2):
        try:
            rows.append(json.loads(line))
        except ValueError:
            raise ValueError(f'{str(path)!r} line {number} is not JSON (allowed: one row '
                             'per line as adl-slew sweep writes)') from None
    return header, rows, end


class ResultsFile:
    """Writes a sweep's results file: its header, then rows as they arrive, each flushed.

    Parameters
    ----------
    path : path-like
        The file.
    spec : SweepSpec
        The sweep (its header and the index of each row).
    resume : bool
        Continue the sweep the file holds (refused if it holds another); rows already in it
        are :attr:`done`. A missing file starts afresh.
    overwrite : bool
        Replace an existing file. Without it or ``resume`` an existing file is refused.
    """

    def __init__(self, path, spec, resume: bool = False, overwrite: bool = False):
        if resume and overwrite:
            raise ValueError('--resume with --overwrite: allowed one of them (continue the '
                             'sweep in the file, or replace the file)')
        self.path = Path(path)
        self.done: dict = {}
        #: Rows in the file (those read back and those written since).
        self.count = 0
        header = spec.header()
        # A JSON round trip, so that the header compares equal to the one read back.
        header = json.loads(json.dumps(header))
        if self.path.exists() and not (resume or overwrite):
            raise ValueError(f'output {str(self.path)!r} exists (allowed: --resume to '
                             'continue its sweep, --overwrite to replace it)')
        if resume and self.path.exists():
            there, rows, end = read_results(self.path)
            diff = first_difference(there, header)
            if diff:
                name, old, new = diff
                raise ValueError(f'--resume: {str(self.path)!r} holds another sweep ({name} = '
                                 f'{_short(old)} there, {_short(new)} here; allowed: the same '
                                 'sweep, or --overwrite to replace it)')
            for row in rows:
                self.done.setdefault(spec.run_index(row), row)
            self.count = len(self.done)
            self._stream = open(self.path, 'r+b')
            self._stream.truncate(end)
            self._stream.seek(end)
        else:
            self._stream = open(self.path, 'wb')
            self._write_line(header)
            self._stream.flush()

    def _write_line(self, value) -> None:
        self._stream.write(json.dumps(value).encode() + b'\n')

    def write(self, rows) -> None:
        """Append ``(index, row)`` pairs and flush them to the file."""
        for _, row in rows:
            self._write_line(row)
            self.count += 1
        self._stream.flush()
        os.fsync(self._stream.fileno())

    def close(self) -> None:
        self._stream.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
