"""The oct-tree (pygadget2/forcetree.py, spec §2, §3, §3.5): node count as GADGET-2 prints it,
moments, walk structure, kernels against direct summation, dynamic updates."""

import os

import numpy as np
import pytest

from gravity_config import (tree_walk, galaxy_run, make_cfg, make_run, read_param_file,
                            reference_timings_blocks)
from pygadget2 import domain, forcetree, gravtree
from pygadget2.rng import RandomTable, Ranlxd1, set_random_numbers
from pygadget2.endrun import EndRun


@pytest.fixture(scope="module")
def galaxy(shared_dir):
    run = galaxy_run(shared_dir, "galaxy_np1")
    domain.domain_decomposition(run)
    gravtree.set_softenings(run)
    gravtree.build_tree(run)
    return run


def test_node_count_matches_gadget(galaxy, shared_dir):
    blocks = reference_timings_blocks(os.path.join(shared_dir, "reference", "runs", "galaxy_np1",
                                                   "output", "timings.txt"))
    line = [l for l in blocks[0] if l.startswith("max. nodes:")][0]
    assert galaxy.tree.numnodes == int(line.split()[2].rstrip(","))


def test_mass_and_centre_of_mass(galaxy):
    tree, P = galaxy.tree, galaxy.P
    root = tree.nf[0]
    total = P.mass.astype(np.float64).sum()
    assert root[forcetree.MASS] == pytest.approx(total, rel=1e-6)
    com = (P.mass[:, None].astype(np.float64) * P.pos).sum(axis=0) / total
    assert np.allclose(root[:3], com, rtol=1e-5, atol=1e-4)
    # every particle inside its parent node's box
    t = tree.father_p - tree.npart
    half = 0.5 * tree.nf[t, forcetree.LEN].astype(np.float64)
    d = np.abs(P.pos - tree.nf[t, forcetree.C0:forcetree.C2 + 1]).max(axis=1)
    assert np.all(d <= half * (1 + 1e-6))


def test_full_walk_visits_every_particle_once(galaxy):
    tree = galaxy.tree
    npart = tree.npart
    seen = np.zeros(npart, np.int64)
    no = npart
    nodes = 0
    while no >= 0:
        if no < npart:
            seen[no] += 1
            no = tree.nextnode_p[no]
        else:
            nodes += 1
            no = tree.ni[no - npart, forcetree.NEXTNODE]
    assert np.all(seen == 1)
    assert nodes == tree.numnodes


def test_sibling_skips_the_subtree(galaxy):
    tree = galaxy.tree
    npart = tree.npart
    # the root's first child's sibling must be reachable by the full walk after its subtree
    first = tree.ni[0, forcetree.NEXTNODE]
    sib = tree.ni[first - npart, forcetree.SIBLING]
    assert tree.ni[first - npart, forcetree.FATHER] == npart
    assert sib == -1 or tree.ni[sib - npart, forcetree.FATHER] == npart


def test_bitflags_mark_top_level_nodes(galaxy):
    tree = galaxy.tree
    flags = tree.ni[:tree.numnodes, forcetree.BITFLAGS]
    top = (flags & 1) == 1
    assert top.sum() == galaxy.domain.n_topnodes
    # UNEQUALSOFTENINGS: maxsofttype of non-empty nodes is halo (1) or disk (2)
    mst = (flags >> 2) & 7
    nonempty = tree.nf[:tree.numnodes, forcetree.MASS] > 0
    assert set(np.unique(mst[nonempty])) <= {1, 2}
    assert np.all(mst[~nonempty] == 7)


