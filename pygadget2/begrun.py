"""Start-up of a run: GADGET-2's `begrun.c` (`begrun`, `set_units`, `open_outputfiles`) and
`allocate.c` (`allocate_commbuffers`) (spec: algorithms.md §1 units, §12.1 order of operations;
logs.md §7.1 items 2-7 for stdout; parameters.md §1/§6 for the restart flag).

Order, as in GADGET-2: banner -> parameter file (+ checks) -> communication-buffer sizes ->
units -> [PERIODIC && (!PMGRID || FORCETEST)] Ewald tables -> random numbers -> [PMGRID]
long-range init -> flag 0/2: random table + initial conditions; other flags: restart files ->
[PMGRID] PM regions -> [comoving] drift tables -> next output time; the files in OutputDir
(usedvalues, config record, logs) are written last, once all checks have passed (GADGET-2 opens
the logs right after the Ewald tables).

Modules of later stages (ewald, longrange, rng, init, driftfac, timestep) are imported only
when called.  Every flag other than 0 and 2 resumes from restart files (:mod:`restart`:
GADGET-2's `restart(RestartFlag)` and the copying of the changeable parameters), in place of
`set_random_numbers()` and `init()`; as for the other flags, nothing is written into OutputDir
before the restart files and the new parameter file have passed every check.
"""

import math
import os
import sys

from . import structs
from .allvars import (BOLTZMANN, GRAVITY, HUBBLE, HYDROGEN_MASSFRAC, PROTONMASS,
                      SEC_PER_MEGAYEAR, BunchSizes, Units, gamma_of)
from .endrun import EndRun
from .logs import LogFiles, c_g, c_int32, print_root

GADGETVERSION = "2.0"


def banner(ntask: int) -> str:
    """`begrun()`'s first two messages."""
    return "\nThis is Gadget, version `%s'.\n\nRunning on %d processors.\n" % (GADGETVERSION, ntask)


# --- units (algorithms.md §1) --------------------------------------------------------------
def set_units(params, cfg) -> Units:
    """GADGET-2's `set_units()`, with C's operation order (`pow` is the C library's)."""
    length = params.UnitLength_in_cm
    mass = params.UnitMass_in_g
    velocity = params.UnitVelocity_in_cm_per_s
    time_s = length / velocity
    if params.GravityConstantInternal == 0:
        g = GRAVITY / math.pow(length, 3) * mass * math.pow(time_s, 2)
    else:
        g = params.GravityConstantInternal
    pressure = mass / length / math.pow(time_s, 2)
    energy = mass * math.pow(length, 2) / math.pow(time_s, 2)
    meanweight = 4.0 / (1 + 3 * HYDROGEN_MASSFRAC)
    if cfg.ISOTHERM_EQS:
        min_egy_spec = 0.0
    else:
        gamma_minus1 = gamma_of(False) - 1
        min_egy_spec = 1 / meanweight * (1.0 / gamma_minus1) * (BOLTZMANN / PROTONMASS) * params.MinGasTemp
        min_egy_spec *= mass / energy
    return Units(
        UnitLength_in_cm=length,
        UnitMass_in_g=mass,
        UnitVelocity_in_cm_per_s=velocity,
        UnitTime_in_s=time_s,
        UnitTime_in_Megayears=time_s / SEC_PER_MEGAYEAR,
        G=g,
        UnitDensity_in_cgs=mass / math.pow(length, 3),
        UnitPressure_in_cgs=pressure,
        UnitCoolingRate_in_cgs=pressure / time_s,
        UnitEnergy_in_cgs=energy,
        Hubble=HUBBLE * time_s,
        MinEgySpec=min_egy_spec,
    )


