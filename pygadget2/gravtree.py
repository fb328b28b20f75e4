"""Tree gravity driver: GADGET-2's `gravtree.c` (`gravity_tree`, `set_softenings`) and the
opening-criterion repeat of `accel.c` (spec: algorithms.md §2, §3.3, options.md NOGRAVITY /
SELECTIVE_NO_GRAVITY, logs.md §5.1 and §7.2 item 6).

`gravity_tree(run)` does what `compute_accelerations()` does around GADGET's `gravity_tree()`:
one tree-force computation for the active particles and, with TypeOfOpeningCriterion 1 at
`Ti_Current == 0`, the immediate second computation with the relative criterion (two
"Begin tree force." lines, two timings blocks).  The cpu counter `Gravity` is accumulated here
(both calls together), so the caller must not add it again; TreeConstruction, TreeWalk,
CommSum and Imbalance are accumulated per call as GADGET does.

At several ranks every rank walks its active particles through its own tree (local particles,
the top-level nodes with the other ranks' moments as pseudo-particles); a particle whose walk
reached another rank's pseudo-particle is exported there (:func:`pygadget2.comm.export_rounds`,
bunches limited by the communication buffer as in GADGET-2), walked there in mode 1, and the
FLOAT partial results are added in GADGET-2's order.  The potential (`potential.py`) uses the
same path.

ErrTolTheta lives in `run.state.err_tol_theta` (GADGET's `All.ErrTolTheta`) and is zeroed after
the first call with TypeOfOpeningCriterion 1; `init` sets it from the parameter file.
"""

import math
import time

import numba
import numpy as np

from . import forcetree, rng
from .comm import export_rounds
from .endrun import EndRun
from .logs import c_div, c_g, d09

SOFTENING_TAGS = ("Gas", "Halo", "Disk", "Bulge", "Stars", "Bndry")


def set_softenings(run):
    """GADGET's `set_softenings()`: SofteningTable (comoving: capped at MaxPhys/a, strict `>`),
    ForceSoftening = 2.8·SofteningTable, MinGasHsml."""
    p = run.params
    st = run.state
    table = np.zeros(6)
    comoving = bool(p.ComovingIntegrationOn)
    for t, name in enumerate(SOFTENING_TAGS):
        eps = float(getattr(p, "Softening" + name))
        if comoving:
            maxphys = float(getattr(p, "Softening" + name + "MaxPhys"))
            table[t] = maxphys / st.time if eps * st.time > maxphys else eps
        else:
            table[t] = eps
    st.softening_table = table
    st.force_softening = 2.8 * table
    st.min_gas_hsml = float(p.MinGasHsmlFractional) * st.force_softening[0]


def gas_hsml(run):
    """The smoothing lengths of the local gas (None without gas)."""
    return run.SphP.hsml if (run.SphP is not None and run.n_gas > 0) else None


def build_tree(run):
    """`force_treebuild(NumPart)` for the Run: a new `run.tree` on `run.domain`."""
    cfg = run.cfg
    st = run.state
    run.tree = None  # free the old tree first: GADGET-2 reuses its node storage, so should the peak memory
    tree = build_growing(run, run.P, gas_hsml(run))
    forcetree.update_pseudoparticles(tree, run.comm, st.force_softening, cfg.UNEQUALSOFTENINGS,
                                     cfg.ADAPTIVE_GRAVSOFT_FORGAS)
    forcetree.flag_local(tree)
    run.tree = tree
    st.time_of_last_tree_construction = st.time
    return tree


MAX_NODES_PER_ITEM = 20  # beyond this many nodes per particle the tree cannot be a real one


def build_growing(run, particles, hsml):
    """`force_treebuild_single` of `particles` (all local ones, or the gas alone for
    ngb_treebuild) with MaxNodes raised (by half, on this rank) where GADGET-2
    stops with `maximum number of tree-nodes reached`: the same tree, GravCost restored to its
    value before the failed attempt.  A tree that needs more than MAX_NODES_PER_ITEM nodes per
    particle is not growing for lack of room but for particles at identical positions
    (NOTREERND): that keeps GADGET-2's error."""
    cfg = run.cfg
    st = run.state
    grav_cost = particles.grav_cost.copy()
    limit = MAX_NODES_PER_ITEM * (particles.n + run.domain.n_topnodes) + 1000
    rnd_table = rng.table_if_drawn(run)
    while True:
        try:
            return forcetree.force_treebuild(
                particles, hsml, run.n_gas, run.domain, st.force_softening, rnd_table,
                run.alloc.max_nodes, cfg.UNEQUALSOFTENINGS, cfg.ADAPTIVE_GRAVSOFT_FORGAS, cfg.NOTREERND,
                rank=run.comm.rank)
        except forcetree.RandomTableNeeded:
            rnd_table = rng.random_table(run)
        except forcetree.TreeFull:
            if run.alloc.max_nodes >= limit:
                raise
            particles.grav_cost[:] = grav_cost
            old = run.alloc.max_nodes
            run.alloc.max_nodes = min(limit, int(old * 1.5) + 100)
            print("pygadget2: task %d: maximum number %d of tree-nodes reached (TreeAllocFactor %g); "
                  "MaxNodes raised to %d (GADGET-2 stops here)" % (run.comm.rank, old,
                                                                  float(run.params.TreeAllocFactor),
                                                                  run.alloc.max_nodes), flush=True)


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
    P = run.P
    mask = P.ti_endstep == run.state.ti_current
    sng = int(run.cfg.SELECTIVE_NO_GRAVITY)
    if sng:
        mask &= ((1 << P.type) & sng) == 0
    return mask