def small_run(shared_dir, pos, ptype=None, tree_alloc=None, rnd_table=None, generator=None, **flags):
    params = read_param_file(os.path.join(shared_dir, "reference", "runs", "galaxy_np1", "galaxy_np1.param"))
    if tree_alloc:
        params.TreeAllocFactor = tree_alloc
    n = pos.shape[0]
    ptype = np.ones(n, np.int32) if ptype is None else ptype
    rng = np.random.default_rng(3)
    mass = rng.uniform(0.5, 1.5, n).astype(np.float32)
    opts = dict(UNEQUALSOFTENINGS=True)
    opts.update(flags)
    run = make_run(pos.astype(np.float32), np.zeros((n, 3), np.float32), np.arange(1, n + 1, dtype=np.uint32),
                   mass, ptype, params, make_cfg(**opts))
    run.rnd_table = RandomTable.of(rng.uniform(0, 1, 3000)) if rnd_table is None else rnd_table
    run.rng = generator
    domain.domain_decomposition(run)
    gravtree.set_softenings(run)
    gravtree.build_tree(run)
    return run


def direct_forces(run):
    P = run.P
    pos = P.pos.astype(np.float64)
    hs = run.state.force_softening[P.type]
    acc = np.zeros_like(pos)
    for i in range(P.n):
        dx = pos - pos[i]
        r = np.sqrt((dx * dx).sum(axis=1))
        h = np.maximum(hs[i], hs)
        u = r / h
        fac = np.where(r >= h, P.mass / np.where(r > 0, r, 1) ** 3, 0.0)
        inner = u < 0.5
        mid = (~inner) & (r < h)
        fac = np.where(inner, P.mass / h ** 3 * (10.666666666667 + u * u * (32.0 * u - 38.4)), fac)
        um = np.where(mid, u, 1.0)
        fac = np.where(mid, P.mass / h ** 3 * (21.333333333333 - 48.0 * um + 38.4 * um ** 2
                                               - 10.666666666667 * um ** 3 - 0.066666666667 / um ** 3), fac)
        acc[i] = (dx * fac[:, None]).sum(axis=0)
    return acc


def test_tiny_theta_walk_equals_direct_summation(shared_dir):
    rng = np.random.default_rng(7)
    pos = rng.normal(0, 3.0, (400, 3))
    ptype = np.where(rng.uniform(size=400) < 0.5, 1, 2).astype(np.int32)
    run = small_run(shared_dir, pos, ptype)
    targets = np.arange(run.P.n)
    acc, _pot, cost = tree_walk(run, targets, 1e-6)
    ref = direct_forces(run)
    assert np.allclose(acc, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())
    assert np.all(cost == run.P.n)  # every particle, the target itself included


def test_bh_walk_is_accurate_and_cheaper(shared_dir):
    rng = np.random.default_rng(8)
    pos = rng.normal(0, 5.0, (2000, 3))
    run = small_run(shared_dir, pos)
    targets = np.arange(run.P.n)
    acc, _p, cost = tree_walk(run, targets, 0.5)
    ref = direct_forces(run)
    err = np.linalg.norm(acc - ref, axis=1) / np.linalg.norm(ref, axis=1)
    assert np.median(err) < 5e-3 and cost.mean() < 0.5 * run.P.n


def test_identical_positions_need_random_rerouting(shared_dir):
    pos = np.zeros((12, 3))
    pos[:, 0] = np.arange(12) // 6  # two clumps of 6 identical positions
    run = small_run(shared_dir, pos, tree_alloc=300)
    assert run.tree.numnodes > 2
    assert run.P.grav_cost.max() > 1  # the re-routing increments GravCost
    with pytest.raises(EndRun) as err:
        small_run(shared_dir, pos, tree_alloc=300, NOTREERND=True)
    assert err.value.code == 1 and "maximum number" in err.value.message


def _pending_table(refills):
    """GADGET-2's table after `refills` set_random_numbers, not drawn yet."""
    holder = type("RunLike", (), {"rng": None, "rnd_table": None})()
    for _ in range(refills):
        set_random_numbers(holder)
    return holder.rng, holder.rnd_table


