"""User-facing errors: one line that names the problem, never a traceback."""
from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Callable


class UserError(Exception):
    """A problem with what the user gave us (a name, a file, a number), fixable by the user."""


_deferring = 0          # depth of `interrupts_deferred` blocks open on the main thread
_pending = False        # a stop arrived inside one of them


def _interrupt(signum, frame) -> None:
    global _pending
    if _deferring:
        _pending = True
        return
    raise KeyboardInterrupt


@contextmanager
def interrupts_deferred() -> Iterator[None]:
    """Hold Ctrl-C / SIGTERM (as handled by `run_cli`) until the block ends, then raise KeyboardInterrupt.

    For the main thread's waits on worker threads: an interrupt raised inside `Condition.wait` can
    leave the lock released twice ("RuntimeError: cannot release un-acquired lock"), so the run
    would die with a traceback instead of saving its checkpoint, and the workers would go on
    stepping sims the handler is about to read. On other threads it does nothing (signal handlers
    run on the main thread only)."""
    global _deferring, _pending
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _deferring += 1
    try:
        yield
    finally:
        _deferring -= 1
        if not _deferring and _pending:
            _pending = False
            raise KeyboardInterrupt


def run_cli(main: Callable[[], object]) -> None:
    """Run a command-line entry point; a UserError becomes `error: <message>` and exit code 2.

    Ctrl-C and SIGTERM (`kill`, a scheduler's stop) raise KeyboardInterrupt, so long runs save
    their checkpoint; inside `interrupts_deferred` blocks they wait for the block's end."""
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        main()
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    except BrokenPipeError:
        # the reader of stdout went away (`| head`): stop quietly, as a shell tool does
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        sys.exit(141)