def units_text(units: Units) -> str:
    """The units block `set_units()` prints (note the blank before the newline on Unit lines)."""
    return ("\nHubble (internal units) = %s\n" % c_g(units.Hubble)
            + "G (internal units) = %s\n" % c_g(units.G)
            + "UnitMass_in_g = %s \n" % c_g(units.UnitMass_in_g)
            + "UnitTime_in_s = %s \n" % c_g(units.UnitTime_in_s)
            + "UnitVelocity_in_cm_per_s = %s \n" % c_g(units.UnitVelocity_in_cm_per_s)
            + "UnitDensity_in_cgs = %s \n" % c_g(units.UnitDensity_in_cgs)
            + "UnitEnergy_in_cgs = %s \n" % c_g(units.UnitEnergy_in_cgs)
            + "\n")


def print_units(run) -> None:
    print_root(run, units_text(run.units))


# --- communication buffers (allocate.c) ----------------------------------------------------
def commbuffer_sizes(buffer_size_mb: int, cfg) -> dict:
    """`allocate_commbuffers()`'s bunch sizes: `BufferSize*1024*1024` in C int arithmetic,
    divided (as size_t) by the struct sizes of the option set; force and domain made even."""
    size = lambda name: structs.sizeof(name, cfg)  # noqa: E731
    total = c_int32(buffer_size_mb * 1024 * 1024) % (1 << 64)  # int -> size_t

    def bunch(denominator, even):
        count = c_int32(total // denominator)
        return count - (count & 1) if even else count

    return {
        "force": bunch(size("gravdata_index") + 2 * size("gravdata_in"), True),
        "density": bunch(2 * size("densdata_in") + 2 * size("densdata_out"), False),
        "hydro": bunch(2 * size("hydrodata_in") + 2 * size("hydrodata_out"), False),
        "domain": bunch(size("particle_data") + size("sph_particle_data") + 8, True),
    }


def allocate_commbuffers(run) -> dict:
    """Compute the bunch sizes into `run.bunch_sizes` and print GADGET-2's messages."""
    mb = run.params.BufferSize
    nbytes = c_int32(mb * 1024 * 1024) % (1 << 64)
    if nbytes >= (1 << 63):  # a negative int as size_t: malloc fails
        raise EndRun(2, "failed to allocate memory for `CommBuffer' (%s MB).\n"
                     % c_g(nbytes / (1024.0 * 1024.0)), collective=True)
    sizes = commbuffer_sizes(mb, run.cfg)
    run.bunch_sizes = BunchSizes(**sizes)
    print_root(run,
                "\nAllocated %d MByte communication buffer per processor.\n\n" % mb
                + "Communication buffer has room for %d particles in gravity computation\n" % sizes["force"]
                + "Communication buffer has room for %d particles in density computation\n" % sizes["density"]
                + "Communication buffer has room for %d particles in hydro computation\n" % sizes["hydro"]
                + "Communication buffer has room for %d particles in domain decomposition\n" % sizes["domain"]
                + "\n")
    return sizes


# --- parameters -----------------------------------------------------------------------------
def read_parameters(run):
    """Rank 0 reads the parameter file (run.parameter_file); every rank gets the result
    or raises the same EndRun (GADGET-2 broadcasts the error flag and the All struct)."""
    from .parameters import read_parameter_file

    comm = run.comm
    result = None
    if comm.rank == 0:
        try:
            result = read_parameter_file(run.parameter_file, comm.size, run.cfg)
        except EndRun as stop:
            result = ("EndRun", stop.code, stop.message)  # exceptions do not pickle their code
        sys.stdout.flush()
    result = comm.bcast(result, root=0)
    if isinstance(result, tuple):
        raise EndRun(result[1], result[2], collective=True)
    run.params = result
    return result


def write_config_record(run) -> None:
    """pygadget2 addition: the active option set, as `<OutputDir>pygadget2-config.txt`."""
    if run.comm.rank != 0:
        return
    from .options import config_listing

    path = run.params.OutputDir + "pygadget2-config.txt"
    try:
        with open(path, "w") as handle:
            handle.write(config_listing(run.cfg))
    except OSError as exc:
        sys.stderr.write("pygadget2: cannot write %s: %s\n" % (path, exc.strerror))


# --- log files ------------------------------------------------------------------------------
def open_outputfiles(run) -> None:
    """GADGET-2's `open_outputfiles()`: the four logs ("w" for flag 0, else "a"), and with
    FORCETEST an empty forcetest.txt for flag 0."""
    is_root = run.comm.rank == 0
    if run.restart_flag not in (0, 2):
        from .restart import cut_logs_back

        cut_logs_back(run)
    run.logs = LogFiles(run.params.OutputDir, run.params, run.restart_flag, is_root)
    if is_root and run.cfg.FORCETEST and run.restart_flag == 0:
        path = run.params.OutputDir + "forcetest.txt"
        try:
            open(path, "w").close()
        except OSError:
            raise EndRun(1, "error in opening file '%s'\n" % path, collective=False)


def _resume_from_restart(run) -> None:
    """begrun's `else` branch for RestartFlag 1 (and every flag other than 0 and 2)."""
    from .restart import resume

    resume(run)


def check_output_dir(run) -> None:
    """The OutputDir must exist and be writable: GADGET-2 finds out when `open_outputfiles()`
    fails (`error in opening file '<OutputDir>cpu.txt'`, endrun(1)); pygadget2 checks it first,
    with the same message, before anything is read or written."""
    out = run.params.OutputDir
    directory = out if out else "."
    if not (os.path.isdir(directory) and os.access(directory, os.W_OK | os.X_OK)):
        if run.comm.rank == 0:
            reason = "does not exist" if not os.path.exists(directory) else "is not a writable directory"
            sys.stderr.write("pygadget2: OutputDir '%s' %s\n" % (out, reason))
        raise EndRun(1, "error in opening file '%s%s'\n" % (out, run.params.CpuFile), collective=True)


def open_run_files(run) -> None:
    """What begrun writes into OutputDir, once everything has been checked and the ICs (or the
    restart files) have been read: `parameters-usedvalues`, `pygadget2-config.txt` and the log
    files.  (GADGET-2 writes them before reading the ICs, so a run that then fails has already
    truncated the logs of the previous run; pygadget2 leaves them alone.)"""
    from .parameters import copy_usedvalues

    if run.comm.rank == 0:
        copy_usedvalues(run.parameter_file, run.params)
    write_config_record(run)
    open_outputfiles(run)


def begrun(run) -> None:
    """GADGET-2's `begrun()` on the run object (algorithms.md §12.1), with every check before
    the first file in OutputDir is opened for writing (:func:`open_run_files`)."""
    cfg = run.cfg
    print_root(run, banner(run.comm.size))
    if run.params is None:
        read_parameters(run)
    allocate_commbuffers(run)
    run.units = set_units(run.params, cfg)
    print_units(run)
    check_output_dir(run)
    if run.external is not None:
        run.external.check(run)  # pygadget2's external potential: before anything is written
    from .io import check_output_options

    check_output_options(run)  # GADGET-2 finds these at the first snapshot, after the logs are opened
    from . import longrange

    longrange.check_gravity_setup(run)  # BoxSize, ASMTH, RCUT
    if cfg.PERIODIC and (not cfg.PMGRID or cfg.FORCETEST):
        from .ewald import ewald_init

        ewald_init(run)
    from . import rng

    if run.rng is None:
        run.rng = rng.Ranlxd1(42)
    if cfg.PMGRID:
        longrange.long_range_init(run)
    run.state.time_last_restart_file = run.state.cpu_this_run
    if run.restart_flag in (0, 2):
        rng.set_random_numbers(run)
        from .init import init

        init(run)
    else:
        _resume_from_restart(run)
    if cfg.PMGRID:
        longrange.long_range_init_regionsize(run)  # the mesh regions are checked here
    if run.params.ComovingIntegrationOn:
        from .driftfac import init_drift_table

        init_drift_table(run)
    from .timestep import find_next_outputtime

    ti = run.state.ti_current + (1 if run.restart_flag == 2 else 0)
    run.state.ti_nextoutput = find_next_outputtime(run, ti)
    run.state.time_last_restart_file = run.state.cpu_this_run
    from .restart import check_saveable

    check_saveable(run)  # a run state that could not be checkpointed fails now, not hours later
    open_run_files(run)