def test_tree_draws_the_random_table_only_when_it_reads_it(shared_dir):
    """The refills are drawn when the tree re-routes a particle (identical positions): the
    same tree and GravCost as with GADGET-2's table drawn at every refill; a tree without
    tiny nodes leaves the table undrawn."""
    pos = np.zeros((12, 3))
    pos[:, 0] = np.arange(12) // 6
    generator, pending = _pending_table(3)
    lazy = small_run(shared_dir, pos, tree_alloc=300, rnd_table=pending, generator=generator)
    assert pending.drawn  # drawn by the build (the rebuild after RandomTableNeeded)
    eager = small_run(shared_dir, pos, tree_alloc=300,
                      rnd_table=RandomTable.of(Ranlxd1(42).uniform_array(9000)[6000:]))
    assert np.array_equal(pending.values, eager.rnd_table.values)
    assert lazy.P.grav_cost.tobytes() == eager.P.grav_cost.tobytes()
    assert lazy.tree.numnodes == eager.tree.numnodes
    assert lazy.tree.nf[:lazy.tree.numnodes].tobytes() == eager.tree.nf[:eager.tree.numnodes].tobytes()
    _generator, untouched = _pending_table(3)
    small_run(shared_dir, np.random.default_rng(4).normal(size=(200, 3)), rnd_table=untouched)
    assert untouched.pending == 3 and untouched.values is None


def test_kick_drift_and_len_update(shared_dir):
    rng = np.random.default_rng(9)
    run = small_run(shared_dir, rng.normal(0, 2.0, (300, 3)))
    tree, P = run.tree, run.P
    root_mass = float(tree.nf[0, forcetree.MASS])
    vs0 = tree.vs[0].astype(np.float64).copy()
    dv = np.array([[1.0, -2.0, 0.5]])
    forcetree.kick_nodes(tree, [5], dv, P.mass)
    assert np.allclose(tree.vs[0] - vs0, dv[0] * P.mass[5] / root_mass, rtol=1e-5)
    parent = tree.father_p[5] - tree.npart
    assert tree.vs[parent, 0] != 0
    s0 = tree.nf[:tree.numnodes, :3].astype(np.float64).copy()
    forcetree.drift_nodes(tree, 0.1)
    assert np.allclose(tree.nf[:tree.numnodes, :3] - s0, 0.1 * tree.vs[:tree.numnodes], atol=1e-6)
    len0 = tree.nf[parent, forcetree.LEN]
    P.pos[5] += np.float32(5.0)  # far out of its node
    forcetree.update_len(tree, P.pos)
    assert tree.nf[parent, forcetree.LEN] > len0
    dist = np.abs(P.pos[5] - tree.nf[parent, forcetree.C0:forcetree.C2 + 1]).max()
    assert tree.nf[parent, forcetree.LEN] == pytest.approx(2 * dist)
    grand = tree.ni[parent, forcetree.FATHER] - tree.npart
    assert tree.nf[grand, forcetree.LEN] >= tree.nf[parent, forcetree.LEN]


def test_allocation_message_matches_gadget(shared_dir):
    with open(os.path.join(shared_dir, "reference", "runs", "galaxy_np1", "stdout.txt")) as f:
        text = f.read()
    msg = forcetree.allocation_message(int(1.5 * 60000), 0.8)
    assert msg in text


