"""Standard output held back during fast steps (pygadget2/console.py): the same bytes in the
same order, flushes carried out at most MAX_HOLD_S late, everything out at the end."""

import io
import os
import subprocess
import sys
import textwrap

from pygadget2 import console


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


class CountingStream(io.StringIO):
    def __init__(self):
        super().__init__()
        self.flushes = 0

    def flush(self):
        self.flushes += 1


def test_flushes_are_held_only_while_holding_and_not_beyond_max_hold():
    clock = Clock()
    inner = CountingStream()
    out = console.HeldStdout(inner, clock)
    out.write("a\n")
    out.flush()
    assert inner.flushes == 1  # not holding: every flush is carried out
    out.holding = True
    clock.now += 0.5 * console.MAX_HOLD_S
    out.flush()
    assert inner.flushes == 1
    clock.now += console.MAX_HOLD_S
    out.flush()
    assert inner.flushes == 2  # held no longer than MAX_HOLD_S after the last flush
    out.flush()
    assert inner.flushes == 2
    out.flush_now()
    assert inner.flushes == 3
    assert inner.getvalue() == "a\n"


def test_step_done_holds_after_a_fast_step_only(monkeypatch):
    inner = CountingStream()
    out = console.HeldStdout(inner)
    monkeypatch.setattr(sys, "stdout", out)
    console.step_done(console.FAST_STEP_S / 10)
    assert out.holding
    console.step_done(console.FAST_STEP_S * 2)
    assert not out.holding
    console.release()
    assert not out.holding and inner.flushes == 2  # the slow step's flush and the release's


def test_step_done_leaves_other_streams_alone(monkeypatch):
    inner = CountingStream()
    monkeypatch.setattr(sys, "stdout", inner)
    console.step_done(0.0)
    console.release()
    assert inner.flushes == 0  # a caller's own stream (pygadget2.Simulation): not touched
    assert sys.stdout is inner


def test_installed_keeps_the_order_of_stdout_and_stderr_and_writes_everything(tmp_path):
    """Under PYTHONUNBUFFERED, stdout and stderr into one file: held stdout lines come out
    before a later stderr line, and the held tail is written when the block ends."""
    script = textwrap.dedent("""
        import os, sys
        from pygadget2 import console
        with console.installed():
            console.step_done(0.0)
            for k in range(3):
                print("line %d" % k, flush=True)
            assert os.fstat(1).st_size == 0, "held lines were written at once"
            sys.stderr.write("to stderr\\n")
            print("held tail", flush=True)
        print("after")
    """)
    target = tmp_path / "both.txt"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with open(target, "w") as handle:
        subprocess.run([sys.executable, "-c", script], stdout=handle, stderr=subprocess.STDOUT, env=env,
                       check=True)
    assert target.read_text() == "line 0\nline 1\nline 2\nto stderr\nheld tail\nafter\n"


def test_installed_puts_the_streams_back_after_an_error():
    old_out, old_err = sys.stdout, sys.stderr
    try:
        with console.installed():
            raise RuntimeError("boom")
    except RuntimeError:
        pass
    assert sys.stdout is old_out and sys.stderr is old_err
