"""Start-up from initial conditions: GADGET-2's `init.c` (`init`, `check_omega`,
`setup_smoothinglengths`) and the tree/ngb allocation messages of `forcetree.c`/`ngb.c`
(spec: formats.md §6.6 items 5–10; logs.md §7.1 items 9–11; algorithms.md §12.1).

Called by `begrun` for RestartFlag 0 and 2, after the parameters and units are set.  SPH (a
later issue) is refused when the ICs turn out to hold gas, before any output file is opened.
MAKEGLASS > 1 with ICFormat 1 seeds the glass particles instead of reading ICs
(`glass.seed_glass`).
"""

import math

import numpy as np

from .allvars import MAX_NGB, MAXTOPNODES
from .endrun import EndRun
from .logs import print_root
from .parameters import c_atoi
from .rng import random_numbers_for


def init(run) -> None:
    """GADGET-2's `init()`: read the ICs and prepare every particle for the first step."""
    from . import domain, gravtree, read_ic

    p = run.params
    st = run.state
    st.time = st.time_begin = p.TimeBegin
    st.time_max = p.TimeMax
    st.err_tol_theta = p.ErrTolTheta  # zeroed after the first walk with TypeOfOpeningCriterion 1
    if p.ICFormat not in (1, 2, 3):
        raise EndRun(0, "ICFormat=%d not supported.\n" % p.ICFormat)
    if int(run.cfg.MAKEGLASS) > 1 and p.ICFormat == 1:
        from .glass import seed_glass

        seed_glass(run)  # MAKEGLASS particles at random positions instead of the ICs
    else:
        read_ic.read_ic(run, p.InitCondFile)
    if st.tot_n_gas > 0:
        raise EndRun(1, "pygadget2: not implemented yet: SPH (the ICs contain %d gas particles). "
                        "Nothing was written.\n" % st.tot_n_gas)
    st.time = st.time_begin
    st.ti_current = 0
    comoving = bool(p.ComovingIntegrationOn)
    if comoving:
        st.timebase_interval = (math.log(st.time_max) - math.log(st.time_begin)) / (1 << 28)
    else:
        st.timebase_interval = (st.time_max - st.time_begin) / (1 << 28)
    gravtree.set_softenings(run)
    st.num_current_ti_step = 0
    st.snapshot_file_count = 0
    if run.restart_flag == 2:
        st.snapshot_file_count = c_atoi(p.InitCondFile[-3:].encode("utf-8", "surrogateescape")) + 1
    st.tot_num_of_forces = 0
    st.num_forces_since_last_domain_decomp = 0
    if comoving and p.PeriodicBoundariesOn == 1:
        check_omega(run)
    st.time_last_statistics = st.time_begin - p.TimeBetStatistics
    P = run.P
    if comoving:
        P.vel[:] = (P.vel.astype(np.float64) * (math.sqrt(st.time) * st.time)).astype(P.vel.dtype)
    _reset_particles(run)
    _print_allocations(run)
    st.num_forces_since_last_domain_decomp = 1 + st.tot_num_part * p.TreeDomainUpdateFrequency
    st.flag_full_step = True
    domain.domain_decomposition(run)
    print_root(run, "Begin Ngb-tree construction.\n")
    print_root(run, "Ngb-Tree contruction finished \n")
    st.tree_reconstruct_flag = True


def _reset_particles(run) -> None:
    P = run.P
    P.grav_accel[:] = 0
    P.grav_pm[:] = 0
    P.ti_endstep[:] = 0
    P.ti_begstep[:] = 0
    P.old_acc[:] = 0
    P.grav_cost[:] = 1
    P.potential[:] = 0
    run.state.pm_ti_begstep = run.state.pm_ti_endstep = 0
    if run.cfg.FLEXSTEPS:
        run.state.present_min_step = 1 << 28
        P.flex_step_grp[:] = ((1 << 28) * random_numbers_for(run, P.id)).astype(np.int32)


def _print_allocations(run) -> None:
    """The `allocated ... for ngb search` and `Allocated ... for BH-tree` lines."""
    from . import structs

    max_part, max_nodes = run.alloc.max_part, run.alloc.max_nodes
    node_bytes = structs.sizeof("NODE", run.cfg) + structs.sizeof("extNODE", run.cfg)
    total = (max_nodes + 1) * node_bytes + (max_part + MAXTOPNODES) * 4 + max_part * 4
    print_root(run, "allocated %g Mbyte for ngb search.\n" % (MAX_NGB * 4 / (1024.0 * 1024.0)))
    print_root(run, "\nAllocated %g MByte for BH-tree. %d\n\n" % (total / (1024.0 * 1024.0), node_bytes))


def check_omega(run) -> None:
    """Compare the mass in the box with Omega0 (comoving periodic runs)."""
    p = run.params
    u = run.units
    mass = run.comm.allreduce_sum(float(np.sum(run.P.mass, dtype=np.float64)))
    omega = mass / (p.BoxSize * p.BoxSize * p.BoxSize) / (3 * u.Hubble * u.Hubble / (8 * math.pi * u.G))
    if abs(omega - p.Omega0) > 1.0e-3:
        raise EndRun(1, "\n\nI've found something odd!\n"
                        "The mass content accounts only for Omega=%g,\nbut you specified Omega=%g in the parameterfile.\n"
                        "\nI better stop.\n" % (omega, p.Omega0))

