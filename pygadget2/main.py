"""The command line: GADGET-2's `main.c` and `endrun.c` (spec: parameters.md §1 command line,
§2 exit behaviour; logs.md §7.1 items 1-3).

    pygadget2 [--options FILE] [--external-potential FILE] PARAMFILE [RESTARTFLAG]
                                                              (also: python -m pygadget2)

under ``mpiexec -n N`` exactly where GADGET-2 runs.  Without ``--options`` the options file is
``Makefile.options`` in the current directory (a GADGET-2 ``Makefile`` works as well).
``--external-potential FILE`` (a pygadget2 addition) adds the fixed potential described by FILE
(:mod:`pygadget2.external`; give it again when continuing from restart files).  The
RestartFlag is read with C's ``atoi`` (``abc`` -> 0, ``1.5`` -> 1).

Ending: an :class:`~pygadget2.endrun.EndRun` anywhere is printed here.  Code 0 exits with status
0 (GADGET-2's ``endrun(0)``, used for all user errors); code n > 0 prints
``task %d: endrun called with an error level of %d`` and exits with status ``n & 255``: with one
rank directly, with several through ``MPI_Abort`` (mpich's ``mpiexec`` then exits with that
status as well, e.g. 818 -> 50, like Open MPI's ``mpirun``).

pygadget2 additions: every stdout line GADGET-2 would not print starts with ``pygadget2: ``
(the active option set after the start-up note, ...); problems that GADGET-2 does not name
(options file, file and line of parameter problems) go to stderr; an unexpected Python error on
one rank aborts all ranks instead of leaving them waiting.
"""

import os
import sys
import traceback

from . import console
from .endrun import EndRun, endrun_line

USAGE = "usage: pygadget2 [--options FILE] [--external-potential FILE] PARAMFILE [RESTARTFLAG]\n"
NOTE_ONE_TASK = ("Note: This is a massively parallel code, but you are running with 1 processor only.\n"
                 "Compared to an equivalent serial code, there is some unnecessary overhead.\n")
MISSING_ARGS = "Parameters are missing.\nCall with <ParameterFile> [<RestartFlag>]\n"
EXIT_PYGADGET2_ERROR = 1  # options-file problems, features not written yet, Python errors
EXIT_STDOUT_CLOSED = 128 + 13  # the shell's status of a process killed by SIGPIPE (GADGET-2's fate)


FLAG_OPTIONS = {"--options": "options", "--external-potential": "external"}


def split_arguments(argv):
    """({"options": file or None, "external": file or None}, GADGET-2's argv[1:]) from the
    command line; the pygadget2 flags come before the parameter file."""
    flags = dict.fromkeys(FLAG_OPTIONS.values())
    rest = []
    k = 0
    while k < len(argv):
        arg = argv[k]
        name, has_value, value = arg.partition("=")
        if name in FLAG_OPTIONS and not rest:
            if not has_value:
                if k + 1 >= len(argv):
                    raise SystemExit(USAGE + "pygadget2: %s needs a file name\n" % name)
                value = argv[k + 1]
                k += 1
            flags[FLAG_OPTIONS[name]] = value
        else:
            rest.append(arg)
        k += 1
    return flags, rest


def prefixed(text: str) -> str:
    return "".join("pygadget2: " + line + "\n" for line in text.splitlines())


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] in (["-h"], ["--help"]):
        sys.stdout.write(USAGE)
        return 0
    flags, args = split_arguments(argv)
    prepare_process()
    from .system import skip_numba_blas_probe

    skip_numba_blas_probe()  # (the command line only: see its docstring)
    from .comm import MPIComm

    comm = MPIComm()
    with console.installed():
        try:
            code = _start(comm, flags, args)
        except EndRun as stop:
            console.release()
            code = _end(comm, stop)
        except (KeyboardInterrupt, SystemExit):
            raise  # (leaving console.installed() writes out what is held)
        except BrokenPipeError:
            return _stdout_closed(comm)
        except Exception:
            console.release()
            code = _crash(comm)
        try:
            console.release()
        except BrokenPipeError:
            return _stdout_closed(comm)
    return code


def prepare_process() -> None:
    """Process settings of every pygadget2 run (command line and :class:`pygadget2.Simulation`)."""
    # numba's threads: the ranks on a machine share its cores, and the threads spin between
    # the parallel kernels only when they have their cores to themselves (on a busy machine
    # spinning made a run several times slower)
    from . import kernelcache
    from .system import choose_thread_settings, disable_numpy_hugepages, pin_malloc_mmap_threshold

    choose_thread_settings(os.environ)
    pin_malloc_mmap_threshold()
    disable_numpy_hugepages()
    kernelcache.install()  # several ranks compiling at once must not mix up the cache entries


