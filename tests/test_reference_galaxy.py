"""The collisionless galaxy cases of GADGET-2's reference runs, re-run by pygadget2 and compared
with GADGET-2's own outputs in place (issue #4 checks).

Each case runs once per session in a temporary copy of its case directory (see
`reference_runs.py`), from the case's unchanged `.param` and `Makefile.options`.
The long `galaxy_np1` comparison is marked `slow`.
"""


import numba
import numpy as np
import pytest

from reference_runs import REFERENCE_RUNS, assert_same_outputs, run_case

pytestmark = pytest.mark.usefixtures("reference_runs_present")


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    done = {}

    def get(case):
        if case not in done:
            done[case] = run_case(case, tmp_path_factory.mktemp(case))
        return done[case]

    return get


def reference_stdout(case):
    return (REFERENCE_RUNS / case / "stdout.txt").read_text().splitlines()


def test_galaxy_fmt1_stdout_and_info_match_gadget(cases):
    run = cases("galaxy_fmt1")
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert run.gadget_lines() == reference_stdout("galaxy_fmt1")
    assert_same_outputs(run.output, run.reference / "output", ["info.txt"])


def test_galaxy_fmt1_timings_and_cpu_have_gadget_shape(cases):
    from pygadget2.tools.compare import compare_logs

    run = cases("galaxy_fmt1")
    for name in ("timings.txt", "cpu.txt"):
        rep = compare_logs(run.output / name, run.reference / "output" / name, judge_numbers=False)
        assert rep.ok, rep.format()
    # the numbers that are not wall-clock times must agree too
    ours = [l for l in (run.output / "timings.txt").read_text().splitlines() if l.startswith(("Nf=", "max. nodes"))]
    ref = [l for l in (run.reference / "output" / "timings.txt").read_text().splitlines()
           if l.startswith(("Nf=", "max. nodes"))]
    assert ours == ref


def test_galaxy_fmt1_snapshots_are_bit_identical_to_gadget(cases):
    """The README's claim: same algorithm in the same order gives GADGET-2's bits."""
    run = cases("galaxy_fmt1")
    _same_bytes(run, ["snapshot_%03d" % k for k in range(4)] + ["energy.txt"])


def _same_bytes(run, names):
    """Each named output equals GADGET-2's byte for byte."""
    assert_same_outputs(run.output, run.reference / "output", names)


def _snapshot_names(run, count):
    return ["snapshot_%03d" % k for k in range(count)]


@pytest.mark.parametrize("case", ["galaxy_fmt2", "galaxy_extra_fmt2"])
def test_galaxy_format2_files_are_byte_identical_to_gadget(cases, case):
    """Format 2 (with POT, ACCE, TSTP in galaxy_extra_fmt2): every snapshot, energy.txt and
    info.txt equal GADGET-2's byte for byte."""
    run = cases(case)
    assert run.returncode == 0, run.stdout[-2000:]
    _same_bytes(run, _snapshot_names(run, 4) + ["energy.txt", "info.txt"])


def test_galaxy_extra_blocks_are_present(cases):
    from pygadget2 import snapformat

    run = cases("galaxy_extra_fmt2")
    snap = snapformat.read_snapshot(str(run.output / "snapshot_001"))
    assert {"POT", "ACCE", "TSTP"} <= set(snap.blocks())


def test_galaxy_fmt3_hdf5_datasets_equal_gadget(cases):
    """Format 3: HDF5 files are not byte-comparable (library versions lay them out differently);
    every dataset (dtype, shape, values) and every header attribute equals GADGET-2's."""
    import h5py

    run = cases("galaxy_fmt3")
    assert run.returncode == 0, run.stdout[-2000:]
    for name in _snapshot_names(run, 4):
        with h5py.File(run.output / (name + ".hdf5"), "r") as ours, \
                h5py.File(run.reference / "output" / (name + ".hdf5"), "r") as ref:
            assert sorted(ours.keys()) == sorted(ref.keys())
            assert dict(ours["Header"].attrs).keys() == dict(ref["Header"].attrs).keys()
            for key, value in ref["Header"].attrs.items():
                assert np.array_equal(ours["Header"].attrs[key], value), (name, key)
            for group in ref.keys():
                if group == "Header":
                    continue
                assert sorted(ours[group].keys()) == sorted(ref[group].keys())
                for dataset in ref[group].keys():
                    a, b = ours[group][dataset], ref[group][dataset]
                    assert a.dtype == b.dtype and a.shape == b.shape, (name, group, dataset)
                    assert a[()].tobytes() == b[()].tobytes(), (name, group, dataset)
    _same_bytes(run, ["energy.txt", "info.txt"])


def test_galaxy_error818_message_and_exit_status(cases):
    run = cases("galaxy_error818")
    assert run.returncode == 50  # endrun(818) -> MPI_Abort(818) -> 818 & 255
    assert run.gadget_lines() == reference_stdout("galaxy_error818")


def test_stop_file_ends_the_run_after_the_current_step(tmp_path):
    def make_stop_file(workdir):
        (workdir / "output" / "stop").write_text("")

    run = run_case("galaxy_fmt1", tmp_path, prepare=make_stop_file)
    assert run.returncode == 0, run.stdout[-2000:]
    assert "Begin Step 0," in run.stdout and "Begin Step 1," not in run.stdout
    assert not (run.output / "stop").exists()  # removed, as GADGET-2 does
    assert sorted(p.name for p in run.output.glob("snapshot_*")) == ["snapshot_000"]  # no final snapshot
    assert (run.output / "restart.0").exists() and "pygadget2: restart files written (stop file)" in run.stdout


