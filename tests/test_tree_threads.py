"""The tree built on several threads (pygadget2/forcetree.py `force_treebuild` with `nthreads`,
issue #13 item 4) is the one-thread tree, slot for slot: node buffer, velocities, hmax,
maxsoft, the particles' Nextnode and Father, the node count and GravCost are byte-identical,
on the galaxy file, with other ranks' leaves as pseudo-particles, with the tiny-node re-routing
and when the tree is full."""

import dataclasses
import os
import types

import numpy as np
import pytest

from gravity_config import galaxy_run, make_cfg, make_run, read_param_file
from pygadget2 import domain, forcetree, gravtree, peano
from pygadget2.rng import RandomTable


@pytest.fixture(autouse=True)
def threads_for_small_runs(monkeypatch):
    monkeypatch.setattr(forcetree, "MIN_PARTICLES_PER_THREAD", 1)


def cuts_of(run, dom, nthreads):
    leaf_of, descents = peano.leaves_of_positions(
        run.P.pos, np.asarray(dom.corner, np.float64), float(dom.fac), dom.top_daughter,
        dom.top_size, dom.top_startkey, dom.top_leaf)
    return forcetree.thread_cuts(leaf_of, descents, nthreads)


def build(run, nthreads, dom=None, max_nodes=None, adaptive=False):
    """(tree, GravCost after the build) on `nthreads` threads; GravCost restored afterwards."""
    before = run.P.grav_cost.copy()
    try:
        tree = forcetree.force_treebuild(
            run.P, None, 0, dom or run.domain, run.state.force_softening, run.rnd_table.values,
            max_nodes or run.alloc.max_nodes, True, adaptive, False, nthreads=nthreads)
        return tree, run.P.grav_cost.copy()
    finally:
        run.P.grav_cost[:] = before


def assert_same_tree(one, many):
    (a, cost_a), (b, cost_b) = one, many
    assert a.numnodes == b.numnodes
    n = a.numnodes
    for name in ("nb", "vs", "hmax", "maxsoft"):
        assert getattr(a, name)[:n].tobytes() == getattr(b, name)[:n].tobytes(), name
    for name in ("nextnode_p", "father_p", "domain_node_index"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    assert cost_a.tobytes() == cost_b.tobytes()


@pytest.fixture(scope="module")
def galaxy(shared_dir):
    run = galaxy_run(shared_dir, "galaxy_np1")
    domain.domain_decomposition(run)
    gravtree.set_softenings(run)
    run.rnd_table = RandomTable.of(np.zeros(0))
    return run


@pytest.mark.parametrize("nthreads", [2, 3, 5])
def test_galaxy_tree_on_threads_is_the_one_thread_tree(galaxy, nthreads):
    cuts = cuts_of(galaxy, galaxy.domain, nthreads)
    assert cuts is not None and len(cuts) == nthreads + 1  # the threaded path is taken
    assert_same_tree(build(galaxy, 1), build(galaxy, nthreads))


def test_adaptive_softening_moments_on_threads(galaxy):
    assert_same_tree(build(galaxy, 1, adaptive=True), build(galaxy, 2, adaptive=True))


def test_pseudo_particles_of_other_ranks(galaxy):
    """This rank owning the first half of the leaves and their particles: the other leaves
    become pseudo-particles of the tree."""
    dom = galaxy.domain
    half = dataclasses.replace(dom, my_start=0, my_last=dom.n_topleaves // 2)
    leaf_of, _descents = peano.leaves_of_positions(
        galaxy.P.pos, np.asarray(dom.corner, np.float64), float(dom.fac), dom.top_daughter,
        dom.top_size, dom.top_startkey, dom.top_leaf)
    mine = types.SimpleNamespace(P=galaxy.P.take(np.flatnonzero(leaf_of <= half.my_last)),
                                 state=galaxy.state, alloc=galaxy.alloc, rnd_table=galaxy.rnd_table)
    assert 0 < mine.P.n < galaxy.P.n and cuts_of(mine, half, 2) is not None
    one = build(mine, 1, dom=half)
    pseudo_links = one[0].nextnode_p[mine.P.n + half.my_last + 1:]
    assert pseudo_links.shape[0] > 0 and (pseudo_links >= 0).sum() >= pseudo_links.shape[0] - 1
    assert_same_tree(one, build(mine, 2, dom=half))


def test_full_tree_fails_as_on_one_thread(galaxy):
    """Too few nodes: the same TreeFull (GADGET-2's message, the same failing particle) and
    GravCost untouched."""
    numnodes = build(galaxy, 1)[0].numnodes
    messages = []
    for nthreads in (1, 2):
        with pytest.raises(forcetree.TreeFull) as err:
            build(galaxy, nthreads, max_nodes=numnodes - 10)
        messages.append(err.value.message)
    assert messages[0] == messages[1] and "for particle" in messages[0]


def test_tiny_node_rerouting_on_threads(shared_dir):
    """Clumps of identical positions in several top-level leaves: the re-routing through the
    random table and its GravCost increments are the one-thread build's."""
    params = read_param_file(os.path.join(shared_dir, "reference", "runs", "galaxy_np1",
                                          "galaxy_np1.param"))
    rng = np.random.default_rng(21)
    spread = rng.normal(0, 5.0, (3000, 3))
    clumps = np.repeat(rng.normal(0, 5.0, (40, 3)), 6, axis=0)
    pos = np.concatenate((spread, clumps)).astype(np.float32)
    n = pos.shape[0]
    run = make_run(pos, np.zeros((n, 3), np.float32), np.arange(1, n + 1, dtype=np.uint32),
                   rng.uniform(0.5, 1.5, n).astype(np.float32), np.ones(n, np.int32), params,
                   make_cfg(UNEQUALSOFTENINGS=True, PEANOHILBERT=True))
    run.rnd_table = RandomTable.of(rng.uniform(0, 1, 3000))
    domain.domain_decomposition(run)
    gravtree.set_softenings(run)
    assert cuts_of(run, run.domain, 2) is not None
    one = build(run, 1)
    assert one[1].max() > 1  # re-routed particles
    assert_same_tree(one, build(run, 2))


def test_no_threads_when_leaves_are_interleaved():
    """Particles not in leaf order (no Peano-Hilbert order, or gas and collisionless blocks)
    are built on one thread: there the slots of different leaves interleave."""
    leaf_of = np.array([0, 0, 1, 1, 2, 2, 0, 3], np.int32)
    assert forcetree.thread_cuts(leaf_of, 1, 2, min_per_thread=1) is None
    sorted_leaves = np.array([0, 0, 0, 1, 1, 2, 3, 3], np.int32)
    cuts = forcetree.thread_cuts(sorted_leaves, 0, 2, min_per_thread=1)
    assert cuts == [0, 3, 8]  # between leaves, near the middle
    assert forcetree.thread_cuts(np.zeros(8, np.int32), 0, 2, min_per_thread=1) is None  # one leaf
