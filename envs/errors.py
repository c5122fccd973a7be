"""User-facing errors: one line that names the problem, never a traceback."""
from __future__ import annotations

import signal
import sys
from typing import Callable


class UserError(Exception):
    """A problem with what the user gave us (a name, a file, a number), fixable by the user."""


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def run_cli(main: Callable[[], object]) -> None:
    """Run a command-line entry point; a UserError becomes `error: <message>` and exit code 2.

    SIGTERM (`kill`, a scheduler's stop) is handled as Ctrl-C, so long runs save their checkpoint."""
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        main()
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