def test_refused_option_set_leaves_the_outputs_untouched(tmp_path):
    def add_bad_pmgrid_and_an_old_log(workdir):
        with open(workdir / "Makefile.options", "a") as fh:
            fh.write("OPT   +=  -DPMGRID=64\nOPT   +=  -DRCUT=0\n")
        (workdir / "output" / "energy.txt").write_text("an earlier run's log\n")

    run = run_case("galaxy_fmt1", tmp_path, prepare=add_bad_pmgrid_and_an_old_log)
    assert run.returncode == 1
    assert "pygadget2: RCUT=0: the short-range cut-off must be positive" in run.stdout
    assert (run.output / "energy.txt").read_text() == "an earlier run's log\n"
    assert not list(run.output.glob("snapshot_*")) and not (run.output / "info.txt").exists()


def _forcetest_rows(path):
    rows = np.loadtxt(path)
    return rows.reshape(-1, 12)


def test_galaxy_forcetest_same_particles_direct_and_tree_forces(cases):
    run = cases("galaxy_forcetest")
    assert run.returncode == 0, run.stdout[-2000:]
    ours = _forcetest_rows(run.output / "forcetest.txt")
    ref = _forcetest_rows(run.reference / "output" / "forcetest.txt")
    assert ours.shape == ref.shape
    # same particles selected at every step: type, time and position columns agree
    assert np.array_equal(ours[:, 0], ref[:, 0])
    assert np.array_equal(ours[:, 1], ref[:, 1])
    np.testing.assert_allclose(ours[:, 3:6], ref[:, 3:6], rtol=1e-5, atol=1e-6)
    direct_rel = _rel(ours[:, 6:9], ref[:, 6:9])
    assert direct_rel.max() <= 1e-5
    step0 = ref[:, 1] == 0
    tree_rel = _rel(ours[step0, 9:12], ref[step0, 9:12])
    assert np.median(tree_rel) <= 1e-5
    assert np.percentile(tree_rel, 99) <= 1e-3


def _rel(a, b):
    return np.linalg.norm(a - b, axis=1) / np.linalg.norm(b, axis=1)


@pytest.mark.slow
def test_galaxy_np1_full_run_is_byte_identical_to_gadget(cases):
    """t = 0 -> 1 (513 steps): info.txt, energy.txt and all six snapshots byte for byte, and the
    total-energy drift (a direct sum on the first and last snapshot) therefore GADGET-2's."""
    run = cases("galaxy_np1")
    assert run.returncode == 0, run.stdout[-2000:]
    _same_bytes(run, ["info.txt", "energy.txt"] + _snapshot_names(run, 6))
    assert run.gadget_lines()[-40:] == reference_stdout("galaxy_np1")[-40:]
    drift_ours = _energy_drift(run.output, softening={1: 1.0, 2: 0.4})
    drift_ref = _energy_drift(run.reference / "output", softening={1: 1.0, 2: 0.4})
    assert drift_ours == drift_ref


def _energy_drift(output_dir, softening):
    """|E(t=1) - E(0)| / |E(0)| with E = kinetic + softened potential energy of the first and the
    last snapshot (the energy.txt of this option set has no potential energy: GADGET-2 only
    computes it with COMPUTE_POTENTIAL_ENERGY).  The same direct sum is applied to both runs."""
    from pygadget2 import snapformat

    energies = []
    for name in ("snapshot_000", "snapshot_005"):
        snap = snapformat.read_snapshot(str(output_dir / name))
        types = [t for t in range(6) if snap.npart[t]]
        pos = np.concatenate([snap.get("POS", t) for t in types]).astype(np.float64)
        vel = np.concatenate([snap.get("VEL", t) for t in types]).astype(np.float64)
        mass = np.concatenate([snap.masses(t) for t in types])
        h = np.concatenate([np.full(snap.npart[t], 2.8 * softening[t]) for t in types])
        kinetic = 0.5 * np.sum(mass * np.sum(vel * vel, axis=1))
        potential = 43007.1 * _pair_potential(pos, mass, h)
        energies.append(kinetic + potential)
    return abs(energies[1] - energies[0]) / abs(energies[0])


@numba.njit(parallel=True, cache=True)
def _pair_potential(pos, mass, h):
    """-sum_{i<j} m_i m_j W(r_ij, max(h_i, h_j)) with GADGET-2's spline-softened potential / G."""
    n = pos.shape[0]
    partial = np.zeros(n)
    for i in numba.prange(n):
        acc = 0.0
        for j in range(i + 1, n):
            dx = pos[j, 0] - pos[i, 0]
            dy = pos[j, 1] - pos[i, 1]
            dz = pos[j, 2] - pos[i, 2]
            r = np.sqrt(dx * dx + dy * dy + dz * dz)
            hh = max(h[i], h[j])
            if r >= hh:
                acc -= mass[j] / r
            else:
                u = r / hh
                if u < 0.5:
                    wp = -2.8 + u * u * (5.333333333333 + u * u * (6.4 * u - 9.6))
                else:
                    wp = -3.2 + 0.066666666667 / u + u * u * (10.666666666667 + u * (-16.0 + u * (9.6 - 2.133333333333 * u)))
                acc += mass[j] / hh * wp
        partial[i] = mass[i] * acc
    return partial.sum()
