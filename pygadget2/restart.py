"""Restart files: GADGET-2's `restart.c` (`restart(0)` writes, `restart(RestartFlag)` reads),
the RestartFlag-1 branch of `begrun.c` (the tags the new parameter file may change,
`readjust_timebase`) and the checkpoints of `run.c` (spec: formats.md §7 restart files,
parameters.md §6 and §7, README trap 13).

As in GADGET-2: every rank writes `<OutputDir><RestartFile>.<rank>`, keeping the previous one as
`<...>.<rank>.bak`, in rounds of NumFilesWrittenInParallel ranks; the file holds the whole run
state (the particles, the time state, the random generator, the tree and the domain), so the
continued run goes on with the same tree and gives the uninterrupted run's bits; the log files
are appended to; `Restart file '%s' not found.` (7870) and `It is not allowed to reduce
All.TimeMax` (556) are GADGET-2's.  The format is pygadget2's own (:mod:`restartfile`).

What is saved: every field of :class:`allvars.Run` except those in NOT_SAVED (found by
introspection, so a field added later is saved too).  A new run field that is recomputed at
start-up is declared `field(..., metadata={"restart": "rebuilt"})`; one that belongs to one
rank's share of the particles (like the tree) `metadata={"restart": "rank-local"}`: it is then
reset to its default when a run continues at another rank count.

Beyond GADGET-2:

* every rank writes a hidden temporary file first; when all are complete, each rank keeps its
  previous file as `.bak` (a hard link, then a rename) and renames the new one into place.  A
  kill at any moment leaves a complete new set or the complete previous one; a set torn by a
  kill between two ranks' renames is recognised by its checkpoint numbers and the previous
  checkpoint is used, with a message;
* damaged files (checksums, length), files of other options or of another run, and parameter
  files that change a tag GADGET-2 would silently take from the restart files are refused
  with the reason, naming the intact `.bak` set when there is one, before anything is written;
* restart files written at another rank count are read by all ranks, the particles spread
  evenly and a new domain decomposition done at the next step (results then differ from the
  uninterrupted run within GADGET-2's own rank-count spread);
* the log files are cut back to their length at the checkpoint when a killed run wrote more
  after it, so that the continued logs are those of the uninterrupted run.
"""

import dataclasses
import os
import re
import socket
import stat
import time
import uuid
import zlib
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from . import __version__
from . import restartfile as rf
from .allvars import TIMEBASE, Allocation, Particles, SphParticles
from .atomicwrite import os_reason, remove_stale_temps, temp_name
from .endrun import EndRun
from .logs import LOG_TAGS, print_root

NOT_SAVED = {
    "params": "the continued run's parameter file (the saved values are compared with it)",
    "cfg": "the options (saved separately and compared)",
    "comm": "the processes of this run",
    "parameter_file": "given on the command line",
    "restart_flag": "given on the command line",
    "second": "the timer of this process",
    "logs": "open files of this process",
    "units": "set_units() from tags that cannot change on restart",
    "bunch_sizes": "allocate_commbuffers() from BufferSize (may change)",
    "drift_tables": "init_drift_table() at start-up",
    "header_carry": "GADGET-2's header is not in its restart files: zeros after RestartFlag 1",
    "flag_entropy_instead_u": "as header_carry",
    "checkpoint": "the files' own bookkeeping",
}
RANK_LOCAL = ("alloc", "tree", "domain")
PARTICLE_FIELDS = ("P", "SphP")
LOG_TAIL = 4096  # bytes of each log checked before it is cut back to its checkpoint length


@dataclass
class CheckpointInfo:
    """The restart bookkeeping of a run: its id (the same in every restart file of the run),
    the number of the last checkpoint, and the log lengths recorded in the files resumed from."""

    run_id: str
    count: int = 0
    resumed_logs: dict = field(default_factory=dict)


def restart_paths(params, rank: int):
    """(`<OutputDir><RestartFile>.<rank>`, its `.bak`)."""
    main = "%s%s.%d" % (params.OutputDir, params.RestartFile, rank)
    return main, main + ".bak"


def saved_field_names(run) -> list:
    return [f.name for f in dataclasses.fields(run)
            if f.name not in NOT_SAVED and f.metadata.get("restart") != "rebuilt"]


def rank_local_names(run) -> list:
    return [f.name for f in dataclasses.fields(run)
            if f.name in RANK_LOCAL or f.metadata.get("restart") == "rank-local"]


