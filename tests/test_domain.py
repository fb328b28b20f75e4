"""Domain decomposition (pygadget2/domain.py, spec §11 and §3.1) against GADGET-2's reference
runs: NTopleaves as printed by GADGET-2 and the Peano-Hilbert order of its snapshots."""

import os
import re

import numpy as np
import pytest

from gravity_config import galaxy_run, make_cfg, make_run, read_format2_blocks, read_param_file
from pygadget2 import domain, gravtree, peano
from pygadget2.endrun import EndRun


@pytest.fixture(scope="module")
def galaxy(shared_dir):
    run = galaxy_run(shared_dir, "galaxy_extra_fmt2")
    ids_before = run.P.id.copy()
    assert domain.domain_decomposition(run)
    return run, ids_before


def test_ntopleaves_matches_gadget(galaxy, shared_dir, capsys):
    run, _ = galaxy
    with open(os.path.join(shared_dir, "reference", "runs", "galaxy_np1", "stdout.txt")) as f:
        printed = [int(v) for v in re.findall(r"^NTopleaves= (\d+)$", f.read(), re.M)]
    assert run.domain.n_topleaves == printed[0]


def test_printed_lines(shared_dir, capsys):
    run = galaxy_run(shared_dir, "galaxy_extra_fmt2")
    domain.domain_decomposition(run)
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "domain decomposition... "
    assert out[1].startswith("NTopleaves= ")
    assert out[2:] == ["work-load balance=1   memory-balance=1", "domain decomposition done. ",
                       "begin Peano-Hilbert order...", "Peano-Hilbert done."]
    assert run.state.tree_reconstruct_flag and run.state.num_forces_since_last_domain_decomp == 0


def test_peano_order_matches_gadget_snapshot(galaxy, shared_dir):
    run, ids_before = galaxy
    snap = os.path.join(shared_dir, "reference", "runs", "galaxy_extra_fmt2", "output", "snapshot_000")
    ids = np.frombuffer(read_format2_blocks(snap)["ID  "], np.uint32)
    mine = np.concatenate([run.P.id[run.P.type == t] for t in range(6)])
    assert not np.array_equal(mine, ids_before)
    assert np.array_equal(mine, ids)


def test_cube_and_top_tree_properties(galaxy):
    run, _ = galaxy
    d = run.domain
    pos = run.P.pos.astype(np.float64)
    ext = pos.max(axis=0) - pos.min(axis=0)
    assert d.length == pytest.approx(1.001 * ext.max(), rel=1e-15)
    assert np.all(pos >= d.corner) and np.all(pos <= d.corner + d.length)
    leaves = d.top_daughter == -1
    assert leaves.sum() == d.n_topleaves
    assert d.top_count[leaves].sum() == run.P.n
    thr = run.P.n / 20.0
    assert np.all((d.top_count[leaves] <= thr) | (d.top_size[leaves] < 8))
    # leaves in PH numbering cover the key range contiguously
    order = np.argsort(d.top_leaf[leaves])
    start = d.top_startkey[leaves][order]
    size = d.top_size[leaves][order]
    assert start[0] == 0 and np.all(start[1:] == start[:-1] + size[:-1])
    assert start[-1] + size[-1] == peano.PEANOCELLS
    assert d.keys is None  # the keys are not kept beyond the decomposition
    keys = peano.peano_keys(run.P.pos, d.corner, d.fac)
    assert np.all(np.diff(keys[run.P.type > 0]) >= 0)


def test_not_due_when_counter_small(galaxy):
    run, _ = galaxy
    run.state.num_forces_since_last_domain_decomp = 10
    assert not domain.domain_decomposition(run)
    run.state.num_forces_since_last_domain_decomp = int(run.P.n * 0.1) + 1
    assert domain.domain_decomposition(run)


def test_unequal_softenings_refused(shared_dir):
    run = galaxy_run(shared_dir, "galaxy_np1", UNEQUALSOFTENINGS=False)
    gravtree.set_softenings(run)
    with pytest.raises(EndRun) as err:
        domain.domain_decomposition(run)
    assert err.value.code == 0
    assert err.value.message == ("Code was not compiled with UNEQUALSOFTENINGS, but some of the\n"
                                 "softening lengths are unequal nevertheless.\nThis is not allowed.\n")


def test_box_wrapping(shared_dir):
    params = read_param_file(os.path.join(shared_dir, "reference", "runs", "galaxy_np1", "galaxy_np1.param"))
    params.BoxSize = 10.0
    pos = np.array([[-1.0, 5.0, 25.0], [10.0, 0.0, 9.5], [3.0, -21.0, 4.0]], np.float32)
    n = pos.shape[0]
    run = make_run(pos, np.zeros_like(pos), np.arange(1, n + 1, dtype=np.uint32), np.ones(n, np.float32),
                   np.ones(n, np.int32), params, make_cfg(PERIODIC=True, PMGRID=16))
    domain.domain_decomposition(run)
    assert np.all(run.P.pos >= 0) and np.all(run.P.pos < 10)
    assert np.allclose(np.sort(run.P.pos[:, 0]), np.sort([9.0, 0.0, 3.0]))


