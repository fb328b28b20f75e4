"""Tree gravity at step 0 (pygadget2/gravtree.py, potential.py) against GADGET-2's reference
runs: forcetest.txt tree forces, timings.txt interaction counts, POT of the first snapshot."""

import os

import numpy as np
import pytest

from gravity_config import galaxy_run, read_format2_blocks, reference_timings_blocks
from pygadget2 import domain, gravtree, potential


def runs_dir(shared):
    return os.path.join(shared, "reference", "runs")


@pytest.fixture(scope="module")
def step0(shared_dir):
    run = galaxy_run(shared_dir, "galaxy_forcetest")
    domain.domain_decomposition(run)
    gravtree.gravity_tree(run)
    return run


def forcetest_rows(path):
    with open(path) as f:
        return [line.split() for line in f if line.split()[1] == "0"]


def test_tree_forces_match_gadget_forcetest(step0, shared_dir):
    rows = forcetest_rows(os.path.join(runs_dir(shared_dir), "galaxy_forcetest", "output", "forcetest.txt"))
    P = step0.P
    index = {}
    for i, p in enumerate(P.pos):
        index.setdefault(" ".join("%g" % float(x) for x in p), []).append(i)
    sel, ref = [], []
    for row in rows:
        hit = index.get(" ".join(row[3:6]))
        if hit is not None and len(hit) == 1 and int(row[0]) == P.type[hit[0]]:
            sel.append(hit[0])
            ref.append([float(x) for x in row[9:12]])
    assert len(sel) > 0.99 * len(rows)
    mine = P.grav_accel[np.array(sel)].astype(np.float64)
    ref = np.array(ref)
    err = np.linalg.norm(mine - ref, axis=1) / np.linalg.norm(ref, axis=1)
    assert np.median(err) < 1e-5
    assert np.percentile(err, 99) < 1e-3


def test_timings_blocks_match_gadget(step0, shared_dir):
    ref = reference_timings_blocks(os.path.join(runs_dir(shared_dir), "galaxy_np1", "output", "timings.txt"))
    mine = reference_timings_blocks_text(step0.logs.text["timings"])
    assert len(mine) == 2  # BH walk and the relative-criterion repeat at Ti_Current == 0
    for a, b in zip(mine, ref[:2]):
        assert a[0] == b[0] and a[1] == b[1] and a[3] == b[3] and a[4] == b[4]
        assert a[2].startswith("work-load balance: 1  max=")
        assert a[5].split("ia/part=")[1] == b[5].split("ia/part=")[1]
    assert step0.state.tot_num_of_forces == 2 * step0.P.n
    assert step0.state.err_tol_theta == 0.0
    assert np.all(step0.P.grav_cost > 1) and np.all(step0.P.old_acc > 0)


def reference_timings_blocks_text(text):
    return [block.splitlines() for block in text.split("\n\n") if block.strip()]


def test_stdout_lines(shared_dir, capsys):
    run = galaxy_run(shared_dir, "galaxy_np1")
    domain.domain_decomposition(run)
    capsys.readouterr()
    gravtree.gravity_tree(run)
    out = capsys.readouterr().out.splitlines()
    assert out == ["Tree construction.", "Tree construction done.", "Begin tree force.",
                   "tree is done.", "Begin tree force.", "tree is done."]
    assert run.state.cpu["Gravity"] > 0 and run.state.cpu["TreeWalk"] > 0


def test_potential_matches_gadget_snapshot(shared_dir, capsys):
    run = galaxy_run(shared_dir, "galaxy_extra_fmt2")
    domain.domain_decomposition(run)
    capsys.readouterr()
    potential.compute_potential(run)
    out = capsys.readouterr().out.splitlines()
    assert out == ["Start computation of potential for all particles...", "Tree construction.",
                   "Tree construction done.", "potential done."]
    blocks = read_format2_blocks(os.path.join(runs_dir(shared_dir), "galaxy_extra_fmt2", "output", "snapshot_000"))
    ids = np.frombuffer(blocks["ID  "], np.uint32)
    pot = np.frombuffer(blocks["POT "], np.float32).astype(np.float64)
    mine = run.P.potential[np.argsort(run.P.id)].astype(np.float64)
    ref = pot[np.argsort(ids)]
    assert np.max(np.abs(mine - ref) / np.abs(ref)) < 1e-5


def test_selective_no_gravity_and_nogravity(shared_dir, capsys):
    run = galaxy_run(shared_dir, "galaxy_np1", SELECTIVE_NO_GRAVITY=4)
    domain.domain_decomposition(run)
    run.P.grav_accel[:] = 7.0
    gravtree.gravity_tree(run)
    disk = run.P.type == 2
    assert np.all(run.P.grav_accel[disk] == 7.0) and np.all(run.P.grav_accel[~disk] != 7.0)
    assert "Nf= 0000040000" in run.logs.text["timings"]
    run = galaxy_run(shared_dir, "galaxy_np1", NOGRAVITY=True)
    domain.domain_decomposition(run)
    run.P.grav_accel[:] = 7.0
    capsys.readouterr()
    gravtree.gravity_tree(run)
    out = capsys.readouterr().out
    assert "Begin tree force." not in out and "Tree construction." in out
    assert np.all(run.P.grav_accel == 0)
    lines = run.logs.text["timings"].splitlines()
    assert lines[2] == "work-load balance: -nan  max=0 avg=0 PE0=0"
    assert lines[5] == "part/sec=6e+24 | inf  ia/part=0 (0)"
    potential.compute_potential(run)
    assert np.all(run.P.potential == 0)


def test_set_softenings_comoving(shared_dir):
    run = galaxy_run(shared_dir, "galaxy_np1")
    p = run.params
    p.ComovingIntegrationOn = 1
    p.SofteningHalo, p.SofteningHaloMaxPhys = 1.0, 0.5
    p.SofteningDisk, p.SofteningDiskMaxPhys = 0.4, 0.2
    run.state.time = 0.5  # 0.4*0.5 = 0.2 is not > 0.2: stays comoving
    gravtree.set_softenings(run)
    assert run.state.softening_table[1] == 1.0 and run.state.softening_table[2] == 0.4
    run.state.time = 0.6
    gravtree.set_softenings(run)
    assert run.state.softening_table[1] == 0.5 / 0.6
    assert np.all(run.state.force_softening == 2.8 * run.state.softening_table)
