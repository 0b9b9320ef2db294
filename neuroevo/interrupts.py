"""Stopping a run cleanly on SIGINT (Ctrl-C) or SIGTERM.

Inside `deferred` (the command line enters it for the whole command), the first such signal
only asks the run to stop: the generation under way ends, a checkpoint is written and
`Interrupted` is raised at that boundary (``neuroevo.run.Run.stop_if_asked``). A second signal
raises `Interrupted` at once, wherever the run is; every write is atomic, so the last
checkpoint stays whole. `Interrupted` is a ``KeyboardInterrupt``, which no ``except
Exception`` (a compile's fallback, a task's error handling) swallows.
"""
import contextlib
import signal
import sys

SIGNALS = (signal.SIGINT, signal.SIGTERM)
_requested = []  # the signal numbers received inside `deferred`


class Interrupted(KeyboardInterrupt):
    """The run stopped on a signal; ``signum`` is its number, ``exit_status`` 128 + it."""

    def __init__(self, signum):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.exit_status = 128 + signum


def _ask(signum, frame):
    _requested.append(signum)
    if len(_requested) > 1:
        raise Interrupted(signum)
    print(f"neuroevo: {signal.Signals(signum).name}: stopping at the end of this generation "
          "(send it again to stop at once)", file=sys.stderr)


@contextlib.contextmanager
def deferred():
    """Within the block, SIGINT and SIGTERM ask the run to stop (see the module docstring);
    the previous handlers are restored after it."""
    previous = {number: signal.signal(number, _ask) for number in SIGNALS}
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
        _requested.clear()


def requested():
    """The number of the signal that asked the run to stop, or None."""
    return _requested[0] if _requested else None
