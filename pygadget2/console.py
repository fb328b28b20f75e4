"""Standard output of a command-line run: GADGET-2's lines, flushed at most once a second
while the steps are fast (spec: logs.md §7, stdout).

GADGET-2 calls `fflush(stdout)` after each of its lines.  Under `mpiexec` every flushed write
wakes the launcher's proxy, which reads the pipe and writes the file; on a machine whose cores
all run ranks, the proxy takes a core from one rank for a moment, and the other ranks wait for
that rank at the next collective.  gassphere at 2 ranks prints 15 lines in each of its 890
steps of about 10 ms, and ran 0.90-0.93x as long with its flushes held back as below
(farm-bench, two series of 4 pairs against the line-by-line flushes).

So while the steps are fast (the previous one took less than FAST_STEP_S), a flush is held
back until MAX_HOLD_S have passed since the last one; after a slower step, and when the run
ends, stops or fails, every flush is carried out at once, as GADGET-2's.  The bytes written are
the same, in the same order (a write to stderr flushes stdout first); only the moment they
reach the file changes, by at most MAX_HOLD_S plus the phase that follows a held line.
This holds even under PYTHONUNBUFFERED: the run writes through its own buffer.

Only the command line installs this (:func:`installed`); :class:`pygadget2.Simulation` leaves
the caller's streams alone, and :func:`step_done` does nothing there.
"""

import contextlib
import io
import sys
import time

FAST_STEP_S = 0.5
MAX_HOLD_S = 1.0
BUFFER_BYTES = 1 << 16


class HeldStdout:
    """A text stream that forwards writes to `stream` and holds flushes back while `holding`
    (at most MAX_HOLD_S after the last flush carried out)."""

    def __init__(self, stream, clock=time.monotonic):
        self._stream = stream
        self._clock = clock
        self.holding = False
        self._last_flush = clock()

    def write(self, text):
        return self._stream.write(text)

    def flush(self):
        if self.holding and self._clock() - self._last_flush < MAX_HOLD_S:
            return
        self.flush_now()

    def flush_now(self):
        self._stream.flush()
        self._last_flush = self._clock()

    def __getattr__(self, name):
        return getattr(self._stream, name)


class StderrAfterStdout:
    """sys.stderr that first writes out what stdout holds, so that the two keep their order."""

    def __init__(self, stream, stdout: HeldStdout):
        self._stream = stream
        self._stdout = stdout

    def write(self, text):
        self._stdout.flush_now()
        return self._stream.write(text)

    def __getattr__(self, name):
        return getattr(self._stream, name)


def buffered_like(stream):
    """A block-buffered text stream on `stream`'s file descriptor (its encoding and errors);
    `stream` itself if it has no descriptor (a test's capture)."""
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, ValueError):
        return stream
    raw = io.FileIO(fd, "w", closefd=False)
    return io.TextIOWrapper(io.BufferedWriter(raw, BUFFER_BYTES), encoding=stream.encoding,
                            errors=stream.errors)


@contextlib.contextmanager
def installed():
    """sys.stdout as a :class:`HeldStdout` (and sys.stderr ordered after it) for the block;
    on leaving it, everything is flushed and the original streams are put back."""
    old_out, old_err = sys.stdout, sys.stderr
    old_out.flush()
    held = HeldStdout(buffered_like(old_out))
    sys.stdout = held
    sys.stderr = StderrAfterStdout(old_err, held)
    try:
        yield held
    finally:
        sys.stdout, sys.stderr = old_out, old_err
        held.holding = False
        held.flush_now()


def release() -> None:
    """Carry out every flush from now on and flush what is held (errors, aborts, the end)."""
    out = sys.stdout
    if isinstance(out, HeldStdout):
        out.holding = False
        out.flush_now()


def step_done(step_seconds: float) -> None:
    """After each step of the main loop: hold flushes during the next step if this one was
    fast, and flush (unless held) what the step printed."""
    out = sys.stdout
    if isinstance(out, HeldStdout):
        out.holding = step_seconds < FAST_STEP_S
        out.flush()