def _start(comm, flags, args) -> int:
    if comm.size <= 1 and comm.rank == 0:
        sys.stdout.write(NOTE_ONE_TASK)
    if len(args) < 1:
        if comm.rank == 0:
            sys.stdout.write(MISSING_ARGS)
        raise EndRun(0, "", collective=True)
    from .parameters import c_atoi

    parameter_file = args[0]
    restart_flag = c_atoi(args[1].encode("utf-8", "surrogateescape")) if len(args) > 1 else 0
    cfg = _activate_options(comm, flags["options"])
    if cfg is None:
        return EXIT_PYGADGET2_ERROR
    external = None
    if flags["external"] is not None:
        external = _read_external(comm, flags["external"])
        if external is None:
            return EXIT_PYGADGET2_ERROR
    run = start_run(comm, cfg, parameter_file, restart_flag, external)
    from .run import run as run_loop

    run_loop(run)
    if run.logs is not None:
        run.logs.close()
    return 0


def start_run(comm, cfg, parameter_file, restart_flag=0, external=None):
    """A new :class:`~pygadget2.allvars.Run` after GADGET-2's `begrun()` (its time counted as
    GADGET-2 counts it), ready for the main loop."""
    from .allvars import Run
    from .begrun import begrun
    from .system import make_second

    second = make_second(bool(cfg.WALLCLOCK))
    run = Run(params=None, cfg=cfg, comm=comm, parameter_file=parameter_file,
              restart_flag=restart_flag, second=second, external=external)
    t0 = second()
    begrun(run)
    elapsed = second() - t0
    run.state.cpu_this_run += elapsed
    run.state.cpu["Total"] += elapsed
    return run


def _read_external(comm, path):
    """The external-potential file of --external-potential; problems on stderr, None if bad."""
    from .external import read_external_file

    try:
        return read_external_file(path)
    except ValueError as exc:
        if comm.rank == 0:
            sys.stderr.write("".join("pygadget2: %s\n" % line for line in str(exc).splitlines()))
        return None


def _activate_options(comm, options_file):
    """Read and activate the options file; report problems on stderr (rank 0), None if bad."""
    from . import options

    path = options_file if options_file is not None else "Makefile.options"
    if options_file is None and not os.path.exists(path):
        if comm.rank == 0:
            sys.stderr.write("pygadget2: no options file: %s not found in %s; give one with "
                             "--options FILE (a GADGET-2 Makefile works)\n" % (path, os.getcwd()))
        return None
    try:
        option_set = options.read_options(path)
    except options.OptionsError as exc:
        if comm.rank == 0:
            for problem in exc.problems:
                sys.stderr.write(problem + "\n")
            sys.stderr.write("pygadget2: %d problem(s) in the options file %s\n"
                             % (len(exc.problems), path))
        return None
    return activate_and_list(comm, option_set)


def activate_and_list(comm, option_set):
    """Activate `option_set` and print its listing (`pygadget2:` lines, rank 0)."""
    from . import options

    cfg = options.activate(option_set)
    if comm.rank == 0:
        sys.stdout.write(prefixed(options.config_listing(cfg)))
        sys.stdout.flush()
    return cfg


def _end(comm, stop: EndRun) -> int:
    """GADGET-2's endrun(): print, then exit 0 (code 0) or abort with the code."""
    if stop.message and (not stop.collective or comm.rank == 0):
        sys.stdout.write(stop.message)
    if stop.code == 0:
        return 0
    sys.stdout.write(endrun_line(comm.rank, stop.code))
    _abort(comm, stop.code)
    return stop.exit_status()


ABORT_GRACE_S = 0.5  # lets the launcher forward what the other ranks printed before MPI_Abort


def _abort(comm, code: int) -> None:
    sys.stdout.flush()
    sys.stderr.flush()
    if comm.size > 1:
        import time

        time.sleep(ABORT_GRACE_S)
        comm.abort(code)
    os._exit(code & 255)


def _stdout_closed(comm) -> int:
    """Standard output is a pipe whose reader has gone (`| head`): GADGET-2 is killed by SIGPIPE
    without a word; pygadget2 says so on stderr and stops with the same status.  Every output
    file is renamed into place whole, so those written so far are complete."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())  # the interpreter's last flush must not fail again
    os.close(devnull)
    sys.stderr.write("pygadget2: task %d: standard output was closed (broken pipe); the run stops\n" % comm.rank)
    if comm.size > 1:
        _abort(comm, EXIT_STDOUT_CLOSED)
    return EXIT_STDOUT_CLOSED


def _crash(comm) -> int:
    sys.stderr.write("pygadget2: internal error on task %d:\n" % comm.rank)
    traceback.print_exc()
    if comm.size > 1:
        _abort(comm, EXIT_PYGADGET2_ERROR)
    return EXIT_PYGADGET2_ERROR


if __name__ == "__main__":
    sys.exit(main())
