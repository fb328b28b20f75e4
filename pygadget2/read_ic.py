"""Reading initial conditions (and snapshots for RestartFlag 2) into a Run: GADGET-2's
`read_ic.c` (`read_ic`, `find_files`, `read_file`, `distribute_file`) and `allocate_memory`
(spec: formats.md §6.1–§6.6 items 1–4, logs.md §7.1 item 9).

The file structure is parsed by :mod:`pygadget2.snapformat`; this module adds GADGET-2's
behaviour on top: file discovery (`<name>.0` first, then `<name>`), the assignment of files and of
particle shares to the ranks (every rank reads its own share of the file directly, so the result
is GADGET-2's distribution without sending particles around), the local storage order (gas
appended, non-gas of a new file inserted before the non-gas already held), the stdout lines
and the post-processing (masses from the mass table, InitGasTemp, MinEgySpec).

Extension over GADGET-2 (documented): the byte order is detected from the header marker, so
big-endian ICs read on a little-endian machine (and vice versa); 8-byte IDs or float blocks are
converted to the compiled ID/FLOAT types.  Bad files end the run with GADGET-2's own message
and endrun code first, followed by a line `pygadget2: ...` naming file, block and byte offset.
Before anything is allocated, every file is scanned and its header totals checked against the
particles the files hold (:func:`check_ic_files`), and the time span checked
(:func:`check_time_span`); after reading, ICs GADGET-2 would integrate into nonsense are refused
(:func:`check_particles`, non-finite values in `_read_chunk`).  Unknown blocks and trailing
bytes, which GADGET-2 ignores, are named in a warning on stderr.
"""

import math
import os
import sys

import numpy as np

from . import snapformat as sf
from .allvars import Allocation, BOLTZMANN, HYDROGEN_MASSFRAC, PROTONMASS, Particles, SphParticles, gamma_of
from .endrun import EndRun
from .logs import d09

TYPE_LABELS = ("Type 0 (gas):   ", "Type 1 (halo):  ", "Type 2 (disk):  ", "Type 3 (bulge): ",
               "Type 4 (stars): ", "Type 5 (bndry): ")


def _print(text):
    sys.stdout.write(text)
    sys.stdout.flush()


