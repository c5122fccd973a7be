"""Progress bars for people: redrawn in place on a terminal, a few plain lines in a log.

Every long loop of the repository (planning, evaluation, training, the baselines' search) shows its
progress through `progress_bar`. On a terminal it is an ordinary tqdm bar. When stderr is not a terminal
(a log file, `make ... 2>&1 | tee`, a CI job) tqdm would still redraw the bar with carriage returns
ten times a second, thousands of "lines" per run; there the bar is written as one plain line every
`LOG_INTERVAL_S` seconds and once at the end.
"""
from __future__ import annotations

import sys

from tqdm import tqdm

LOG_INTERVAL_S = 30.0   # s between two lines of a bar in a log


class _LogLines:
    """A stream for tqdm that turns each redraw into one line of its own (no carriage returns, no padding)."""

    def __init__(self, stream):
        self.stream = stream

    def write(self, text: str) -> None:
        line = text.replace("\r", "").rstrip()
        if line:
            self.stream.write(line + "\n")

    def flush(self) -> None:
        self.stream.flush()


class _LogBar(tqdm):
    """tqdm whose postfix and description changes wait for the next line instead of writing one each."""

    def set_postfix(self, ordered_dict=None, refresh=True, **kwargs):
        super().set_postfix(ordered_dict, refresh=False, **kwargs)

    def set_description(self, desc=None, refresh=True):
        super().set_description(desc, refresh=False)


def progress_bar(*, disable: bool = False, **kwargs) -> tqdm:
    """A tqdm bar (same keyword arguments: total, desc, unit, initial, unit_scale, ...) on stderr that does
    not flood a log: in place on a terminal, else a line every LOG_INTERVAL_S seconds and one at the end."""
    stream = sys.stderr
    if disable or stream is None:
        return tqdm(disable=True, **kwargs)
    if stream.isatty():
        return tqdm(file=stream, dynamic_ncols=True, **kwargs)
    return _LogBar(file=_LogLines(stream), mininterval=LOG_INTERVAL_S, maxinterval=LOG_INTERVAL_S, miniters=1,
                ncols=100, **kwargs)