def plain_walk(tree, P, fsoft, i, theta, errtol, want_pot, mode=0):
    """The straightforward walk (GADGET's force_treeevaluate with UNEQUALSOFTENINGS, one
    target, plain Python on the FLOAT tree arrays): the reference the compiled walk must match
    bit for bit.  `mode` 1 walks particle i as an imported target: top-level nodes without
    local particles are skipped, accepted top-level nodes give no interaction (the home rank
    counted them)."""
    npart = tree.npart
    px, py, pz = (float(v) for v in P.pos[i])
    aold = errtol * float(P.old_acc[i])
    ax = ay = az = pot = 0.0
    nint = 0
    no = npart
    while no >= 0:
        if no < npart:
            dx = float(P.pos[no, 0]) - px
            dy = float(P.pos[no, 1]) - py
            dz = float(P.pos[no, 2]) - pz
            mass = float(P.mass[no])
            r2 = dx * dx + dy * dy + dz * dz
            h = max(fsoft[P.type[i]], fsoft[P.type[no]])
            no = int(tree.nextnode_p[no])
        else:
            t = no - npart
            nf, ni = tree.nf[t], tree.ni[t]
            if mode == 1 and (int(ni[forcetree.BITFLAGS]) & 3) == 1:
                no = int(ni[forcetree.SIBLING])
                continue
            dx = float(nf[forcetree.S0]) - px
            dy = float(nf[forcetree.S1]) - py
            dz = float(nf[forcetree.S2]) - pz
            mass = float(nf[forcetree.MASS])
            r2 = dx * dx + dy * dy + dz * dz
            ln = nf[forcetree.LEN]  # FLOAT
            if theta:
                if float(ln * ln) > r2 * theta * theta:
                    no = int(ni[forcetree.NEXTNODE])
                    continue
            else:
                if mass * float(ln) * float(ln) > r2 * r2 * aold:
                    no = int(ni[forcetree.NEXTNODE])
                    continue
                lim = 0.60 * float(ln)
                if all(abs(float(nf[forcetree.C0 + k]) - (px, py, pz)[k]) < lim for k in range(3)):
                    no = int(ni[forcetree.NEXTNODE])
                    continue
            bf = int(ni[forcetree.BITFLAGS])
            h = fsoft[P.type[i]]
            mst = (bf >> 2) & 7
            if mst == 7:  # empty node
                assert mass == 0
                no = int(ni[forcetree.NEXTNODE])
                continue
            if h < fsoft[mst]:
                h = fsoft[mst]
                if r2 < h * h and (bf >> 5) & 1:
                    no = int(ni[forcetree.NEXTNODE])
                    continue
            no = int(ni[forcetree.SIBLING])
            if mode == 1 and int(ni[forcetree.BITFLAGS]) & 1:
                continue
        r = np.sqrt(r2)
        if want_pot:
            if r >= h:
                pot -= mass / r
            else:
                h_inv = 1.0 / h
                u = r * h_inv
                if u < 0.5:
                    wp = -2.8 + u * u * (5.333333333333 + u * u * (6.4 * u - 9.6))
                else:
                    wp = (-3.2 + 0.066666666667 / u
                          + u * u * (10.666666666667 + u * (-16.0 + u * (9.6 - 2.133333333333 * u))))
                pot += mass * h_inv * wp
        else:
            if r >= h:
                fac = mass / (r2 * r)
            else:
                h_inv = 1.0 / h
                h3_inv = h_inv * h_inv * h_inv
                u = r * h_inv
                if u < 0.5:
                    fac = mass * h3_inv * (10.666666666667 + u * u * (32.0 * u - 38.4))
                else:
                    fac = mass * h3_inv * (21.333333333333 - 48.0 * u + 38.4 * u * u
                                           - 10.666666666667 * u * u * u
                                           - 0.066666666667 / (u * u * u))
            ax += dx * fac
            ay += dy * fac
            az += dz * fac
        nint += 1
    return np.array([ax, ay, az]), pot, nint


@pytest.fixture(scope="module")
def mixed_run(shared_dir):
    rng = np.random.default_rng(11)
    pos = rng.normal(0, 4.0, (3000, 3))
    ptype = np.where(rng.uniform(size=3000) < 0.5, 1, 2).astype(np.int32)
    run = small_run(shared_dir, pos, ptype)
    run.P.old_acc[:] = rng.uniform(0.5, 2.0, run.P.n).astype(np.float32)
    return run


@pytest.mark.parametrize("theta,want_pot", [(0.5, False), (0.0, False), (0.5, True), (0.0, True)])
def test_compiled_walk_equals_plain_walk_bit_for_bit(mixed_run, theta, want_pot):
    run = mixed_run
    fsoft = run.state.force_softening
    targets = np.arange(0, run.P.n, 97)
    acc, pot, cost = tree_walk(run, targets, theta, want_pot)
    for q, i in enumerate(targets):
        a_ref, p_ref, n_ref = plain_walk(run.tree, run.P, fsoft, int(i), theta, 0.005, want_pot)
        assert cost[q] == n_ref
        if want_pot:
            assert pot[q].tobytes() == np.float64(p_ref).tobytes()
        else:
            assert acc[q].tobytes() == a_ref.tobytes()


