"""The main loop: GADGET-2's `run.c` (`run`, `find_next_sync_point_and_drift`,
`every_timestep_stuff`) (spec: algorithms.md §8.6, §12.2; logs.md §3, §4, §7.2;
parameters.md §7 for the stop/cont files).

One iteration: drift to the next sync point (writing the snapshots due on the way), log the
step, domain decomposition if due, forces, energy statistics if due, kick and new steps, then
the stop-file / CPU-limit / periodic-restart checks.  The loop runs while
`Ti_Current < TIMEBASE && Time <= TimeMax`, so the closing half-kick at TIMEBASE is executed;
then the final snapshot.

Restart files (:mod:`restart`) are written where GADGET-2 writes them: when the stop file
appears, at 0.85·TimeLimitCPU (then the run ends, `cont` is created and, with ResubmitOn, rank 0
runs ResubmitCommand), every CpuTimeBetRestartFile seconds, and at the end of the run before
the final snapshot.  Rank 0 decides and broadcasts, so all ranks write together.

:class:`MainLoop` runs the loop one iteration at a time; the command line (:func:`run`) and
:class:`pygadget2.Simulation` both use it, so their files are the same.

Addition to GADGET-2: a progress line (step, time, % of the run, ETA) on stdout, prefixed
`pygadget2: ` like every line GADGET-2 would not print, at most every few seconds.
"""

import os
import time as _time

import numpy as np

from . import console
from .allvars import TIMEBASE
from .logs import c_g
from .timestep import time_of_ti

PROGRESS_INTERVAL_S = 5.0



def run(run) -> None:
    """Advance the simulation from the current state to TimeMax (GADGET-2's `run()`)."""
    loop = MainLoop(run)
    while loop.step():
        pass


class MainLoop:
    """GADGET-2's `run()` one iteration at a time, for the command line and for
    :class:`pygadget2.Simulation` alike.

    Creating it removes an old `cont` file (as `run()` does on entry).  :meth:`step` executes
    the body of `run()`'s loop once and returns whether the loop goes on; when the loop ends by
    its condition (`Ti_Current < TIMEBASE && Time <= TimeMax` no longer true) it also writes the
    end-of-run restart files and the final snapshot.  After a stop (stop file, CPU-time limit)
    or the end, :attr:`finished` is True and :meth:`step` does nothing.
    """

    def __init__(self, run):
        self.run = run
        self.stop_file = run.params.OutputDir + "stop"
        self.cont_file = run.params.OutputDir + "cont"
        self.finished = False
        self.stopped = False  # ended by the stop file or the CPU-time limit
        if run.comm.rank == 0 and os.path.exists(self.cont_file):
            os.unlink(self.cont_file)
        self.progress = _Progress(run)

    def step(self) -> bool:
        """One timestep (the body of GADGET-2's loop); False once the run has ended."""
        if self.finished:
            return False
        run = self.run
        p = run.params
        st = run.state
        t0 = run.second()
        one_timestep(run)
        stopflag, restart_due = _check_stop(run, self.stop_file)
        if stopflag:
            _write_restart(run, "stop file" if stopflag == 1 else "CPU-time limit")
            if stopflag == 2 and run.comm.rank == 0:
                _touch(self.cont_file)
            if stopflag == 2 and p.ResubmitOn:
                _resubmit(run)
            self.finished = self.stopped = True
            return False
        if restart_due:
            st.time_last_restart_file = st.cpu_this_run
            _write_restart(run, "CpuTimeBetRestartFile")
        elapsed = run.second() - t0
        st.cpu["Total"] += elapsed
        st.cpu_this_run += elapsed
        self.progress.report()
        console.step_done(elapsed)
        if st.ti_current < TIMEBASE and st.time <= st.time_max:
            return True
        self._finish()
        return False

    def _finish(self) -> None:
        """After the loop: the end-of-run restart files and the final snapshot."""
        run = self.run
        st = run.state
        _write_restart(run, "end of run")
        from . import io

        io.savepositions(run, st.snapshot_file_count)
        st.snapshot_file_count += 1
        self.progress.report(final=True)
        self.finished = True


def one_timestep(run) -> None:
    """The physics of one step: drift to the next sync point (snapshots due on the way), the
    step's log lines, domain decomposition if due, forces, energy statistics if due, kick."""
    from . import accel, domain, global_, timestep

    p = run.params
    st = run.state
    find_next_sync_point_and_drift(run)
    every_timestep_stuff(run)
    domain.domain_decomposition(run)
    accel.compute_accelerations(run)
    if st.time - st.time_last_statistics >= p.TimeBetStatistics:
        if run.cfg.COMPUTE_POTENTIAL_ENERGY:
            from . import potential

            potential.compute_potential(run)
        global_.energy_statistics(run)
        st.time_last_statistics += p.TimeBetStatistics
    timestep.advance_and_find_timesteps(run)
    st.num_current_ti_step += 1


def _check_stop(run, stop_file: str):
    """GADGET's stop-file and CPU-limit checks on rank 0 (1 = stop file, 2 = limit) and its
    CpuTimeBetRestartFile check, broadcast together: (stopflag, restart due)."""
    decision = None
    if run.comm.rank == 0:
        st = run.state
        stopflag = 0
        if os.path.exists(stop_file):
            stopflag = 1
            os.unlink(stop_file)
        if st.cpu_this_run > 0.85 * run.params.TimeLimitCPU:
            print("reaching time-limit. stopping.", flush=True)
            stopflag = 2
        decision = (stopflag, st.cpu_this_run - st.time_last_restart_file >= run.params.CpuTimeBetRestartFile)
    return run.comm.bcast(decision)


