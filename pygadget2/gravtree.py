"""Tree gravity driver: GADGET-2's `gravtree.c` (`gravity_tree`, `set_softenings`) and the
opening-criterion repeat of `accel.c` (spec: algorithms.md §2, §3.3, options.md NOGRAVITY /
SELECTIVE_NO_GRAVITY, logs.md §5.1 and §7.2 item 6).

`gravity_tree(run)` does what `compute_accelerations()` does around GADGET's `gravity_tree()`:
one tree-force computation for the active particles and, with TypeOfOpeningCriterion 1 at
`Ti_Current == 0`, the immediate second computation with the relative criterion (two
"Begin tree force." lines, two timings blocks).  The cpu counter `Gravity` is accumulated here
(both calls together), so the caller must not add it again; TreeConstruction, TreeWalk,
CommSum and Imbalance are accumulated per call as GADGET does.

ErrTolTheta lives in `run.state.err_tol_theta` (GADGET's `All.ErrTolTheta`) and is zeroed after
the first call with TypeOfOpeningCriterion 1; `init` sets it from the parameter file.
"""

import time

import numpy as np

from . import forcetree
from .logs import c_div, c_g, d09

SOFTENING_TAGS = ("Gas", "Halo", "Disk", "Bulge", "Stars", "Bndry")


def _cfg(run):
    if run.cfg is not None:
        return run.cfg
    from pygadget2 import config  # noqa: PLC0415
    return config


def set_softenings(run):
    """GADGET's `set_softenings()`: SofteningTable (comoving: capped at MaxPhys/a, strict `>`),
    ForceSoftening = 2.8·SofteningTable, MinGasHsml."""
    p = run.params
    st = run.state
    table = np.zeros(6)
    comoving = bool(int(getattr(p, "ComovingIntegrationOn", 0)))
    for t, name in enumerate(SOFTENING_TAGS):
        eps = float(getattr(p, "Softening" + name))
        if comoving:
            maxphys = float(getattr(p, "Softening" + name + "MaxPhys"))
            table[t] = maxphys / st.time if eps * st.time > maxphys else eps
        else:
            table[t] = eps
    st.softening_table = table
    st.force_softening = 2.8 * table
    st.min_gas_hsml = float(getattr(p, "MinGasHsmlFractional", 0.0)) * st.force_softening[0]


def max_nodes_of(run) -> int:
    from .domain import max_part  # noqa: PLC0415
    return int(float(run.params.TreeAllocFactor) * max_part(run))


def build_tree(run):
    """`force_treebuild(NumPart)` for the Run: a new `run.tree` on `run.domain`."""
    cfg = _cfg(run)
    if run.domain is None:
        from .domain import domain_decomposition  # noqa: PLC0415
        domain_decomposition(run, force=True)
    hsml = run.SphP.hsml if (run.SphP is not None and run.n_gas > 0) else None
    run.tree = None  # free the old tree first: GADGET-2 reuses its node storage, so should the peak memory
    run.tree = forcetree.force_treebuild(
        run.P, hsml, run.n_gas, run.domain, run.state.force_softening, forcetree.rnd_table_of(run),
        max_nodes_of(run), getattr(cfg, "UNEQUALSOFTENINGS", False),
        getattr(cfg, "ADAPTIVE_GRAVSOFT_FORGAS", False), getattr(cfg, "NOTREERND", False),
        rank=run.comm.rank)
    run.state.time_of_last_tree_construction = run.state.time
    return run.tree


def rebuild_if_flagged(run):
    """The "Tree construction." block of gravity_tree/compute_potential (time → TreeConstruction)."""
    root = run.comm.rank == 0
    t0 = time.perf_counter()
    if run.state.tree_reconstruct_flag or run.tree is None:
        if root:
            print("Tree construction.", flush=True)
        build_tree(run)
        run.state.tree_reconstruct_flag = False
        if root:
            print("Tree construction done.", flush=True)
    run.state.cpu["TreeConstruction"] += time.perf_counter() - t0


def active_mask(run):
    """Particles that get a tree force: `Ti_endstep == Ti_Current`, without the
    SELECTIVE_NO_GRAVITY types."""
    cfg = _cfg(run)
    P = run.P
    mask = P.ti_endstep == run.state.ti_current
    sng = int(getattr(cfg, "SELECTIVE_NO_GRAVITY", 0) or 0)
    if sng:
        mask &= ((1 << P.type) & sng) == 0
    return mask


def _check_periodic(run, cfg):
    if getattr(cfg, "PERIODIC", False) and not getattr(cfg, "PMGRID", 0):
        from .endrun import EndRun  # noqa: PLC0415
        raise EndRun(1, "pygadget2: PERIODIC without PMGRID needs the Ewald correction, which is "
                        "not implemented yet.\n", collective=True)