def test_walk_independent_of_thread_count_and_restores_chunk_size(mixed_run):
    import numba

    run = mixed_run
    targets = np.arange(run.P.n)
    before = numba.get_parallel_chunksize()
    saved = numba.get_num_threads()
    results = []
    try:
        for threads in sorted({1, min(2, numba.config.NUMBA_NUM_THREADS)}):
            numba.set_num_threads(threads)
            acc, _p, cost = tree_walk(run, targets, 0.0)
            results.append((acc.tobytes(), cost.tobytes()))
    finally:
        numba.set_num_threads(saved)
    assert all(r == results[0] for r in results)
    assert numba.get_parallel_chunksize() == before


def test_walk_reads_the_tree_and_particles_in_place(mixed_run):
    tree, P = mixed_run.tree, mixed_run.P
    view = forcetree.walk_tree(tree, P, mixed_run.state.force_softening)
    # no per-walk copy: the walk's arrays are the tree's node buffer and the particle arrays
    assert view.nb is tree.nb and view.nbi is tree.nbi and view.nextnode_p is tree.nextnode_p
    assert view.pos is P.pos and view.mass is P.mass
    assert np.shares_memory(view.ptype, P.type)
    n = tree.numnodes
    nf = tree.nf[:n]
    assert np.array_equal(tree.nbi[:n, forcetree.NB_BITFLAGS], tree.ni[:n, forcetree.BITFLAGS])
    assert np.array_equal(tree.nbi[:n, forcetree.NB_SIBLING], tree.ni[:n, forcetree.SIBLING])
    assert np.array_equal(tree.nbi[:n, forcetree.NB_NEXTNODE], tree.ni[:n, forcetree.NEXTNODE])
    # the opening tests' products as GADGET-2 forms them: len² in FLOAT, m·len² in double
    ln = nf[:, forcetree.LEN]
    assert np.array_equal([forcetree._open_bh(tree.nb, t) for t in range(50)], (ln * ln)[:50])
    m = nf[:, forcetree.MASS].astype(np.float64)
    assert np.array_equal([forcetree._open_rel(tree.nb, t) for t in range(50)],
                          (m * ln.astype(np.float64) * ln.astype(np.float64))[:50])
    assert tree.nb.dtype == P.pos.dtype and tree.nb.ctypes.data % 64 == 0
    assert not forcetree.has_pseudo_particles(tree)


def test_walk_kernels_are_cacheable_per_option_set():
    # numba keys a cached closure by its cell contents: only plain flags may be captured (a
    # captured dispatcher pickles differently in every process, so the walk would be compiled
    # again at each start and the cache would grow without end)
    k1 = forcetree.walk_kernel(True, False, False, False, True, 0, False)
    k2 = forcetree.walk_kernel(True, False, False, True, True, 0, True)
    assert k1 is forcetree.walk_kernel(True, False, False, False, True, 0, False) and k1 is not k2
    for kernel in (k1, k2):
        cells = [c.cell_contents for c in kernel.py_func.__closure__]
        assert all(type(c) in (bool, int) for c in cells), cells
        assert type(kernel._cache).__name__ == "FunctionCache"  # cache=True in effect


def test_pseudo_particle_variant_gives_the_same_forces(mixed_run, monkeypatch):
    run = mixed_run
    targets = np.arange(0, run.P.n, 5)
    acc, _p, cost = tree_walk(run, targets, 0.0)
    monkeypatch.setattr(forcetree, "has_pseudo_particles", lambda tree: True)
    acc2, _p, cost2 = tree_walk(run, targets, 0.0)
    assert acc.tobytes() == acc2.tobytes() and cost.tobytes() == cost2.tobytes()