def walk_params(run, theta) -> forcetree.WalkParams:
    """The WalkParams of a gravity walk of the Run: accuracy, opening angle, box, and the
    short-range split (PMGRID) or the Ewald tables (PERIODIC without PMGRID)."""
    cfg = run.cfg
    extra = {}
    if cfg.PMGRID:
        from .longrange import shortrange_walk_fields

        extra = shortrange_walk_fields(run)
    elif cfg.PERIODIC:
        extra = dict(ewald_table=run.ewald.table, fac_intp=float(run.ewald.fac_intp))
    return forcetree.WalkParams(float(run.params.ErrTolForceAcc), float(theta), float(run.params.BoxSize),
                                **extra)


# --------------------------------------------------------------------------------------------
# one walk of the local targets, with the export to the other ranks
# --------------------------------------------------------------------------------------------

def export_dtype(fdt):
    """GADGET's `struct gravdata_in` as sent: position, type, gas softening, OldAcc."""
    return np.dtype([("pos", fdt, (3,)), ("type", np.int32), ("soft", np.float64), ("old_acc", fdt)])


def result_dtype(fdt):
    """The result of an imported target: acceleration (or potential) and interactions."""
    return np.dtype([("acc", fdt, (3,)), ("pot", fdt), ("ninteractions", np.int64)])


class GravityWalk:
    """Timers and counts of one gravity walk over all ranks (gravity_tree's diagnostics)."""

    def __init__(self):
        self.timetree = 0.0
        self.timecomm = 0.0
        self.timeimbalance = 0.0
        self.costtotal = 0.0
        self.ewaldtotal = 0.0  # interactions of the Ewald-correction walks (timings "(...)")
        self.nexport = 0
        self.iterations = 0