def saved_state(run, with_tree: bool = True) -> dict:
    """The run fields a restart file holds; the tree left out (None) unless `with_tree`."""
    values = {name: getattr(run, name) for name in saved_field_names(run)}
    if not with_tree and "tree" in values:
        values["tree"] = None
    return values


def tree_needed_after_restart(run) -> bool:
    """Whether a run continued from a checkpoint written now reads the current tree.  The
    checkpoint is written after the kicks; the continued run first counts the next step's
    forces, then drifts (the tree drifted along only while the count is below
    TotNumPart·TreeDomainUpdateFrequency) and decomposes the domain when the count is above it,
    which drops the tree before any use.  So the tree is needed unless the count will be above
    the limit; otherwise it is left out of the file (GADGET-2 always writes its tree: a third of
    a collisionless restart file).  Collective."""
    from .run import next_sync_point

    st = run.state
    _, _, active = next_sync_point(run)
    forces = st.num_forces_since_last_domain_decomp + int(run.comm.allreduce_sum(int(active.sum())))
    return not forces > float(st.tot_num_part) * float(run.params.TreeDomainUpdateFrequency)


def check_saveable(run) -> None:
    """Raise restartfile.StateError now (at start-up) if a part of the run state could not be
    written into a restart file later."""
    rf.check_values(saved_state(run))


# --------------------------------------------------------------------------------------------
# writing: restart(0)
# --------------------------------------------------------------------------------------------

def write_restart(run, reason: str) -> None:
    """GADGET-2's `restart(0)` on all ranks together (`reason` is recorded in the files)."""
    comm, params = run.comm, run.params
    info = _next_checkpoint(run)
    marks = comm.bcast(log_marks(run) if comm.rank == 0 else None)
    main, bak = restart_paths(params, comm.rank)
    tmp = temp_name(main)
    values = saved_state(run, with_tree=tree_needed_after_restart(run))
    error = _in_rounds(comm, params.NumFilesWrittenInParallel,
                       lambda: _write_rank_file(run, tmp, info, reason, marks, values))
    _stop_on_errors(run, error, tmp)
    _stop_on_errors(run, _attempt(lambda: commit(tmp, main, bak)), tmp)
    comm.barrier()
    print_root(run, "pygadget2: restart files written (%s): %s%s.<rank> for %d rank%s, checkpoint %d\n"
               % (reason, params.OutputDir, params.RestartFile, comm.size, "s" if comm.size > 1 else "",
                  info.count))


def _next_checkpoint(run) -> CheckpointInfo:
    if run.checkpoint is None:
        run_id = run.comm.bcast(uuid.uuid4().hex if run.comm.rank == 0 else None)
        run.checkpoint = CheckpointInfo(run_id)
    run.checkpoint.count += 1
    return run.checkpoint