def test_other_option_sets_compile_and_run(mixed_run):
    # ADAPTIVE_GRAVSOFT_FORGAS and PERIODIC are compiled on first use
    run = mixed_run
    targets = np.arange(0, run.P.n, 50)
    base, _p, cost0 = tree_walk(run, targets, 0.0)
    for kwargs in (dict(adaptive=True), dict(periodic=True, boxsize=1.0e6)):
        acc, _p, cost = tree_walk(run, targets, 0.0, **kwargs)
        assert np.all(np.isfinite(acc)) and np.all(cost > 0), kwargs
        if "periodic" in kwargs:  # a box far larger than the particles: no image is nearer
            assert acc.tobytes() == base.tobytes() and cost.tobytes() == cost0.tobytes()


def _kernel_walk(run, targets_bundle, flags, params, vector):
    """One walk of `run.tree` by the kernel compiled with (`vector`) or without its SIMD loops."""
    kernel = forcetree._make_walk_kernel(*flags, vector=vector)
    m = targets_bundle.pos.shape[0]
    res = forcetree.WalkResults(np.zeros((m, 3)), np.zeros(m), np.zeros(m, np.int32),
                                np.zeros((m, 1), np.uint8), np.zeros(m, np.int64))
    kernel(targets_bundle, forcetree.walk_tree(run.tree, run.P, run.state.force_softening), params, res)
    return res


def _shortrange_params(theta, boxsize, asmth_by_type):
    """WalkParams of a TreePM walk with the split scale `asmth_by_type[t]` (and Rcut = 4.5
    of it) for targets of type t."""
    asmth = np.asarray(asmth_by_type, np.float64)
    force, potential = forcetree.shortrange_tables()
    return forcetree.WalkParams(0.005, theta, boxsize, rcut=4.5 * asmth, rcut2=(4.5 * asmth) ** 2,
                                asmthfac=0.5 / asmth * (forcetree.NTAB / 3.0), shortrange_force=force,
                                shortrange_pot=potential)


@pytest.mark.parametrize("unequal,theta,mode,boxsize,shortrange",
                         [(False, 0.0, 0, 9.0, False), (True, 0.5, 1, 0.0, False),
                          (False, 0.0, 0, 9.0, True), (True, 0.5, 1, 0.0, True), (True, 0.0, 0, 0.0, True)])
def test_vector_walk_equals_the_walk_one_lane_at_a_time(mixed_run, unequal, theta, mode, boxsize, shortrange):
    """The SIMD form of the walk (all lanes of a packet's span computed, the unused discarded)
    gives every target the bits and the interaction count of the lane-by-lane walk: with and
    without UNEQUALSOFTENINGS, both opening criteria, local and imported targets, a periodic box
    small enough that nearest images matter, full packets and scattered targets; and the
    short-range walk of TreePM, with a cut-off (per target type) that skips nodes and drops
    terms beyond the table."""
    run = mixed_run
    P = run.P
    flags = forcetree.WalkFlags(unequal=unequal, adaptive=False, periodic=boxsize > 0, want_pot=False,
                                relative=theta == 0.0, mode=mode, pseudo=False, shortrange=shortrange)
    params = forcetree.WalkParams(0.005, theta, boxsize)
    if shortrange:
        params = _shortrange_params(theta, boxsize, [1.0, 0.6, 1.1, 1.0, 1.0, 1.0])
    for targets in (np.arange(P.n), np.arange(3, P.n, 41)):
        bundle = forcetree.WalkTargets(P.pos[targets], P.type[targets].astype(np.int32),
                                       np.zeros(targets.size), P.old_acc[targets])
        vec = _kernel_walk(run, bundle, flags, params, vector=True)
        lanes = _kernel_walk(run, bundle, flags, params, vector=False)
        assert vec.acc.tobytes() == lanes.acc.tobytes()
        assert np.array_equal(vec.cost, lanes.cost) and lanes.cost.min() > 0
    if boxsize:  # the box really folds some separations
        direct = _kernel_walk(run, bundle, flags._replace(periodic=False), params, vector=True)
        assert not np.array_equal(direct.acc, vec.acc)
    if shortrange:  # the cut-off really drops interactions
        full = _kernel_walk(run, bundle, flags._replace(shortrange=False),
                            forcetree.WalkParams(0.005, theta, boxsize), vector=True)
        assert np.all(full.cost >= vec.cost) and np.any(full.cost > 2 * vec.cost)