def walk_with_exports(run, targets, want_pot, stats: GravityWalk):
    """The tree walk of the local particles `targets` on every rank, with GADGET-2's export of
    targets to the ranks whose pseudo-particles their walk reached.  Returns (acc FLOAT (m,3)
    or potential FLOAT (m,), interactions (m,) FLOAT as GravCost sums them)."""
    cfg = run.cfg
    st = run.state
    P = run.P
    comm = run.comm
    fdt = P.pos.dtype
    hsml = gas_hsml(run)
    theta = st.err_tol_theta
    flags = forcetree.walk_flags(cfg, run.tree, want_pot, theta, 0)
    view = forcetree.walk_tree(run.tree, P, st.force_softening, hsml, run.n_gas, run.domain.domain_task)
    params = walk_params(run, theta)
    t0 = time.perf_counter()
    local = forcetree.walk(view, forcetree.local_targets(P, targets, hsml, run.n_gas, cfg.ADAPTIVE_GRAVSOFT_FORGAS),
                           params, flags, comm.size, fdt)
    stats.timetree += time.perf_counter() - t0
    _check_cost(local.cost, flags)
    values = local.pot.astype(fdt) if want_pot else local.acc
    stats.costtotal += float(local.cost.sum())
    stats.ewaldtotal += float(local.ewald_cost.sum())
    cost = np.add(local.cost, local.ewald_cost, out=local.cost).astype(np.float32)  # GravCost = tree + Ewald
    export_flags = local.export_flags
    local = None  # the int64 counts go before the exports
    if comm.size > 1:
        t0 = time.perf_counter()
        comm.barrier()
        stats.timeimbalance += time.perf_counter() - t0
    remote_type = np.int32(P.type[0]) if P.n else np.int32(0)

    def make_payload(k):
        out = np.zeros(k.shape[0], export_dtype(fdt))
        idx = targets[k]
        out["pos"] = P.pos[idx]
        out["type"] = P.type[idx]
        out["old_acc"] = P.old_acc[idx]
        if cfg.ADAPTIVE_GRAVSOFT_FORGAS and hsml is not None:
            gas = idx < run.n_gas
            out["soft"][gas] = hsml[idx[gas]]
        return out

    def evaluate_imported(records):
        t1 = time.perf_counter()
        ttype = records["type"] if cfg.UNEQUALSOFTENINGS else np.full(records.shape[0], remote_type, np.int32)
        imported = forcetree.WalkTargets(np.ascontiguousarray(records["pos"]), np.ascontiguousarray(ttype),
                                         np.ascontiguousarray(records["soft"]),
                                         np.ascontiguousarray(records["old_acc"]))
        n = records.shape[0]
        records = ttype = None  # the received records go before the walk's results are made
        res = forcetree.walk(view, imported, params, flags._replace(mode=1), comm.size, fdt)
        imported = None
        _check_cost(res.cost, flags)
        out = np.zeros(n, result_dtype(fdt))
        out["acc"] = res.acc
        out["pot"] = res.pot
        out["ninteractions"] = res.cost + res.ewald_cost
        stats.costtotal += float(res.cost.sum())
        stats.ewaldtotal += float(res.ewald_cost.sum())
        stats.timetree += time.perf_counter() - t1
        return out

    def add_result(k, res):
        if want_pot:
            values[k] = values[k] + res["pot"]
        else:
            values[k] = values[k] + res["acc"]
        cost[k] = cost[k] + res["ninteractions"].astype(np.float32)

    t0 = time.perf_counter()
    tree_before = stats.timetree
    rounds, nexport = export_rounds(comm, export_flags, run.bunch_sizes.force, make_payload,
                                    evaluate_imported, add_result)
    stats.timecomm += (time.perf_counter() - t0) - (stats.timetree - tree_before)
    stats.iterations = rounds
    stats.nexport += nexport
    return values, cost


def _check_cost(cost, flags):
    """A massive node without softening type (cost -1): GADGET-2's endrun of the walk that met
    it (986 force, 987 short-range force, 988 potential, 989 short-range potential)."""
    if cost.size and int(cost.min()) < 0:
        raise EndRun(986 + bool(flags.shortrange) + 2 * bool(flags.want_pot), "", collective=False)


# --------------------------------------------------------------------------------------------
# gravity_tree()
# --------------------------------------------------------------------------------------------

def tree_force_once(run):
    """GADGET's `gravity_tree()`: one tree-force computation, the post-walk terms, the
    timings.txt block; returns the number of active particles."""
    cfg = run.cfg
    st = run.state
    P = run.P
    comm = run.comm
    root = comm.rank == 0
    if run.params.ComovingIntegrationOn:
        set_softenings(run)
    rebuild_if_flagged(run)
    targets = np.flatnonzero(active_mask(run))
    if P.n < 2 ** 31:
        targets = targets.astype(np.int32)  # indices only (half the bytes held through the walk)
    ntot = int(comm.allreduce_sum(int(targets.size)))
    stats = GravityWalk()
    if not cfg.NOGRAVITY:
        if root:
            print("Begin tree force.", flush=True)
        acc, cost = walk_with_exports(run, targets, False, stats)
        P.grav_cost[targets] = cost
        _finish_forces(run, targets, acc)
        if int(run.params.TypeOfOpeningCriterion) == 1:
            st.err_tol_theta = 0.0
        if root:
            print("tree is done.", flush=True)
    else:
        P.grav_accel[targets] = 0
    _write_timings(run, ntot, stats)
    return ntot


def _finish_forces(run, targets, acc):
    """Store the walk result `acc` (FLOAT) of the particles `targets` and apply GADGET's
    post-walk steps in its order and precision (one compiled pass, no temporaries)."""
    cfg = run.cfg
    P = run.P
    p = run.params
    G = float(run.units.G)
    hubble = float(run.units.Hubble)
    comoving = bool(p.ComovingIntegrationOn)
    vacuum = not cfg.PERIODIC and not cfg.PMGRID
    fac_comoving = 0.5 * hubble * hubble * float(p.Omega0) / G
    fac_lambda = float(p.OmegaLambda) * hubble * hubble
    finish_forces_kernel(np.asarray(targets), acc, P.pos, P.grav_pm, P.grav_accel, P.old_acc, G,
                         vacuum and comoving, fac_comoving, vacuum and not comoving, fac_lambda,
                         bool(cfg.PMGRID))