def _write_restart(run, reason: str) -> None:
    """GADGET-2's `restart(0)`: every rank writes its restart file (`reason` is recorded)."""
    from .restart import write_restart

    write_restart(run, reason)


def _touch(path: str) -> None:
    """`fopen(contfname, "w")`; GADGET-2 ignores a failure, so does this."""
    try:
        open(path, "w").close()
    except OSError:
        pass


def _resubmit(run) -> None:
    """GADGET-2, after the CPU-time limit with ResubmitOn: rank 0 closes the log files and runs
    ResubmitCommand through the shell (`system()`); the only command pygadget2 ever runs."""
    if run.comm.rank != 0:
        return
    run.logs.close()
    console.release()  # the command's own output comes after the run's
    os.system(run.params.ResubmitCommand)


def next_sync_point(run):
    """(Ti of the next sync point, whether every particle is active there, this rank's mask of
    the particles that get a force there): the first part of `find_next_sync_point_and_drift`,
    which reads the state and changes nothing (collective)."""
    P = run.P
    st = run.state
    # every particle is active iff the largest Ti_endstep is the smallest: one reduction of
    # (min, -max) gives both of GADGET-2's answers
    local = np.array([P.ti_endstep.min(), -P.ti_endstep.max()] if P.n else [2**31 - 1, 2**62], np.int64)
    glob = run.comm.allreduce_min(local)
    min_glob = int(glob[0])
    full_step = -int(glob[1]) <= min_glob
    if run.cfg.PMGRID and min_glob >= st.pm_ti_endstep:
        min_glob = st.pm_ti_endstep
        full_step = True
    active = P.ti_endstep == min_glob
    if run.cfg.SELECTIVE_NO_GRAVITY:
        active &= ((1 << P.type) & run.cfg.SELECTIVE_NO_GRAVITY) == 0
    return min_glob, full_step, active


def find_next_sync_point_and_drift(run) -> None:
    """Drift to the next time at which some particle needs a force, writing due snapshots."""
    from . import io
    from .predict import move_particles

    p = run.params
    st = run.state
    second = run.second
    t0 = second()
    comoving = bool(p.ComovingIntegrationOn)
    timeold = st.time
    min_glob, st.flag_full_step, active = next_sync_point(run)
    st.num_force_update = int(active.sum())
    st.num_forces_since_last_domain_decomp += int(run.comm.allreduce_sum(st.num_force_update))
    st.cpu["Predict"] += second() - t0
    while min_glob >= st.ti_nextoutput >= 0:
        move_particles(run, st.ti_current, st.ti_nextoutput)
        st.ti_current = st.ti_nextoutput
        st.time = time_of_ti(st, comoving, st.ti_current)
        if run.cfg.OUTPUTPOTENTIAL:
            from . import domain, potential

            st.num_forces_since_last_domain_decomp = 1 + st.tot_num_part * p.TreeDomainUpdateFrequency
            domain.domain_decomposition(run)
            potential.compute_potential(run)
        io.savepositions(run, st.snapshot_file_count)
        st.snapshot_file_count += 1
        from .timestep import find_next_outputtime

        st.ti_nextoutput = find_next_outputtime(run, st.ti_nextoutput + 1)
    move_particles(run, st.ti_current, min_glob)
    st.ti_current = min_glob
    st.time = time_of_ti(st, comoving, st.ti_current)
    st.time_step = st.time - timeold


def every_timestep_stuff(run) -> None:
    """The `Begin Step` line (stdout and info.txt), the cpu.txt record, the random table refill."""
    st = run.state
    if run.comm.rank == 0:
        if run.params.ComovingIntegrationOn:
            import math

            z = 1.0 / st.time - 1
            line = ("\nBegin Step %d, Time: %s, Redshift: %s, Systemstep: %s, Dloga: %s\n"
                    % (st.num_current_ti_step, c_g(st.time), c_g(z), c_g(st.time_step),
                       c_g(math.log(st.time) - math.log(st.time - st.time_step))))
        else:
            line = ("\nBegin Step %d, Time: %s, Systemstep: %s\n"
                    % (st.num_current_ti_step, c_g(st.time), c_g(st.time_step)))
        run.logs.write("info", line)
        print(line, end="", flush=True)
        counters = " ".join("%10.2f" % st.cpu[name] for name in st.cpu)
        run.logs.write("cpu", "Step %d, Time: %s, CPUs: %d\n%s\n"
                       % (st.num_current_ti_step, c_g(st.time), run.comm.size, counters))
    from . import rng

    rng.set_random_numbers(run)


class _Progress:
    """The `pygadget2:` progress line: step, time, % of the run, ETA (rank 0)."""

    def __init__(self, run):
        self.run = run
        self.start = _time.perf_counter()
        self.last = self.start

    def report(self, final: bool = False) -> None:
        if self.run.comm.rank != 0:
            return
        now = _time.perf_counter()
        if not final and now - self.last < PROGRESS_INTERVAL_S:
            return
        self.last = now
        st = self.run.state
        fraction = min(max(st.ti_current / TIMEBASE, 0.0), 1.0)
        elapsed = now - self.start
        eta = elapsed * (1 - fraction) / fraction if fraction > 0 else float("nan")
        print("pygadget2: step %d  time %s  %.1f%% of TimeMax  elapsed %.1f s  ETA %s"
              % (st.num_current_ti_step, c_g(st.time), 100 * fraction, elapsed,
                 "done" if final else ("%.1f s" % eta if eta == eta else "?")), flush=True)