def tree_force_once(run):
    """GADGET's `gravity_tree()`: one tree-force computation, the post-walk terms, the
    timings.txt block; returns the number of active particles."""
    cfg = _cfg(run)
    st = run.state
    P = run.P
    comm = run.comm
    root = comm.rank == 0
    if int(getattr(run.params, "ComovingIntegrationOn", 0)):
        set_softenings(run)
    rebuild_if_flagged(run)
    mask = active_mask(run)
    targets = np.flatnonzero(mask)
    ntot = int(comm.allreduce_sum(int(targets.size)))
    costtotal = 0.0
    ewaldcount = 0.0
    timetree = 0.0
    iter_count = 0
    nexport = 0
    if not getattr(cfg, "NOGRAVITY", False):
        _check_periodic(run, cfg)
        if root:
            print("Begin tree force.", flush=True)
        if ntot > 0:
            iter_count = 1
        t0 = time.perf_counter()
        hsml = run.SphP.hsml if (run.SphP is not None and run.n_gas > 0) else None
        acc, _pot, cost, _exp = forcetree.walk(
            run.tree, P, hsml, run.n_gas, targets, st.force_softening, st.err_tol_theta,
            float(run.params.ErrTolForceAcc), False, getattr(cfg, "UNEQUALSOFTENINGS", False),
            getattr(cfg, "ADAPTIVE_GRAVSOFT_FORGAS", False), periodic=getattr(cfg, "PERIODIC", False),
            boxsize=float(getattr(run.params, "BoxSize", 0.0) or 0.0), ntask=comm.size,
            domain_task=run.domain.domain_task if run.domain is not None else None,
            acc_dtype=P.grav_accel.dtype)
        timetree += time.perf_counter() - t0
        if int(np.min(cost, initial=0)) < 0:
            from .endrun import EndRun  # noqa: PLC0415
            raise EndRun(986, "", collective=False)
        costtotal = float(cost.sum())
        _finish_forces(run, cfg, targets, acc, cost)
        if int(run.params.TypeOfOpeningCriterion) == 1:
            st.err_tol_theta = 0.0
        if root:
            print("tree is done.", flush=True)
    else:
        P.grav_accel[targets] = 0
    _write_timings(run, ntot, nexport, iter_count, costtotal, ewaldcount, timetree)
    return ntot


def _finish_forces(run, cfg, targets, acc, cost):
    """Store the walk result and apply GADGET's post-walk steps in FLOAT, in its order."""
    P = run.P
    fdt = P.grav_accel.dtype
    G = float(run.units.G)
    hubble = float(run.units.Hubble)
    comoving = bool(int(getattr(run.params, "ComovingIntegrationOn", 0)))
    vacuum = not getattr(cfg, "PERIODIC", False) and not getattr(cfg, "PMGRID", 0)
    ga = acc.astype(fdt)
    P.grav_cost[targets] = cost.astype(np.float32)
    pos = P.pos[targets].astype(np.float64)
    if vacuum and comoving:
        fac = 0.5 * hubble * hubble * float(run.params.Omega0) / G
        ga = (ga.astype(np.float64) + fac * pos).astype(fdt)
    a = ga.astype(np.float64)
    if getattr(cfg, "PMGRID", 0):
        a = a + P.grav_pm[targets].astype(np.float64) / G
    P.old_acc[targets] = np.sqrt(a[:, 0] * a[:, 0] + a[:, 1] * a[:, 1] + a[:, 2] * a[:, 2]).astype(P.old_acc.dtype)
    ga = (ga.astype(np.float64) * G).astype(fdt)
    if vacuum and not comoving:
        fac = float(run.params.OmegaLambda) * hubble * hubble
        if fac != 0:
            ga = (ga.astype(np.float64) + fac * pos).astype(fdt)
    P.grav_accel[targets] = ga


def _write_timings(run, ntot, nexport, iter_count, costtotal, ewaldcount, timetree):
    """The timings.txt block of logs.md §5.1 and the cpu counters TreeWalk/Imbalance/CommSum."""
    comm = run.comm
    st = run.state
    ntask = comm.size
    times = comm.gather(timetree)
    costs = comm.gather(costtotal)
    nodes = comm.gather(run.tree.numnodes if run.tree is not None else 0)
    nparts = comm.gather(run.P.n)
    ewalds = comm.gather(ewaldcount)
    nexport = comm.reduce_sum(nexport)
    if comm.rank != 0:
        return
    st.tot_num_of_forces += ntot
    maxt = max(times)
    sumt = float(sum(times))
    plb_max = 0.0
    fac = ntask / float(st.tot_num_part if st.tot_num_part else sum(nparts))
    for n in nparts:
        plb_max = max(plb_max, n * fac)
    maxnodes = max(nodes)
    from .domain import max_part  # noqa: PLC0415
    filled = c_div(maxnodes, float(run.params.TreeAllocFactor) * max_part(run))
    text = ("Step= %d  t= %s  dt= %s \n" % (st.num_current_ti_step, c_g(st.time), c_g(st.time_step))
            + "Nf= %s  total-Nf= %s  ex-frac= %s  iter= %d\n" % (
                d09(ntot), d09(st.tot_num_of_forces), c_g(c_div(nexport, ntot)), iter_count)
            + "work-load balance: %s  max=%s avg=%s PE0=%s\n" % (
                c_g(c_div(maxt, sumt / ntask)), c_g(maxt), c_g(sumt / ntask), c_g(times[0]))
            + "particle-load balance: %s\n" % c_g(plb_max)
            + "max. nodes: %d, filled: %s\n" % (maxnodes, c_g(filled))
            + "part/sec=%s | %s  ia/part=%s (%s)\n" % (
                c_g(ntot / (sumt + 1.0e-20)), c_g(c_div(ntot, maxt * ntask)),
                c_g(c_div(float(sum(costs)), ntot)), c_g(c_div(float(sum(ewalds)), ntot)))
            + "\n")
    if run.logs is not None:
        run.logs.write("timings", text)
    st.cpu["TreeWalk"] += sumt / ntask
    st.cpu["Imbalance"] += 0.0
    st.cpu["CommSum"] += 0.0


def gravity_tree(run):
    """Tree forces for the active particles, as `compute_accelerations()` calls them:
    `gravity_tree()` and, with TypeOfOpeningCriterion 1 at Ti_Current == 0, once more with the
    relative criterion.  Adds the whole time to the cpu counter Gravity."""
    t0 = time.perf_counter()
    if not np.any(run.state.force_softening):
        set_softenings(run)
    tree_force_once(run)
    if int(run.params.TypeOfOpeningCriterion) == 1 and run.state.ti_current == 0:
        tree_force_once(run)
    run.state.cpu["Gravity"] += time.perf_counter() - t0
