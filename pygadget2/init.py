"""Start-up from initial conditions: GADGET-2's `init.c` (`init`, `check_omega`,
`setup_smoothinglengths`), `ngb_treebuild` of `ngb.c` and the tree/ngb allocation messages of
`forcetree.c`/`ngb.c` (spec: formats.md §6.6 items 5–10; logs.md §7.1 items 9–11;
algorithms.md §12.1).

Called by `begrun` for RestartFlag 0 and 2, after the parameters, units and log files are set.
Gas: VelPred = Vel, a tree of the gas alone, the first smoothing lengths and densities, then
the conversion of the ICs' specific energy to the entropic function (unless the header says
the file holds entropies, or ISOTHERM_EQS).  MAKEGLASS > 1 with ICFormat 1 seeds the glass
particles instead of reading ICs (`glass.seed_glass`).
"""

import math

import numba
import numpy as np

from .allvars import MAX_NGB, MAXTOPNODES, gamma_of
from .endrun import EndRun
from .forcetree import FATHER, LEN, MASS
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
    _reset_gas(run)
    _print_allocations(run)
    st.num_forces_since_last_domain_decomp = 1 + st.tot_num_part * p.TreeDomainUpdateFrequency
    st.flag_full_step = True
    domain.domain_decomposition(run)
    ngb_treebuild(run)
    setup_smoothinglengths(run)
    st.tree_reconstruct_flag = True
    if not run.cfg.ISOTHERM_EQS and run.flag_entropy_instead_u == 0:
        a3 = st.time * st.time * st.time if comoving else 1.0
        entropy_from_energy(run.sph_arrays(), gamma_of(False) - 1, a3)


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


def _reset_gas(run) -> None:
    """init()'s SPH start values: VelPred = Vel, no hydro force or entropy change yet; Hsml 0
    and density -1 for a start from ICs (RestartFlag 2 keeps the snapshot's)."""
    SphP = run.sph_arrays()
    n_gas = run.n_gas
    SphP.vel_pred[:] = run.P.vel[:n_gas]
    SphP.hydro_accel[:] = 0
    SphP.dt_entropy[:] = 0
    if run.restart_flag == 0:
        SphP.hsml[:] = 0
        SphP.density[:] = -1


def ngb_treebuild(run) -> None:
    """`ngb_treebuild()`: the gravity tree of the local gas particles alone (GADGET-2's
    `force_treebuild(N_gas)`), for the first smoothing lengths and densities."""
    from . import forcetree, gravtree

    print_root(run, "Begin Ngb-tree construction.\n")
    cfg = run.cfg
    st = run.state
    gas = run.P.take(slice(0, run.n_gas))  # views: the tiny-node re-routing updates P.grav_cost
    tree = gravtree.build_growing(run, gas, run.sph_arrays().hsml)
    forcetree.update_pseudoparticles(tree, run.comm, st.force_softening, cfg.UNEQUALSOFTENINGS,
                                     cfg.ADAPTIVE_GRAVSOFT_FORGAS)
    forcetree.flag_local(tree)
    run.tree = tree
    st.time_of_last_tree_construction = st.time
    print_root(run, "Ngb-Tree contruction finished \n")


def setup_smoothinglengths(run) -> None:
    """`setup_smoothinglengths()`: a first Hsml from the smallest tree node above each gas
    particle holding more than 10·DesNumNgb of its mass (RestartFlag 0), then `density()`."""
    from . import density

    if run.restart_flag == 0 and run.n_gas > 0:
        tree = run.tree
        first_smoothing_lengths(tree.npart, tree.nf, tree.ni, tree.father_p, run.P.mass, run.SphP.hsml,
                                float(run.params.DesNumNgb), bool(run.cfg.TWODIMS))
    density.density(run)


@numba.njit(cache=True)
def first_smoothing_lengths(npart, nf, ni, father_p, mass, hsml, des_num_ngb, twodims):
    for i in range(hsml.shape[0]):
        no = father_p[i]
        while 10 * des_num_ngb * mass[i] > nf[no - npart, MASS]:
            p = ni[no - npart, FATHER]
            if p < 0:
                break
            no = p
        t = no - npart
        if twodims:
            hsml[i] = math.pow(1.0 / math.pi * des_num_ngb * mass[i] / nf[t, MASS], 1.0 / 2) * nf[t, LEN]
        else:
            hsml[i] = math.pow(3.0 / (4 * math.pi) * des_num_ngb * mass[i] / nf[t, MASS], 1.0 / 3) * nf[t, LEN]


@numba.njit(cache=True)
def entropy_from_energy(s, gamma_minus1, a3):
    """The entropic function A = (γ-1) u / (ρ/a³)^(γ-1) from the specific energy u read from
    the ICs (init.c, after the first densities)."""
    for i in range(s.entropy.shape[0]):
        s.entropy[i] = gamma_minus1 * s.entropy[i] / math.pow(s.density[i] / a3, gamma_minus1)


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