def distribute_file(nfiles, firstfile, firsttask, lasttask, task):
    """GADGET-2's `distribute_file`: (file number, master task, last task) of `task`."""
    if nfiles > 1:
        ntask = lasttask - firsttask + 1
        filesleft = int((float(ntask // 2) / ntask) * nfiles)
        filesleft = min(max(filesleft, 1), nfiles - 1)
        tasksleft = ntask // 2
        if task <= firsttask + tasksleft - 1:
            return distribute_file(filesleft, firstfile, firsttask, firsttask + tasksleft - 1, task)
        return distribute_file(nfiles - filesleft, firstfile + filesleft, firsttask + tasksleft, lasttask, task)
    return firstfile, firsttask, lasttask


def ic_file_name(fname, fmt, filenr=None):
    name = fname if filenr is None else "%s.%d" % (fname, filenr)
    return name + ".hdf5" if fmt == 3 else name


def gadget_error(err: sf.SnapshotFormatError, fmt_code=None) -> EndRun:
    """An EndRun for a bad file: GADGET-2's message and code first, then ours."""
    code = err.gadget_code if err.gadget_code is not None else (fmt_code or 1)
    message = (err.gadget_message or "") + "pygadget2: %s\n" % err
    return EndRun(code, message, collective=False)


def find_files(run, fname, fmt) -> int:
    """GADGET-2's `find_files`: the number of IC files (formats.md §6.1); rank 0 looks."""
    comm = run.comm
    first, single = ic_file_name(fname, fmt, 0), ic_file_name(fname, fmt)
    num_files = 0
    if comm.rank == 0:
        for candidate, forced in ((first, None), (single, 1)):
            if os.path.isfile(candidate):
                try:
                    header = _peek_header(candidate)
                except sf.SnapshotFormatError as err:
                    num_files = gadget_error(err)
                    break
                num_files = forced or int(header["num_files"])
                if num_files > 0:
                    break
    num_files = comm.bcast(num_files, root=0)
    if isinstance(num_files, EndRun):
        raise num_files
    if num_files > 0:
        return num_files
    raise EndRun(0, "\nCan't find initial conditions file.neither as '%s'\nnor as '%s'\n" % (first, single))


def _peek_header(path):
    """The header of `path` (little-endian record) without checking the blocks."""
    fmt, order = sf.detect_format(path)
    if fmt == 3:
        return sf._scan_hdf5(path).header
    with open(path, "rb") as fh:
        fh.seek(20 if fmt == 2 else 4)
        raw = fh.read(sf.HEADER_SIZE)
    if len(raw) < sf.HEADER_SIZE:
        raise sf.SnapshotFormatError(path, "file ends inside the header", "HEAD", 0,
                                     gadget_message="incorrect header format\n", gadget_code=890)
    return np.frombuffer(raw, sf.header_dtype(order), 1).astype(sf.HEADER_DTYPE)[0]


def file_jobs(num_files, fname, fmt, rank, ntask):
    """The (file name, master task, last task) this rank takes part in, in GADGET-2's order."""
    jobs = []
    rest = num_files
    while rest > ntask:
        jobs.append((ic_file_name(fname, fmt, rank + (rest - ntask)), rank, rank))
        rest -= ntask
    if rest > 0:
        filenr, master, last = distribute_file(rest, 0, 0, ntask - 1, rank)
        name = ic_file_name(fname, fmt, filenr if num_files > 1 else None)
        jobs.append((name, master, last))
    return jobs


def share(n, ntask, k):
    """(start, count) of the k-th of `ntask` tasks reading `n` particles of one type."""
    base, extra = divmod(int(n), ntask)
    return k * base + min(k, extra), base + (1 if k < extra else 0)


class _Reader:
    """Accumulates the particles read by one rank in GADGET-2's local storage order."""

    def __init__(self, run):
        self.run = run
        self.gas = []  # chunks appended in reading order
        self.others = []  # chunks, each new file's inserted in front
        self.tot_num_part = 0
        self.mass_table = None
        self.max_part = self.max_part_sph = 0
        self.header = None
        self.num_part = 0


def _wanted_blocks(run, layout):
    """Blocks read for this restart flag and option set, in block order (formats.md §6.4)."""
    names = ["POS", "VEL", "ID", "MASS", "U"]
    if run.restart_flag != 0:
        names += ["RHO", "HSML"]
        names += [b.name for b in sf.BLOCKS if b.flag and getattr(run.cfg, b.flag)]
    return names


def _scan_ic_file(path, fmt) -> sf.FileLayout:
    """The structure of IC file `path`, or the EndRun GADGET-2 (then pygadget2) reports for it."""
    if not os.path.isfile(path):
        raise EndRun(123, "can't open file `%s' for reading initial conditions.\n" % path, collective=False)
    try:
        layout = sf.scan_file(path)
    except sf.SnapshotFormatError as err:
        raise gadget_error(err)
    if layout.format != fmt:
        raise EndRun(890, "incorrect header format\npygadget2: file '%s' is a format-%d file, but ICFormat is %d\n"
                     % (path, layout.format, fmt), collective=False)
    return layout


def check_ic_files(run, fname, fmt, num_files) -> None:
    """pygadget2 addition, before anything is allocated: rank 0 scans every IC file (structure,
    block sizes against the header counts) and checks that each header's particle totals are
    the counts the files hold; unknown blocks and trailing bytes (which GADGET-2 ignores) are
    named on stderr.  Every rank raises the same EndRun if a check fails."""
    problem = None
    if run.comm.rank == 0:
        names = [ic_file_name(fname, fmt, i if num_files > 1 else None) for i in range(num_files)]
        try:
            layouts = [_scan_ic_file(name, fmt) for name in names]
            _check_totals(layouts)
            check_time_span(run, layouts[0])
        except EndRun as stop:
            problem = stop
        else:
            for layout in layouts:
                for info in layout.extras():
                    _warn("%s; ignored, as GADGET-2 ignores what follows the blocks it reads"
                          % info.describe(layout.path))
    problem = run.comm.bcast(problem, root=0)
    if problem is not None:
        raise problem


def check_time_span(run, layout) -> None:
    """The run starts at TimeBegin (RestartFlag 0) or at the snapshot's time (RestartFlag 2) and
    must end later, at a finite TimeMax; a comoving start is a scale factor > 0.  (GADGET-2 runs
    on with such values -- also with TimeMax `abc`, which atof reads as 0 -- and stops at its
    first step with error 818, or integrates nonsense.)"""
    p = run.params
    if run.restart_flag == 2:
        begin = float(layout.header["time"])
        start = "the time %s of the snapshot '%s' (header field time) RestartFlag 2 starts from" % (
            _g(begin), layout.path)
    else:
        begin = float(p.TimeBegin)
        start = "TimeBegin (%s) = %s" % (p.where("TimeBegin"), _g(begin))
    tmax = float(p.TimeMax)
    problem = None
    if p.ComovingIntegrationOn and not begin > 0:
        problem = "with ComovingIntegrationOn the start is a scale factor and must be larger than 0, " \
                  "but it is %s" % start
    elif not (math.isfinite(begin) and math.isfinite(tmax) and tmax > begin):
        problem = "TimeMax (%s) = %s must be a finite time later than %s: there is no time span to " \
                  "integrate (GADGET-2 runs on and ends at its first step with error 818)" % (p.where("TimeMax"), _g(tmax), start)
    if problem:
        raise EndRun(1, "pygadget2: %s.\n" % problem, collective=True)


def _warn(text):
    sys.stdout.flush()
    sys.stderr.write("pygadget2: warning: %s\n" % text)
    sys.stderr.flush()


_HDF5_COUNT_NAMES = {"npart": "NumPart_ThisFile", "npartTotal": "NumPart_Total",
                     "npartTotalHighWord": "NumPart_Total_HighWord"}


def _check_totals(layouts) -> None:
    """Each header's totals as GADGET-2 computes them (npartTotal, or npart for a single file,
    plus npartTotalHighWord << 32) must equal the particles the files hold, type by type."""
    held = [sum(layout.npart[t] for layout in layouts) for t in range(sf.NTYPES)]
    nfiles = len(layouts)
    for layout in layouts:
        h = layout.header
        names = _HDF5_COUNT_NAMES if layout.format == 3 else {k: k for k in _HDF5_COUNT_NAMES}
        low = "npart" if int(h["num_files"]) <= 1 else "npartTotal"
        for t in range(sf.NTYPES):
            high = int(h["npartTotalHighWord"][t])
            total = int(h[low][t]) + (high << 32)
            if total == held[t]:
                continue
            fields = "%s[%d] = %d" % (names[low], t, int(h[low][t]))
            if high:
                fields += " + %s[%d] = %d times 2^32" % (names["npartTotalHighWord"], t, high)
            raise EndRun(1, "pygadget2: file '%s': the header gives %d type-%d particles in total (%s), "
                            "but %s %d (%s[%d]%s); GADGET-2 would allocate memory and distribute the "
                            "particles for the wrong total.\n"
                         % (layout.path, total, t, fields,
                            "the file holds" if nfiles == 1 else "the %d files hold" % nfiles, held[t],
                            names["npart"], t, "" if nfiles == 1 else " summed over the files"),
                         collective=True)


def _read_one_file(run, reader, path, master, last, fmt):
    comm = run.comm
    rank = comm.rank
    is_reader = rank == master
    layout = _scan_ic_file(path, fmt)
    header = layout.header
    npart = [int(x) for x in header["npart"]]
    if is_reader and fmt == 2:
        _print("Reading header => '%s' (%d byte)\n" % (layout.head_label.decode("latin-1"), layout.head_nextblock))
    if reader.tot_num_part == 0:
        _first_header(run, reader, header)
    if is_reader:
        _print_file_summary(path, rank, master, last, header, reader.mass_table)
    ntask = last - master + 1
    k = rank - master
    shares = [share(npart[t], ntask, k) for t in range(sf.NTYPES)]
    n_new = sum(c for _s, c in shares)
    if reader.num_part + n_new > reader.max_part:  # GADGET-2: "too many particles", endrun(1313)
        reader.max_part = reader.num_part + n_new
    chunk = {t: {} for t in range(sf.NTYPES)}
    for name in _wanted_blocks(run, layout):
        spec = sf.BLOCK_BY_NAME[name]
        if spec.count(npart, reader.mass_table) == 0:
            continue
        info = layout.block(name)
        if info is None:
            raise EndRun(778, "I/O error (fread) on task=%d has occured: Success\n"
                              "pygadget2: file '%s': block %s (needed for RestartFlag %d with this option set) "
                              "is not in the file\n" % (rank, path, name, run.restart_flag), collective=False)
        if is_reader and fmt == 2:
            _print("Reading header => '%s' (%d byte)\n" % (info.label.decode("latin-1"), info.nextblock))
        for t in range(sf.NTYPES):
            start, count = shares[t]
            if info.counts[t] and count:
                chunk[t][name] = _read_chunk(layout, name, t, start, count)
    reader.gas.append(_assemble(run, [0], shares, chunk))
    reader.others.insert(0, _assemble(run, range(1, sf.NTYPES), shares, chunk))
    reader.num_part += n_new
    reader.header = layout


FINITE_BLOCKS = ("POS", "VEL", "MASS", "U")


def _read_chunk(layout, name, ptype, start, count):
    """Particles start..start+count of type `ptype` of block `name`; non-finite values of the
    blocks a run integrates (NaN, inf: GADGET-2 runs on with them) end the run, naming them."""
    try:
        data = sf.read_block(layout, name, ptype, start, count)
    except sf.SnapshotFormatError as err:
        raise gadget_error(err)
    if name in FINITE_BLOCKS:
        bad = ~np.isfinite(data) if data.ndim == 1 else ~np.all(np.isfinite(data), axis=1)
        if bad.any():
            first = int(np.argmax(bad))
            raise EndRun(1, "pygadget2: file '%s', block %s: %d of the type-%d particles have non-finite "
                            "values (NaN or inf), the first of them particle %d of type %d in the file: %s\n"
                         % (layout.path, name, int(bad.sum()), ptype, start + first, ptype, data[first]),
                         collective=False)
    return data


def check_particles(run, fname) -> None:
    """pygadget2 addition: ICs GADGET-2 would integrate into nonsense or divide by zero on end
    the run here, at read time: all masses zero, all particles at one point (zero extent)."""
    P, comm = run.P, run.comm
    total_mass = comm.allreduce_sum(float(np.sum(P.mass, dtype=np.float64)))
    total = run.state.tot_num_part
    if total_mass == 0:
        raise EndRun(1, "pygadget2: initial conditions '%s': all %d particle masses are zero (mass table %s "
                        "and MASS block): there is nothing to gravitate.\n"
                     % (fname, total, " ".join(_g(m) for m in run.state.mass_table)), collective=True)
    pos = P.pos.astype(np.float64)
    low = comm.allreduce_min(pos.min(axis=0) if P.n else np.full(3, np.inf))
    high = comm.allreduce_max(pos.max(axis=0) if P.n else np.full(3, -np.inf))
    if np.all(np.asarray(high) - np.asarray(low) == 0):
        raise EndRun(1, "pygadget2: initial conditions '%s': all %d particles are at one point (%s) (POS "
                        "block): the particle distribution has zero extent, and the domain decomposition "
                        "divides by it.\n" % (fname, total, ", ".join(_g(x) for x in low)), collective=True)


def _first_header(run, reader, header):
    """GADGET-2's `All.TotNumPart == 0` branch: totals, mass table, allocation, flag-2 time."""
    npart_total = np.array(header["npart"] if int(header["num_files"]) <= 1 else header["npartTotal"], np.int64)
    high = np.array(header["npartTotalHighWord"], np.int64)
    totals = (npart_total & 0xFFFFFFFF) + (high << 32)
    st = run.state
    st.tot_n_gas = int(totals[0])
    st.tot_num_part = reader.tot_num_part = int(totals.sum())
    reader.mass_table = [float(x) for x in header["mass"]]
    st.mass_table = np.array(reader.mass_table, dtype=np.float64)
    if st.tot_num_part < run.comm.size:
        raise EndRun(1, "pygadget2: the ICs hold %d particle(s), fewer than the %d MPI ranks: every rank "
                        "needs particles of its own; run on at most %d rank(s)\n"
                     % (st.tot_num_part, run.comm.size, st.tot_num_part), collective=True)
    run.alloc = Allocation.of(float(run.params.PartAllocFactor), float(run.params.TreeAllocFactor),
                              st.tot_num_part, st.tot_n_gas, run.comm.size)
    reader.max_part = run.alloc.max_part
    reader.max_part_sph = run.alloc.max_part_sph
    _print_allocation(run, reader)
    if run.restart_flag == 2:
        st.time = st.time_begin = float(header["time"])


def _print_allocation(run, reader):
    if run.comm.rank != 0:
        return
    from . import structs

    if reader.max_part > 0:
        size = structs.sizeof("particle_data", run.cfg)
        _print("\nAllocated %s MByte for particle storage. %d\n\n" % (_g(reader.max_part * size / 1048576.0), size))
    if reader.max_part_sph > 0:
        size = structs.sizeof("sph_particle_data", run.cfg)
        _print("Allocated %s MByte for storage of SPH data. %d\n\n" % (_g(reader.max_part_sph * size / 1048576.0), size))


def _g(value):
    return "%g" % value


def _print_file_summary(path, rank, master, last, header, mass_table):
    npart = [int(x) for x in header["npart"]]
    totals = header["npart"] if int(header["num_files"]) <= 1 else header["npartTotal"]
    lines = ["\nreading file `%s' on task=%d (contains %d particles.)\n" % (path, rank, sum(npart)),
             "distributing this file to tasks %d-%d\n" % (master, last)]
    for t in range(sf.NTYPES):
        tot = int(np.uint32(totals[t]))
        lines.append("%s%8d  (tot=%6d%09d) masstab=%s\n" % (TYPE_LABELS[t], npart[t], tot // 1000000000,
                                                            tot % 1000000000, _g(mass_table[t])))
    _print("".join(lines) + "\n")


def _assemble(run, types, shares, chunk):
    """The particles of `types` read from one file by this rank, as native arrays."""
    cfg = run.cfg
    fdt, idt = np.dtype(cfg.FLOAT_DTYPE), np.dtype(cfg.ID_DTYPE)
    out = {"pos": [], "vel": [], "id": [], "type": [], "mass": [], "u": [], "rho": [], "hsml": []}
    for t in types:
        n = shares[t][1]
        if n == 0:
            continue
        c = chunk[t]
        out["pos"].append(np.asarray(c["POS"], fdt))
        out["vel"].append(np.asarray(c["VEL"], fdt))
        out["id"].append(np.asarray(c["ID"]).astype(idt))
        out["type"].append(np.full(n, t, np.int32))
        out["mass"].append(np.asarray(c["MASS"], fdt) if "MASS" in c else np.zeros(n, fdt))
        if t == 0:
            for key, block in (("u", "U"), ("rho", "RHO"), ("hsml", "HSML")):
                out[key].append(np.asarray(c[block], fdt) if block in c else np.zeros(n, fdt))
    return out


def _concat(chunks, key, shape, dtype):
    parts = [c[key] for c in chunks if c[key]]
    parts = [p for group in parts for p in group]
    return np.concatenate(parts) if parts else np.zeros(shape, dtype)


def read_ic(run, fname) -> None:
    """GADGET-2's `read_ic(fname)` for RestartFlag 0 and 2 (formats.md §6.1–§6.6 items 1–4)."""
    params, cfg, comm = run.params, run.cfg, run.comm
    fmt = int(params.ICFormat)
    if fmt == 3 and not cfg.HAVE_HDF5:
        raise EndRun(0, "Code wasn't compiled with HDF5 support enabled!\n")
    num_files = find_files(run, fname, fmt)
    check_ic_files(run, fname, fmt, num_files)
    reader = _Reader(run)
    for path, master, last in file_jobs(num_files, fname, fmt, comm.rank, comm.size):
        _read_one_file(run, reader, path, master, last, fmt)
    _grow_allocation(run, reader)
    _store(run, reader)
    _postprocess(run)
    check_particles(run, fname)
    comm.barrier()
    if comm.rank == 0:
        _print("reading done.\n")
        _print("Total number of particles :  %s\n\n" % d09(run.state.tot_num_part))


def _grow_allocation(run, reader):
    """Where GADGET-2 stops with `too many particles` (endrun 1313: a rank got more particles
    than PartAllocFactor allows), pygadget2 raises MaxPart on every rank alike and says so."""
    need = int(run.comm.allreduce_max(reader.max_part))
    alloc = run.alloc
    if need <= alloc.max_part:
        return
    if run.comm.rank == 0:
        _print("pygadget2: a rank holds %d particles after reading the ICs, more than MaxPart = %d "
               "(PartAllocFactor %g); MaxPart raised to %d (GADGET-2 stops here: 'too many "
               "particles', error 1313)\n" % (need, alloc.max_part, float(run.params.PartAllocFactor), need))
    alloc.max_part = need
    alloc.max_nodes = max(alloc.max_nodes, int(float(run.params.TreeAllocFactor) * need))


def _store(run, reader):
    cfg = run.cfg
    fdt, idt = np.dtype(cfg.FLOAT_DTYPE), np.dtype(cfg.ID_DTYPE)
    chunks = reader.gas + reader.others
    n = reader.num_part
    P = Particles.empty(n, fdt, idt, cfg)
    P.pos[:] = _concat(chunks, "pos", (0, 3), fdt)
    P.vel[:] = _concat(chunks, "vel", (0, 3), fdt)
    P.id[:] = _concat(chunks, "id", (0,), idt)
    P.type[:] = _concat(chunks, "type", (0,), np.int32)
    P.mass[:] = _concat(chunks, "mass", (0,), fdt)
    n_gas = int(np.count_nonzero(P.type == 0))
    SphP = SphParticles.empty(n_gas, fdt)
    SphP.entropy[:] = _concat(reader.gas, "u", (0,), fdt)
    SphP.density[:] = _concat(reader.gas, "rho", (0,), fdt)
    SphP.hsml[:] = _concat(reader.gas, "hsml", (0,), fdt)
    run.P, run.SphP = P, SphP
    layout = reader.header
    native = np.frombuffer(layout.header_raw, sf.header_dtype(layout.byteorder), 1).astype(sf.HEADER_DTYPE)
    run.header_carry = native.tobytes()[sf.CARRY_OFFSET:]
    run.flag_entropy_instead_u = int(native[0]["flag_entropy_instead_u"])


def _postprocess(run):
    """formats.md §6.6 items 1–3: masses from the table, InitGasTemp, u >= MinEgySpec."""
    P, SphP, st = run.P, run.SphP, run.state
    for t in range(sf.NTYPES):
        if st.mass_table[t] != 0:
            P.mass[P.type == t] = st.mass_table[t]
    if SphP.n == 0:
        return
    u = SphP.entropy.astype(np.float64)
    init_temp = float(getattr(run.params, "InitGasTemp", 0.0))
    if run.restart_flag == 0 and init_temp > 0:
        u_init = u_init_of(init_temp, run.units, bool(run.cfg.ISOTHERM_EQS))
        u = np.where(SphP.entropy == 0, np.float64(np.asarray(u_init, SphP.entropy.dtype)), u)
    SphP.entropy[:] = np.maximum(float(run.units.MinEgySpec), u)


def u_init_of(init_gas_temp, units, isotherm_eqs=False) -> float:
    """Specific energy of gas at InitGasTemp (formats.md §6.6 item 2)."""
    u = (BOLTZMANN / PROTONMASS) * init_gas_temp
    u *= units.UnitMass_in_g / units.UnitEnergy_in_cgs
    if not isotherm_eqs:
        u *= 1.0 / (gamma_of(False) - 1)
        if init_gas_temp > 1.0e4:
            mu = 4 / (8 - 5 * (1 - HYDROGEN_MASSFRAC))
        else:
            mu = 4 / (1 + 3 * HYDROGEN_MASSFRAC)
        u /= mu
    return u