def test_shift_descent_equals_division(galaxy):
    run, _ = galaxy
    d = run.domain
    shift = peano.daughter_shifts(d.top_size)
    internal = d.top_daughter >= 0
    assert np.all((np.int64(1) << shift[internal]) == d.top_size[internal] // 8)
    rng = np.random.default_rng(5)
    keys = np.concatenate([rng.integers(0, 1 << 54, 5000), d.top_startkey, d.top_startkey - 1,
                           [0, (1 << 54) - 1, 1 << 54, -1]])
    for k in keys:
        k = np.int64(k)
        assert peano.leaf_of_key_shift(k, d.top_daughter, shift, d.top_size, d.top_startkey,
                                        d.top_leaf) == \
            peano.leaf_of_key(k, d.top_daughter, d.top_size, d.top_startkey, d.top_leaf)
    # sizes that are not powers of two fall back to the division
    assert peano.daughter_shifts(np.array([24, 64], np.int64)).tolist() == [-1, 3]


def test_topsplit_grows_past_its_first_allocation():
    rng = np.random.default_rng(6)
    keys = np.sort(rng.integers(0, 1 << 54, 20000))
    counts = np.ones(keys.shape[0], np.int64)
    daughter, size, startkey, count, ntop = domain.topsplit(keys, counts, 2, 200000, keys.shape[0])
    assert ntop > 4096 and daughter.shape[0] == ntop
    leaves = daughter == -1
    assert count[leaves].sum() == keys.shape[0]
    assert ntop == 1 + 8 * int((~leaves).sum())
    assert np.all(count[leaves] <= 2)
    # the same split with room for one node less runs out of top nodes
    assert domain.topsplit(keys, counts, 2, ntop - 1, keys.shape[0])[4] == -1


def _topsplit_by_items(item_keys, item_counts, threshold, root_count):
    """domain_topsplit as GADGET-2 writes it: every item of a split node goes to the daughter
    its key falls in (plain Python, depth first, daughters pushed 7..0)."""
    from pygadget2.allvars import PEANOCELLS

    nodes = [dict(size=PEANOCELLS, start=0, count=root_count, items=list(range(len(item_keys))), daughter=-1)]
    stack = [0]
    while stack:
        no = stack.pop()
        node = nodes[no]
        if node["size"] < 8:
            continue
        node["daughter"] = len(nodes)
        sub_size = node["size"] // 8
        subs = [dict(size=sub_size, start=node["start"] + i * sub_size, count=0, items=[], daughter=-1)
                for i in range(8)]
        for p in node["items"]:
            b = (int(item_keys[p]) - node["start"]) // sub_size
            subs[b]["items"].append(p)
            subs[b]["count"] += int(item_counts[p])
        nodes.extend(subs)
        for i in range(7, -1, -1):
            if subs[i]["count"] > threshold:
                stack.append(node["daughter"] + i)
    return nodes


def test_topsplit_daughter_runs_equal_the_per_item_split():
    rng = np.random.default_rng(2)
    from pygadget2.allvars import PEANOCELLS

    clustered = np.concatenate([rng.integers(0, PEANOCELLS, 300),
                                rng.integers(PEANOCELLS // 3, PEANOCELLS // 3 + 5000, 400)])
    for keys, counts, threshold in ((np.sort(clustered), np.ones(700, np.int64), 20.0),
                                    (np.sort(rng.integers(0, PEANOCELLS, 200)), rng.integers(1, 50, 200), 300.0)):
        keys = keys.astype(np.int64)
        counts = counts.astype(np.int64)
        daughter, size, startkey, count, ntop = domain.topsplit(keys, counts, threshold, 200000,
                                                                int(counts.sum()))
        expected = _topsplit_by_items(keys, counts, threshold, int(counts.sum()))
        assert ntop == len(expected) > 9
        assert daughter.tolist() == [n["daughter"] for n in expected]
        assert size.tolist() == [n["size"] for n in expected]
        assert startkey.tolist() == [n["start"] for n in expected]
        assert count.tolist() == [n["count"] for n in expected]


def test_split_and_shift_move_leaves_while_the_work_balance_improves():
    """domain_findSplit then domain_shiftSplit on 8 leaves of one particle each, the last leaf
    carrying 9 units of work: the count split gives 4 + 4 leaves, the shift moves leaves 4, 5
    and 6 to rank 0 (work 7 against 9); the memory bound stops it earlier; a bound no split
    fits is refused."""
    count = np.ones(8, np.int64)
    work = np.array([1, 1, 1, 1, 1, 1, 1, 9], np.float64)
    split = domain._Split(2, 8, count, np.zeros(8, np.int64), 8, 8)
    assert split.find(0, 2, 0, 7) == 0
    assert split.domain_task.tolist() == [0, 0, 0, 0, 1, 1, 1, 1]
    assert split.load.tolist() == [4, 4]
    assert split.shift(work, 2, 8).tolist() == [7.0, 9.0]
    assert split.domain_task.tolist() == [0] * 7 + [1]
    assert (split.start.tolist(), split.end.tolist(), split.load.tolist()) == ([0, 7], [6, 7], [7, 1])

    bounded = domain._Split(2, 8, count, np.zeros(8, np.int64), 5, 8)
    assert bounded.find(0, 2, 0, 7) == 0
    assert bounded.shift(work, 2, 8).tolist() == [5.0, 11.0]
    assert bounded.domain_task.tolist() == [0] * 5 + [1] * 3
    assert domain._Split(2, 8, count, np.zeros(8, np.int64), 3, 8).find(0, 2, 0, 7) == -1


def test_split_over_four_ranks_halves_recursively():
    split = domain._Split(4, 8, np.full(8, 5, np.int64), np.zeros(8, np.int64), 100, 100)
    assert split.find(0, 4, 0, 7) == 0
    assert split.domain_task.tolist() == [0, 0, 1, 1, 2, 2, 3, 3]
    assert split.start.tolist() == [0, 2, 4, 6] and split.end.tolist() == [1, 3, 5, 7]
    assert split.shift(np.ones(8), 4, 8).tolist() == [2.0, 2.0, 2.0, 2.0]