def _in_rounds(comm, files_in_parallel, write):
    """GADGET-2's write order: the ranks in groups, one rank of every group at a time, with a
    barrier after each round.  Returns the error text of this rank's write, or None."""
    nfwp = max(1, min(int(files_in_parallel), comm.size))
    nprocgroup = comm.size // nfwp + (1 if comm.size % nfwp else 0)
    master = (comm.rank // nprocgroup) * nprocgroup
    error = None
    for group_task in range(nprocgroup):
        if comm.rank == master + group_task:
            error = _attempt(write)
        comm.barrier()
    return error


def _attempt(action):
    try:
        action()
    except (OSError, RuntimeError, ValueError) as err:
        return os_reason(err) if isinstance(err, OSError) else str(err)
    return None


def _stop_on_errors(run, error, tmp) -> None:
    """All ranks stop together (GADGET-2's endrun(7878)) if one could not write its file; the
    previous restart files are untouched."""
    errors = run.comm.allgather(error)
    if not any(errors):
        return
    _remove(tmp)
    lines = "".join("pygadget2: task %d: %s: %s\n" % (rank, restart_paths(run.params, rank)[0], text)
                    for rank, text in enumerate(errors) if text)
    first = errors.index(next(e for e in errors if e))
    raise EndRun(7878, "Restart file '%s' cannot be opened.\n%s" % (restart_paths(run.params, first)[0], lines),
                 collective=True)


def _remove(path) -> None:
    try:
        os.remove(path)
    except OSError:
        pass


def _write_rank_file(run, tmp, info, reason, marks, values) -> None:
    from .parameters import saved_values

    main, bak = restart_paths(run.params, run.comm.rank)
    remove_stale_temps(os.path.dirname(tmp), re.escape(os.path.basename(main)) + r"(?:\.bak)?")
    recycle_oldest(main, bak, tmp)
    summary = _summary(run, info)
    meta = dict(summary, reason=reason, pygadget2=__version__, host=socket.gethostname(),
                written=time.strftime("%Y-%m-%d %H:%M:%S %z"), parameter_file=run.parameter_file)
    documents = {"meta": {"about": meta, "options": options_document(run.cfg),
                          "parameters": saved_values(run.params), "logs": marks}}
    try:
        rf.write_file(tmp, documents, values, summary)
    except BaseException:
        _remove(tmp)
        raise


def recycle_oldest(main, bak, tmp) -> bool:
    """Rename the `.bak` that this checkpoint's commit would drop to `tmp`, so that the new file
    is written into its blocks: freeing a file's blocks and allocating as many new ones cost
    more than writing a small checkpoint.  Only a plain file with no other link, while the
    current file exists (the checkpoint to fall back on during the writing; GADGET-2 itself
    moves the current file to `.bak` before writing).  Returns whether it was done."""
    try:
        if not os.path.exists(main) or os.path.samefile(main, bak):
            return False
        st = os.lstat(bak)
        if not stat.S_ISREG(st.st_mode) or st.st_nlink != 1:
            return False
        os.replace(bak, tmp)
    except OSError:
        return False
    return True


def _summary(run, info) -> dict:
    st = run.state
    return {"run": info.run_id, "checkpoint": info.count, "rank": run.comm.rank,
            "ranks": run.comm.size, "time": float(st.time), "step": int(st.num_current_ti_step),
            "options": run.cfg.CONFIG_HASH}


def options_document(cfg) -> dict:
    return {"hash": cfg.CONFIG_HASH, "flags": cfg.DESCRIPTION.splitlines(),
            "float": np.dtype(cfg.FLOAT_DTYPE).str, "id": np.dtype(cfg.ID_DTYPE).str}


def commit(tmp, main, bak) -> None:
    """Rename the complete new file into place, the previous one kept as `.bak` (GADGET-2's
    `mv main main.bak` before writing; here the previous file stays under its name until the
    new one replaces it)."""
    if os.path.exists(main):
        keep_previous(main, bak)
    os.replace(tmp, main)


def keep_previous(main, bak) -> None:
    if os.path.exists(bak) and os.path.samefile(main, bak):
        return  # a commit stopped right after this step: `.bak` is already the previous file
    link = temp_name(bak)
    try:
        os.link(main, link)
    except OSError:  # no hard links on this file system: GADGET-2's plain move
        os.replace(main, bak)
        return
    os.replace(link, bak)


# --------------------------------------------------------------------------------------------
# log files: their length at each checkpoint
# --------------------------------------------------------------------------------------------

def log_paths(run) -> list:
    p = run.params
    paths = [p.OutputDir + getattr(p, tag) for tag in LOG_TAGS]
    if run.cfg.FORCETEST:
        paths.append(p.OutputDir + "forcetest.txt")
    return paths


def _tail_crc(handle, end) -> int:
    start = max(0, end - LOG_TAIL)
    handle.seek(start)
    return zlib.crc32(handle.read(end - start))


def log_marks(run) -> dict:
    """{absolute path: {size, tail_crc32}} of the log files now (rank 0)."""
    marks = {}
    for path in log_paths(run):
        try:
            with open(path, "rb") as handle:
                size = os.fstat(handle.fileno()).st_size
                marks[os.path.abspath(path)] = {"size": size, "tail_crc32": _tail_crc(handle, size)}
        except OSError:
            continue
    return marks


def cut_logs_back(run) -> None:
    """Rank 0, before the logs are opened for RestartFlag 1: a log that grew after the
    checkpoint resumed from (the run was killed later) is cut back to its length then, if it
    still ends as it did."""
    if run.comm.rank != 0 or run.checkpoint is None:
        return
    for path in log_paths(run):
        mark = run.checkpoint.resumed_logs.get(os.path.abspath(path))
        if not mark:
            continue
        try:
            with open(path, "r+b") as handle:
                size = os.fstat(handle.fileno()).st_size
                if size <= mark["size"]:
                    continue
                if _tail_crc(handle, mark["size"]) != mark["tail_crc32"]:
                    print("pygadget2: %s does not begin as it was when the restart files were "
                          "written; appending to it unchanged" % path, flush=True)
                    continue
                handle.truncate(mark["size"])
        except OSError as err:
            print("pygadget2: cannot cut %s back to its length at the restart files: %s"
                  % (path, os_reason(err)), flush=True)
            continue
        print("pygadget2: %s: removed the %d bytes written after the restart files (by the run "
              "that went on after them)" % (path, size - mark["size"]), flush=True)


# --------------------------------------------------------------------------------------------
# reading: restart(RestartFlag) and begrun's RestartFlag-1 branch
# --------------------------------------------------------------------------------------------

def resume(run) -> None:
    """Load the run state from the restart files and apply the new parameter file as
    GADGET-2's begrun does for RestartFlag 1 (every check before anything is written)."""
    choice = _collective(run, lambda: _choose_set(run))
    _verify(run, choice)
    if choice["note"]:
        print_root(run, choice["note"])
    saved, logs = _collective(run, lambda: _check_compatible(run, choice["paths"][0]))
    nfiles = len(choice["paths"])
    _load(run, choice["paths"])
    st = run.state
    st.cpu_this_run = 0.0
    run.checkpoint = CheckpointInfo(choice["run"], choice["count"], logs)
    if nfiles != run.comm.size:
        _continue_at_other_rank_count(run, nfiles)
    else:
        _adjust_allocation(run, saved)
    _print_allocation(run)
    if st.time_max != run.params.TimeMax:
        readjust_timebase(run, st.time_max, run.params.TimeMax)


def _collective(run, action):
    """Run `action` on rank 0; its result (or its EndRun) on every rank."""
    result = None
    if run.comm.rank == 0:
        try:
            result = ("ok", action())
        except EndRun as stop:
            result = ("stop", stop.code, stop.message)
    result = run.comm.bcast(result)
    if result[0] == "stop":
        raise EndRun(result[1], result[2], collective=True)
    return result[1]


class _Files:
    """The summaries of the restart files of one OutputDir (read on demand, not verified)."""

    def __init__(self, params):
        self.params = params
        self._cache = {}

    def path(self, index, which):
        return restart_paths(self.params, index)[0 if which == "main" else 1]

    def summary(self, index, which):
        """The summary dict, or a FileProblem (reason "missing" when the file does not exist)."""
        key = (index, which)
        if key not in self._cache:
            path = self.path(index, which)
            if not os.path.exists(path):
                self._cache[key] = rf.FileProblem(path, "missing")
            else:
                try:
                    self._cache[key] = rf.read_summary(path, verify=False)
                except rf.FileProblem as problem:
                    self._cache[key] = problem
        return self._cache[key]

    def member(self, index, run_id, count, nranks):
        """The path of file `index` of checkpoint (run_id, count, nranks), main before .bak."""
        for which in ("main", "bak"):
            s = self.summary(index, which)
            if isinstance(s, dict) and (s.get("run"), s.get("checkpoint"), s.get("rank"), s.get("ranks")) \
                    == (run_id, count, index, nranks):
                return self.path(index, which)
        return None

    def complete_set(self, run_id, count, nranks):
        paths = [self.member(k, run_id, count, nranks) for k in range(nranks)]
        return None if None in paths else paths


def _choose_set(run) -> dict:
    """Rank 0: the restart files to continue from (newest complete checkpoint), or EndRun."""
    files = _Files(run.params)
    newest = files.summary(0, "main")
    if isinstance(newest, rf.FileProblem) and newest.reason != "missing":
        raise EndRun(1, _refusal(files, newest.path, newest.reason, None))
    candidates = []
    for which in ("main", "bak"):
        s = files.summary(0, which)
        if isinstance(s, dict):
            candidates.append((s["run"], s["checkpoint"], s["ranks"]))
    if not candidates:
        raise EndRun(7870, "Restart file '%s' not found.\n" % files.path(0, "main"), collective=False)
    candidates.sort(key=lambda c: -c[1])
    run_id, count, nranks = candidates[0]
    paths = files.complete_set(run_id, count, nranks)
    note = ""
    if paths is None:
        paths, note = _previous_set(files, candidates, run_id, count, nranks)
    return {"paths": paths, "run": run_id, "count": max(c[1] for c in candidates), "note": note}


def _previous_set(files, candidates, run_id, count, nranks):
    """The newest checkpoint's set is incomplete: use the previous one if the newest was torn
    by a kill between two ranks' renames (every member is either renamed or still the previous
    checkpoint's); otherwise refuse, naming the file."""
    older = [c for c in candidates if c[1] < count]
    first_missing = None
    for index in range(nranks):
        if files.member(index, run_id, count, nranks):
            continue
        main = files.summary(index, "main")
        path = files.path(index, "main")
        if isinstance(main, rf.FileProblem):
            if main.reason != "missing":
                raise EndRun(1, _refusal(files, path, main.reason, older))
            first_missing = first_missing or path
        elif main.get("run") != run_id:
            raise EndRun(1, _refusal(files, path, "belongs to another run than %s (run id %s, not %s)"
                                     % (files.path(0, "main"), main.get("run"), run_id), None))
        elif not older or main.get("checkpoint") != older[0][1]:
            raise EndRun(1, _refusal(files, path, "is from checkpoint %s, %s from checkpoint %d"
                                     % (main.get("checkpoint"), files.path(0, "main"), count), older))
    paths = files.complete_set(*older[0]) if older else None
    if paths is None:
        raise EndRun(7870, "Restart file '%s' not found.\n" % (first_missing or files.path(0, "main")),
                     collective=False)
    note = ("pygadget2: the newest restart files (checkpoint %d) are incomplete: the run was "
            "stopped while renaming them; continuing from the previous checkpoint %d: %s\n"
            % (count, older[0][1], " ".join(paths)))
    return paths, note


def _refusal(files, path, reason, older) -> str:
    """The message for an unusable restart file, naming the intact previous set if any."""
    text = "pygadget2: RestartFlag 1: cannot continue from %s: %s\n" % (path, reason)
    offer = _intact_previous(files, path, older)
    return text + offer


def _intact_previous(files, bad_path, older) -> str:
    candidates = older if older is not None else _bak_candidates(files)
    for run_id, count, nranks in candidates:
        paths = files.complete_set(run_id, count, nranks)
        if paths is None or bad_path in paths:
            continue
        try:
            for path in paths:
                rf.read_summary(path, verify=True)
        except rf.FileProblem:
            continue
        moves = ["mv %s %s" % (p, p[:-4]) for p in paths if p.endswith(".bak")]
        how = ("to continue from them, move them in place (%s) and start again with RestartFlag 1"
               % "; ".join(moves)) if moves else "start again with RestartFlag 1 to use them"
        return ("pygadget2: the previous restart files (checkpoint %d) are intact: %s; %s\n"
                % (count, " ".join(paths), how))
    return ""


def _bak_candidates(files):
    s = files.summary(0, "bak")
    return [(s["run"], s["checkpoint"], s["ranks"])] if isinstance(s, dict) else []


def _verify(run, choice) -> None:
    """Check the full checksum of every chosen file (the ranks share the work)."""
    comm = run.comm
    problems = []
    for index in range(comm.rank, len(choice["paths"]), comm.size):
        try:
            rf.read_summary(choice["paths"][index], verify=True)
        except rf.FileProblem as problem:
            problems.append((problem.path, problem.reason))
    problems = [p for part in comm.allgather(problems) for p in part]
    if problems:
        files = _Files(run.params)
        older = [c for c in [_summary_tuple(files.summary(0, w)) for w in ("main", "bak")]
                 if c and c[1] < choice["count"]]
        message = "".join("pygadget2: RestartFlag 1: cannot continue from %s: %s\n" % p for p in problems)
        raise EndRun(1, message + _intact_previous(files, problems[0][0], sorted(older, key=lambda c: -c[1])),
                     collective=True)


def _summary_tuple(s):
    return (s["run"], s["checkpoint"], s["ranks"]) if isinstance(s, dict) else None


def _check_compatible(run, path):
    """Rank 0: the options and the parameters of the restart files against this run's."""
    from .parameters import restart_refusals

    try:
        (meta,) = rf.read_documents(path, ("meta",))
        options, saved, logs = meta["options"], meta["parameters"], meta["logs"]
    except rf.FileProblem as problem:
        raise EndRun(1, "pygadget2: RestartFlag 1: cannot continue from %s: %s\n" % (problem.path, problem.reason))
    ours = options_document(run.cfg)
    if options["hash"] != ours["hash"]:
        theirs, mine = set(options["flags"]), set(ours["flags"])
        name = lambda flag: flag[2:] if flag.startswith("-D") else flag  # noqa: E731
        diff = (["+" + name(f) for f in sorted(mine - theirs)] + ["-" + name(f) for f in sorted(theirs - mine)])
        raise EndRun(1, "pygadget2: RestartFlag 1: %s was written with other options; this run "
                        "differs by: %s (+ only here, - only in the restart files)\n"
                     % (path, " ".join(diff) or "(the option values)"))
    refused = restart_refusals(saved, run.params)
    if refused:
        raise EndRun(1, "pygadget2: RestartFlag 1: %s changes tags that GADGET-2 takes from the "
                        "restart files (it would silently keep the old values):\n%s"
                        "pygadget2: set them back, or start from a snapshot with RestartFlag 2\n"
                     % (run.parameter_file, "".join("pygadget2:   %s\n" % line for line in refused)))
    return saved, logs


def _load(run, paths) -> None:
    """Every rank: the run fields from its restart file (at another rank count: the particles
    of its share of the files, the rest from file 0)."""
    comm = run.comm
    names = saved_field_names(run)
    if len(paths) == comm.size:
        jobs = [(paths[comm.rank], names)]
    else:
        local = set(rank_local_names(run)) | set(PARTICLE_FIELDS)
        jobs = [(paths[0], [n for n in names if n not in local])]
        jobs += [(paths[k], list(PARTICLE_FIELDS)) for k in range(comm.rank, len(paths), comm.size)]
    problem = None
    loaded = []
    templates = {name: getattr(run, name) for name in names}
    try:
        loaded = [rf.read_values(path, wanted, templates) for path, wanted in jobs]
    except rf.FileProblem as err:
        problem = str(err)
    problems = [p for p in comm.allgather(problem) if p]
    if problems:
        raise EndRun(1, "".join("pygadget2: RestartFlag 1: %s\n" % p for p in problems), collective=True)
    for name, value in loaded[0].items():
        setattr(run, name, value)
    if len(paths) != comm.size:
        _merge_particles(run, [values for values in loaded[1:]])


def _adjust_allocation(run, saved) -> None:
    """restart(): a changed PartAllocFactor sets MaxPart/MaxPartSph anew, MaxNodes follows the
    (new) TreeAllocFactor; a rank holding more than MaxPart grows it (GADGET-2 stops, 22)."""
    p, st, alloc = run.params, run.state, run.alloc
    if float(saved["PartAllocFactor"]) != float(p.PartAllocFactor):
        fresh = Allocation.of(p.PartAllocFactor, p.TreeAllocFactor, st.tot_num_part, st.tot_n_gas, run.comm.size)
        alloc.max_part, alloc.max_part_sph = fresh.max_part, fresh.max_part_sph
    if float(saved["PartAllocFactor"]) != float(p.PartAllocFactor) or \
            float(saved["TreeAllocFactor"]) != float(p.TreeAllocFactor):
        alloc.max_nodes = int(float(p.TreeAllocFactor) * alloc.max_part)
    need = int(run.comm.allreduce_max(run.P.n))
    if need > alloc.max_part:
        print_root(run, "pygadget2: a rank holds %d particles in its restart file, more than MaxPart = %d "
                        "(PartAllocFactor %g); MaxPart raised to %d (GADGET-2 stops here, error 22)\n"
                   % (need, alloc.max_part, float(p.PartAllocFactor), need))
        alloc.max_part = need
        alloc.max_nodes = max(alloc.max_nodes, int(float(p.TreeAllocFactor) * need))


def _print_allocation(run) -> None:
    """The allocation lines restart() prints (allocate_memory, ngb and tree allocation)."""
    from .init import _print_allocations
    from .read_ic import _print_allocation as print_particle_storage

    print_particle_storage(run, SimpleNamespace(max_part=run.alloc.max_part,
                                                max_part_sph=run.alloc.max_part_sph))
    _print_allocations(run)


def readjust_timebase(run, time_max_old: float, time_max_new: float) -> None:
    """begrun.c's `readjust_timebase()`: a larger TimeMax on restart; the integer timeline is
    halved until the run fits into TIMEBASE again."""
    import math

    print_root(run, "\nAll.TimeMax has been changed in the parameterfile\nNeed to adjust integer timeline\n\n\n")
    if time_max_new < time_max_old:
        raise EndRun(556, "\nIt is not allowed to reduce All.TimeMax\n\n", collective=True)
    st, P = run.state, run.P
    if run.params.ComovingIntegrationOn:
        ti_end = int(math.log(time_max_new / st.time_begin) / st.timebase_interval)
    else:
        ti_end = int((time_max_new - st.time_begin) / st.timebase_interval)
    while ti_end > TIMEBASE:
        st.timebase_interval *= 2.0
        ti_end //= 2
        st.ti_current //= 2
        if run.cfg.PMGRID:
            st.pm_ti_begstep //= 2
            st.pm_ti_endstep //= 2
        P.ti_begstep //= 2
        P.ti_endstep //= 2
    st.time_max = time_max_new


# --------------------------------------------------------------------------------------------
# another rank count
# --------------------------------------------------------------------------------------------

def _continue_at_other_rank_count(run, nfiles) -> None:
    comm, p, st = run.comm, run.params, run.state
    print_root(run, "pygadget2: the restart files were written by %d rank%s, this run has %d: the "
                    "particles are spread over the ranks anew and a new domain decomposition is "
                    "done at the next step (results differ from the uninterrupted run within the "
                    "rank-count spread)\n" % (nfiles, "s" if nfiles > 1 else "", comm.size))
    spread_evenly(run)
    for f in dataclasses.fields(run):
        if f.name in rank_local_names(run):
            default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
            setattr(run, f.name, default)
    run.alloc = Allocation.of(p.PartAllocFactor, p.TreeAllocFactor, st.tot_num_part, st.tot_n_gas, comm.size)
    st.num_forces_since_last_domain_decomp = int(1 + st.tot_num_part * p.TreeDomainUpdateFrequency)
    st.tree_reconstruct_flag = True


def _empty_particles(run):
    cfg = run.cfg
    return Particles.empty(0, cfg.FLOAT_DTYPE, cfg.ID_DTYPE, cfg), SphParticles.empty(0, cfg.FLOAT_DTYPE)


def _merge_particles(run, parts) -> None:
    """The particles of this rank's files, gas first (files in rank order)."""
    P, SphP = _empty_particles(run)
    for values in parts:
        if values["P"] is not None:
            P = P.concatenate(values["P"]) if P.n else values["P"]
        if values.get("SphP") is not None and values["SphP"].n:
            SphP = SphP.concatenate(values["SphP"]) if SphP.n else values["SphP"]
    order = np.argsort(P.type != 0, kind="stable")
    run.P = P.take(order)
    run.SphP = SphP


def _shares(total, ntask):
    """Start index of every rank's even share of `total` items (read_ic.share's rule)."""
    from .read_ic import share

    return np.array([share(total, ntask, k)[0] for k in range(ntask)] + [total], np.int64)


def _destinations(comm, n_local):
    """The rank each of this rank's `n_local` items goes to (global order kept)."""
    counts = np.array(comm.allgather(int(n_local)), np.int64)
    first = int(counts[:comm.rank].sum())
    starts = _shares(int(counts.sum()), comm.size)
    return np.searchsorted(starts, first + np.arange(n_local), side="right") - 1


def spread_evenly(run) -> None:
    """Give every rank an even, contiguous share of the gas and of the other particles."""
    comm = run.comm
    empty_P, empty_S = _empty_particles(run)
    P = run.P if run.P is not None else empty_P
    SphP = run.SphP if run.SphP is not None else empty_S
    n_gas = SphP.n
    p_dtype = Particles.empty(1, run.cfg.FLOAT_DTYPE, run.cfg.ID_DTYPE, run.cfg).record_dtype()
    s_dtype = SphParticles.empty(1, run.cfg.FLOAT_DTYPE).record_dtype()
    gas_to = _destinations(comm, n_gas)
    rest_to = _destinations(comm, P.n - n_gas)
    index = np.arange(P.n)
    gas_in = _exchange(comm, P, index[:n_gas], gas_to, p_dtype)
    rest_in = _exchange(comm, P, index[n_gas:], rest_to, p_dtype)
    sph_in = _exchange(comm, SphP, np.arange(n_gas), gas_to, s_dtype)
    run.P = empty_P.unpacked(np.concatenate(gas_in + rest_in))
    run.SphP = empty_S.unpacked(np.concatenate(sph_in))


def _exchange(comm, container, index, destination, dtype):
    per_rank = [container.pack(index[destination == r], dtype) for r in range(comm.size)]
    return list(comm.alltoallv_records(per_rank, dtype))
