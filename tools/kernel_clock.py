#!/usr/bin/env python3
"""How much of each step is spent inside pygadget2's compiled kernels (issue 13 item 4: "report
the time a step spends outside the kernels").

    .venv/bin/python tools/kernel_clock.py CLOCK.txt [pygadget2 arguments]

Runs `python -m pygadget2 ARGUMENTS` in this process with a clock around every call of a numba
kernel made from Python (numba's CPUDispatcher; calls from one kernel to another run inside the
first and are not counted twice; kernels made by factories, such as the tree walks, are counted
too; kernels that run at the same time on the tree construction's worker threads count once, as
wall time).  At every `Begin Step` (`run.every_timestep_stuff`, the moment cpu.txt gets its record)
it appends to CLOCK.txt a line

    step  wall seconds since the start  seconds inside kernels  kernel calls  phase=wall/kernels ...

(cumulative), so that the difference of two lines is one step: its wall time, its time inside
the kernels (their compilation included on a cold cache) and what is left, the Python between
them (numpy calls, dispatch, allocation, logs, and at several ranks the MPI reductions), also per
phase of the step (:data:`PHASES`: drift, the step's log lines, domain decomposition, forces,
energy statistics, time line, stop checks).  A call
costs about 2 microseconds more through the clock.  `tools/bench_steps.py --kernels` reads these
files.  Rank 0 alone writes (at several ranks every rank clocks its own calls).
"""

import sys
import time

from numba._dispatcher import Dispatcher as _CompiledDispatcher
from numba.core.registry import CPUDispatcher


class KernelClock:
    """Cumulative seconds and calls inside compiled kernels."""

    def __init__(self):
        self.seconds = 0.0
        self.calls = 0
        self.depth = 0  # a kernel called from Python code that a kernel called back (objmode): once

    def install(self):
        compiled_call = _CompiledDispatcher.__call__
        clock = self

        def clocked_call(dispatcher, *args, **kwargs):
            if clock.depth:
                return compiled_call(dispatcher, *args, **kwargs)
            clock.depth += 1
            start = time.perf_counter()
            try:
                return compiled_call(dispatcher, *args, **kwargs)
            finally:
                clock.seconds += time.perf_counter() - start
                clock.calls += 1
                clock.depth -= 1

        CPUDispatcher.__call__ = clocked_call


# The phases of a step (run.one_timestep's calls, in its order, and the checks after it): each
# gets its wall time and its time inside kernels on the step's line.
PHASES = (("run", "find_next_sync_point_and_drift"), ("run", "every_timestep_stuff"),
          ("domain", "domain_decomposition"), ("accel", "compute_accelerations"),
          ("global_", "energy_statistics"), ("timestep", "advance_and_find_timesteps"),
          ("run", "_check_stop"))


def clock_phases(clock: KernelClock, totals: dict) -> None:
    """Wrap each function of PHASES (looked up by its module at call time) so that `totals`
    gathers its wall and kernel seconds."""
    import importlib

    for module_name, name in PHASES:
        module = importlib.import_module("pygadget2." + module_name)
        function = getattr(module, name)

        def clocked(*args, _function=function, _name=name, **kwargs):
            start, inside = time.perf_counter(), clock.seconds
            try:
                return _function(*args, **kwargs)
            finally:
                wall, kernels = totals.get(_name, (0.0, 0.0))
                totals[_name] = (wall + time.perf_counter() - start, kernels + clock.seconds - inside)

        setattr(module, name, clocked)


def after_activation(install) -> None:
    """Call `install()` once the options are active: the solver modules must be imported only
    then, when numba's cache directory is set (pygadget2.options.activate)."""
    from pygadget2 import options

    activate = options.activate

    def activate_then_install(option_set):
        module = activate(option_set)
        install()
        return module

    options.activate = activate_then_install


def record_steps(clock: KernelClock, path: str, start: float) -> None:
    """Append a line to `path` at every Begin Step (rank 0): step, wall, kernel seconds, calls,
    then `phase=wall/kernels` for every phase of PHASES (all cumulative)."""
    from pygadget2 import run as run_module

    totals = {}
    clock_phases(clock, totals)
    every_step = run_module.every_timestep_stuff
    handle = open(path, "w")

    def clocked_step(run):
        if run.comm.rank == 0:
            phases = " ".join("%s=%.6f/%.6f" % (name, *totals.get(name, (0.0, 0.0))) for _m, name in PHASES)
            handle.write("%d %.6f %.6f %d %s\n" % (run.state.num_current_ti_step, time.perf_counter() - start,
                                                   clock.seconds, clock.calls, phases))
            handle.flush()
        return every_step(run)

    run_module.every_timestep_stuff = clocked_step


def main(argv) -> int:
    if len(argv) < 2:
        print(__doc__.split("\n\n")[1], file=sys.stderr)
        return 2
    start = time.perf_counter()
    clock = KernelClock()
    clock.install()
    after_activation(lambda: record_steps(clock, argv[0], start))
    from pygadget2.main import main as pygadget2_main

    sys.argv = ["pygadget2"] + list(argv[1:])
    return pygadget2_main(list(argv[1:]))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
