"""A progress bar on stderr: runs done of all, percentage, rate and time left (no dependency).

On a terminal the line is redrawn in place (at most ten times a second); into a file or a
pipe (``--progress``) a new line is written at most every few seconds, and always at the end.
"""
from __future__ import annotations

import sys
import time

#: Width of the bar [characters].
BAR_WIDTH = 24


def format_duration(seconds: float) -> str:
    """``'42 s'``, ``'3 min 05 s'``, ``'2 h 03 min'``."""
    seconds = int(round(seconds))
    if seconds < 60:
        return f'{seconds} s'
    if seconds < 3600:
        return f'{seconds // 60} min {seconds % 60:02d} s'
    return f'{seconds // 3600} h {seconds % 3600 // 60:02d} min'


def format_progress(done: int, total: int, elapsed_s: float, initial: int = 0,
                    label: str = 'sweep') -> str:
    """One progress line.

    Parameters
    ----------
    done, total : int
        Runs done (those of an earlier, resumed session included) and in all.
    elapsed_s : float
        Time since this session started [s].
    initial : int
        Runs that were done before this session (they count in ``done``, not in the rate).
    label : str
        What runs.

    Returns
    -------
    str
        E.g. ``sweep  50/200 runs  25.0 % [######------------------] 5.00 runs/s  ETA 30 s``.
    """
    fraction = done / total if total else 1.0
    filled = int(BAR_WIDTH * fraction)
    bar = '#' * filled + '-' * (BAR_WIDTH - filled)
    width = len(str(total))
    rate = (done - initial) / elapsed_s if elapsed_s > 0 and done > initial else None
    if done >= total:
        tail = f'done in {format_duration(elapsed_s)}'
    elif rate is None:
        tail = 'ETA -'
    else:
        tail = f'ETA {format_duration((total - done) / rate)}'
    rate_text = '- runs/s' if rate is None else f'{rate:.2f} runs/s'
    return (f'{label} {done:{width}d}/{total} runs {100 * fraction:5.1f} % [{bar}] '
            f'{rate_text}  {tail}')


class ProgressBar:
    """``progress(done, total)`` callback that draws :func:`format_progress` on a stream.

    Parameters
    ----------
    stream : file or None
        Where to draw (default ``sys.stderr``).
    initial : int
        Runs already done when the session starts (a resumed sweep).
    tty : bool or None
        Redraw in place; default: whether ``stream`` is a terminal.
    clock : callable
        Seconds, monotonic (for tests).
    """

    def __init__(self, stream=None, initial: int = 0, tty: bool | None = None,
                 clock=time.monotonic, label: str = 'sweep'):
        self.stream = sys.stderr if stream is None else stream
        self.tty = self.stream.isatty() if tty is None else tty
        self.interval_s = 0.1 if self.tty else 5.0
        self.initial = initial
        self.clock = clock
        self.label = label
        self.start_s = clock()
        self._last_s = None
        self._drawn = False

    def __call__(self, done: int, total: int) -> None:
        now = self.clock()
        final = done >= total
        if not final and self._last_s is not None and now - self._last_s < self.interval_s:
            return
        self._last_s = now
        line = format_progress(done, total, now - self.start_s, self.initial, self.label)
        if self.tty:
            # \x1b[K clears what a longer earlier line left on the right.
            self.stream.write('\r' + line + '\x1b[K' + ('\n' if final else ''))
        else:
            self.stream.write(line + '\n')
        self._drawn = not final
        self.stream.flush()

    def close(self) -> None:
        """End a line left open on a terminal (an interrupted sweep)."""
        if self.tty and self._drawn:
            self.stream.write('\n')
            self.stream.flush()
            self._drawn = False
