"""Run pygadget2's command line with a stop or a kill injected at a chosen point (for the
restart tests; run as a script, also under mpiexec):

    python restart_driver.py [--stop-after-step N] [--kill POINT:N[:RANK]] -- ARGS...

`--stop-after-step N` creates `<OutputDir>stop` just before the check after step N, so the
run's own stop-file logic ends it there.  `--kill POINT:N` sends SIGKILL to the process at
the N-th occurrence (counted from 1, on rank RANK only if given) of

* `step`: the N-th tree-force computation (in the middle of a step),
* `snapshot`: the N-th snapshot file, after its temporary file is half written,
* `dataset`: written `dataset:C.D`, the D-th array of the C-th restart file being written,
* `commit`: the N-th restart file renamed into place, a second after the other ranks renamed
  theirs, once its `.bak` was made and before the new file got its name.
"""

import os
import signal
import sys
import time


def _rank():
    return int(os.environ.get("PMI_RANK", os.environ.get("OMPI_COMM_WORLD_RANK", "0")))


def _die():
    sys.stdout.flush()
    os.kill(os.getpid(), signal.SIGKILL)


def _counting(function, n, action):
    calls = [0]

    def wrapper(*args, **kwargs):
        calls[0] += 1
        return action(calls[0] == n, function, *args, **kwargs)

    return wrapper


def _install_stop(step):
    from pygadget2 import run as run_module

    original = run_module._check_stop

    def check_stop(run, stop_file):
        if run.state.num_current_ti_step == step + 1 and run.comm.rank == 0:
            open(stop_file, "w").close()
        return original(run, stop_file)

    run_module._check_stop = check_stop


def _kill_step(hit, function, *args, **kwargs):
    if hit:
        _die()
    return function(*args, **kwargs)


def _kill_snapshot(hit, function, path, *args, **kwargs):
    result = function(path, *args, **kwargs)
    if hit:
        size = os.path.getsize(path)
        with open(path, "r+b") as handle:
            handle.truncate(size // 2)
        _die()
    return result


def _kill_commit(hit, function, *args, **kwargs):
    if hit:
        time.sleep(1.0)
    result = function(*args, **kwargs)
    if hit:
        _die()
    return result


def _install_dataset_kill(checkpoint, dataset):
    from pygadget2 import restart, restartfile

    count = {"checkpoint": 0, "dataset": 0}
    write_restart, write_array = restart.write_restart, restartfile.write_array

    def counting_restart(*args, **kwargs):
        count["checkpoint"] += 1
        count["dataset"] = 0
        return write_restart(*args, **kwargs)

    def counting_array(*args, **kwargs):
        count["dataset"] += 1
        if (count["checkpoint"], count["dataset"]) == (checkpoint, dataset):
            _die()
        return write_array(*args, **kwargs)

    restart.write_restart = counting_restart
    restartfile.write_array = counting_array


def _install_kill(point, n, rank):
    if rank is not None and rank != _rank():
        return
    if point == "step":
        from pygadget2 import gravtree

        gravtree.gravity_tree = _counting(gravtree.gravity_tree, n, _kill_step)  # accel looks it up per call
    elif point == "snapshot":
        from pygadget2 import snapformat

        snapformat.write_binary_file = _counting(snapformat.write_binary_file, n, _kill_snapshot)
        snapformat.write_hdf5_file = _counting(snapformat.write_hdf5_file, n, _kill_snapshot)
    elif point == "dataset":
        _install_dataset_kill(*n)
    elif point == "commit":
        from pygadget2 import restart

        restart.keep_previous = _counting(restart.keep_previous, n, _kill_commit)
    else:
        raise SystemExit("unknown kill point %r" % point)


def main(argv):
    split = argv.index("--")
    options, args = argv[:split], argv[split + 1:]
    from pygadget2 import main as cli

    # the options file is activated by main(); patch the modules after it, before the run
    original_start = cli._start

    def start(comm, options_file, rest):
        cfg_activate = cli._activate_options

        def activate(comm_, options_file_):
            cfg = cfg_activate(comm_, options_file_)
            _apply(options)
            return cfg

        cli._activate_options = activate
        return original_start(comm, options_file, rest)

    cli._start = start
    return cli.main(args)


def _apply(options):
    k = 0
    while k < len(options):
        if options[k] == "--stop-after-step":
            _install_stop(int(options[k + 1]))
        elif options[k] == "--kill":
            parts = options[k + 1].split(":")
            n = tuple(int(x) for x in parts[1].split(".")) if "." in parts[1] else int(parts[1])
            _install_kill(parts[0], n, int(parts[2]) if len(parts) > 2 else None)
        else:
            raise SystemExit("unknown option %r" % options[k])
        k += 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