def test_vector_walk_is_refused_where_it_has_no_form():
    with pytest.raises(ValueError, match="vector walk"):
        forcetree._make_walk_kernel(True, False, False, True, True, 0, vector=True)


@pytest.mark.parametrize("theta,want_pot", [(0.5, False), (0.0, False), (0.0, True)])
def test_export_mode_walk_matches_the_plain_imported_walk_bit_for_bit(mixed_run, theta, want_pot):
    """Imported targets (mode 1, as another rank would send them) walk the tree as GADGET-2's
    force_treeevaluate(target, 1) does, bit for bit."""
    run = mixed_run
    P = run.P
    fsoft = run.state.force_softening
    targets = np.arange(0, P.n, 97)
    imported = forcetree.WalkTargets(P.pos[targets].copy(), P.type[targets].astype(np.int32),
                                     np.zeros(targets.size), P.old_acc[targets].copy())
    acc, pot, cost = tree_walk(run, targets, theta, want_pot, mode=1, imported=imported)
    skipped = 0
    for q, i in enumerate(targets):
        a_ref, p_ref, n_ref = plain_walk(run.tree, P, fsoft, int(i), theta, 0.005, want_pot, mode=1)
        assert cost[q] == n_ref
        assert (pot[q].tobytes() == np.float64(p_ref).tobytes()) if want_pot else (acc[q].tobytes() == a_ref.tobytes())
        skipped += plain_walk(run.tree, P, fsoft, int(i), theta, 0.005, want_pot)[2] - n_ref
    assert skipped > 0  # some top-level nodes were accepted: the modes really differ here


def test_export_mode_walk_equals_the_local_walk_when_no_top_node_is_accepted(mixed_run):
    """With every node opened, the imported walk of a particle is its local walk, bit for bit."""
    run = mixed_run
    P = run.P
    targets = np.arange(0, P.n, 7)
    acc, _pot, cost = tree_walk(run, targets, 1e-6)
    imported = forcetree.WalkTargets(P.pos[targets].copy(), P.type[targets].astype(np.int32),
                                     np.zeros(targets.size), P.old_acc[targets].copy())
    acc1, _pot1, cost1 = tree_walk(run, targets, 1e-6, mode=1, imported=imported)
    assert acc1.tobytes() == acc.tobytes() and cost1.tobytes() == cost.tobytes()


def test_too_few_tree_nodes_are_grown_to_the_same_tree(shared_dir, capsys):
    """TreeAllocFactor far too small: GADGET-2 stops (`maximum number of tree-nodes reached`);
    pygadget2 raises MaxNodes, says so, and builds the same tree (same forces and GravCost)."""
    rng = np.random.default_rng(12)
    pos = rng.normal(0, 3.0, (1500, 3))
    roomy = small_run(shared_dir, pos, tree_alloc=0.8)
    tight = small_run(shared_dir, pos, tree_alloc=0.02)
    assert "MaxNodes raised to" in capsys.readouterr().out
    assert tight.alloc.max_nodes > int(0.02 * tight.alloc.max_part)
    assert tight.tree.numnodes == roomy.tree.numnodes
    targets = np.arange(tight.P.n)
    a1, _p1, c1 = tree_walk(tight, targets, 0.0)
    a0, _p0, c0 = tree_walk(roomy, targets, 0.0)
    assert a1.tobytes() == a0.tobytes() and c1.tobytes() == c0.tobytes()
    assert tight.P.grav_cost.tobytes() == roomy.P.grav_cost.tobytes()