@numba.njit(cache=True)
def finish_forces_kernel(targets, acc, pos, grav_pm, grav_accel, old_acc, G, comoving_term, fac_comoving,
                         lambda_term, fac_lambda, use_pm):
    """For each target i = targets[k], gravtree.c's loops after the walk, elementwise:
    GravAccel = acc[k] (+ fac_comoving·Pos if `comoving_term`: comoving vacuum boundaries);
    OldAcc = |GravAccel (+ GravPM/G)| in double; GravAccel *= G; (+ fac_lambda·Pos if
    `lambda_term`: vacuum energy in physical coordinates, added even when it is zero, as C
    does).  Every FLOAT result is stored (rounded) before its next use, as C does."""
    for k in range(targets.shape[0]):
        i = targets[k]
        for d in range(3):
            grav_accel[i, d] = acc[k, d]
            if comoving_term:
                grav_accel[i, d] = np.float64(grav_accel[i, d]) + fac_comoving * np.float64(pos[i, d])
        ax = np.float64(grav_accel[i, 0])
        ay = np.float64(grav_accel[i, 1])
        az = np.float64(grav_accel[i, 2])
        if use_pm:
            ax = ax + np.float64(grav_pm[i, 0]) / G
            ay = ay + np.float64(grav_pm[i, 1]) / G
            az = az + np.float64(grav_pm[i, 2]) / G
        old_acc[i] = math.sqrt(ax * ax + ay * ay + az * az)
        for d in range(3):
            grav_accel[i, d] = np.float64(grav_accel[i, d]) * G
            if lambda_term:
                grav_accel[i, d] = np.float64(grav_accel[i, d]) + fac_lambda * np.float64(pos[i, d])


def _write_timings(run, ntot, stats: GravityWalk):
    """The timings.txt block of logs.md §5.1 and the cpu counters TreeWalk/Imbalance/CommSum."""
    comm = run.comm
    st = run.state
    ntask = comm.size
    mine = (stats.timetree, stats.timecomm, stats.costtotal, stats.ewaldtotal,
            run.tree.numnodes if run.tree is not None else 0, run.P.n, stats.nexport, stats.timeimbalance)
    gathered = comm.gather(mine)  # GADGET-2's six gathers and two reductions, in one message
    if comm.rank != 0:
        return
    times, comms, costs, ewalds, nodes, nparts, nexports, imbalances = zip(*gathered)
    nexport = sum(nexports)
    imbalance = _sequential(imbalances)
    st.tot_num_of_forces += ntot
    maxt = max(times)
    sumt = _sequential(times)
    fac = ntask / float(st.tot_num_part)
    plb_max = max(n * fac for n in nparts)
    maxnodes = max(nodes)
    filled = c_div(maxnodes, float(run.params.TreeAllocFactor) * run.alloc.max_part)
    text = ("Step= %d  t= %s  dt= %s \n" % (st.num_current_ti_step, c_g(st.time), c_g(st.time_step))
            + "Nf= %s  total-Nf= %s  ex-frac= %s  iter= %d\n" % (
                d09(ntot), d09(st.tot_num_of_forces), c_g(c_div(nexport, ntot)), stats.iterations)
            + "work-load balance: %s  max=%s avg=%s PE0=%s\n" % (
                c_g(c_div(maxt, sumt / ntask)), c_g(maxt), c_g(sumt / ntask), c_g(times[0]))
            + "particle-load balance: %s\n" % c_g(plb_max)
            + "max. nodes: %d, filled: %s\n" % (maxnodes, c_g(filled))
            + "part/sec=%s | %s  ia/part=%s (%s)\n" % (
                c_g(ntot / (sumt + 1.0e-20)), c_g(c_div(ntot, maxt * ntask)),
                c_g(c_div(_sequential(costs), ntot)), c_g(c_div(_sequential(ewalds), ntot)))
            + "\n")
    if run.logs is not None:
        run.logs.write("timings", text)
    st.cpu["TreeWalk"] += sumt / ntask
    st.cpu["Imbalance"] += imbalance / ntask
    st.cpu["CommSum"] += _sequential(comms) / ntask


def _sequential(values) -> float:
    total = 0.0
    for v in values:
        total += float(v)
    return total


def gravity_tree(run):
    """Tree forces for the active particles, as `compute_accelerations()` calls them:
    `gravity_tree()` and, with TypeOfOpeningCriterion 1 at Ti_Current == 0, once more with the
    relative criterion.  Adds the whole time to the cpu counter Gravity."""
    t0 = time.perf_counter()
    tree_force_once(run)
    if int(run.params.TypeOfOpeningCriterion) == 1 and run.state.ti_current == 0:
        tree_force_once(run)
    run.state.cpu["Gravity"] += time.perf_counter() - t0
