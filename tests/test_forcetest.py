"""pygadget2.gravtree_forcetest: FORCETEST direct summation (gravtree_forcetest.c,
forcetree.c force_treeevaluate_direct; logs.md §5.2, §6).

The reference check runs the step-0 selection and direct sums on the galaxy ICs and compares
with GADGET-2's forcetest.txt of the galaxy_forcetest reference run."""

import os
import time
import types

import numpy as np
import pytest

from pygadget2 import gravtree_forcetest as ft
from pygadget2 import rng
from configs import full_config
from pygadget2.comm import hypercube_partners
from pygadget2.allvars import GRAVITY, Particles, TimeState
from pygadget2.comm import SerialComm

CASE = "reference/runs/galaxy_forcetest"
SOFTENING_TAGS = ("SofteningGas", "SofteningHalo", "SofteningDisk", "SofteningBulge",
                  "SofteningStars", "SofteningBndry")


class FakeLogs:
    def __init__(self):
        self.text = {}

    def write(self, name, text):
        self.text[name] = self.text.get(name, "") + text


def make_run(P, outdir, force_softening, G=1.0, forcetest=1.0, unequal=True, comm=None,
             comoving=0, omega0=0.0, omega_lambda=0.0, hubble=0.1):
    params = types.SimpleNamespace(OutputDir=str(outdir) + os.sep, ComovingIntegrationOn=comoving,
                                   Omega0=omega0, OmegaLambda=omega_lambda)
    cfg = full_config(FORCETEST=forcetest, UNEQUALSOFTENINGS=unequal)
    state = TimeState()
    state.force_softening = np.asarray(force_softening, dtype=np.float64)
    return types.SimpleNamespace(params=params, cfg=cfg, comm=comm or SerialComm(), P=P, state=state,
                                 units=types.SimpleNamespace(G=G, Hubble=hubble), logs=FakeLogs(),
                                 restart_flag=0, rnd_table=rng.RandomTable.of(np.zeros(3000)), rng=None,
                                 second=time.perf_counter)


def particles(pos, mass, ptype, ids=None):
    P = Particles.empty(len(mass))
    P.pos[:] = pos
    P.mass[:] = mass
    P.type[:] = ptype
    P.id[:] = np.arange(1, len(mass) + 1) if ids is None else ids
    return P


# --- kernel and driver on small inputs ----------------------------------------------------
def spline_fac(m, r, h):
    """Independent closed form of GADGET's softened force factor (exact fractions)."""
    u = r / h
    if u >= 1:
        return m / r**3
    if u < 0.5:
        return m / h**3 * (32 / 3 + u * u * (32 * u - 38.4))
    return m / h**3 * (64 / 3 - 48 * u + 38.4 * u * u - 32 / 3 * u**3 - 1 / 15 / u**3)


@pytest.mark.parametrize("r", [0.1, 0.6, 1.3, 2.7, 5.0])
def test_pair_force_matches_spline_and_uses_larger_softening(r):
    soft = np.array([0, 1.0, 2.8, 0, 0, 0])
    pos = np.array([[0, 0, 0], [r, 0, 0]], np.float32)
    acc = ft.direct_accelerations(pos, np.array([1, 2], np.int32), pos, np.array([2.0, 3.0], np.float32),
                                  np.array([1, 2], np.int32), soft)
    # h = max(h_target, h_source) = 2.8 for both directions
    assert acc[0, 0] == pytest.approx(float(pos[1, 0]) * spline_fac(3.0, float(pos[1, 0]), 2.8), rel=1e-11)
    assert acc[1, 0] == pytest.approx(-float(pos[1, 0]) * spline_fac(2.0, float(pos[1, 0]), 2.8), rel=1e-11)
    assert np.all(acc[:, 1:] == 0)


def test_driver_selection_g_vacuum_term_and_logs(tmp_path):
    rs = np.random.default_rng(3)
    n = 50
    P = particles(rs.normal(size=(n, 3)), rs.uniform(0.5, 1.5, n), np.where(np.arange(n) < 30, 1, 2))
    P.ti_endstep[:] = 0
    P.ti_endstep[::5] = 8  # not active
    run = make_run(P, tmp_path, [0, 0.3, 0.1, 0, 0, 0], G=2.0, forcetest=0.5, omega_lambda=0.7)
    run.rnd_table = rng.RandomTable.of(np.linspace(0, 1, 3000, endpoint=False))
    run.state.time, run.state.time_of_last_tree_construction = 0.25, 0.125
    ntot = ft.gravity_forcetest(run)
    chosen = np.flatnonzero((P.ti_endstep == 0) & (run.rnd_table.values[P.id % 3000] < 0.5))
    assert ntot == chosen.size > 0
    # reference by brute force in numpy (double), then FLOAT, *G, + ΩΛ H² x
    x = P.pos.astype(np.float64)
    h_of = np.array([0, 0.3, 0.1, 0, 0, 0])[P.type]
    expect = np.zeros((chosen.size, 3))
    for k, i in enumerate(chosen):
        d = x - x[i]
        r = np.sqrt((d * d).sum(1))
        h = np.maximum(h_of, h_of[i])
        fac = np.array([spline_fac(float(m), rr, hh) if rr > 0 else 0.0 for m, rr, hh in zip(P.mass, r, h)])
        expect[k] = (d * fac[:, None]).sum(0)
    expect = 2.0 * expect + 0.7 * 0.1**2 * x[chosen]
    np.testing.assert_allclose(P.grav_accel_direct[chosen], expect, rtol=2e-6, atol=1e-6 * np.abs(expect).max())
    others = np.setdiff1d(np.arange(n), chosen)
    assert np.all(P.grav_accel_direct[others] == 0)
    lines = (tmp_path / "forcetest.txt").read_text().splitlines()
    assert len(lines) == chosen.size
    first = lines[0].split()
    assert len(first) == 12 and first[0] == str(P.type[chosen[0]]) and first[1:3] == ["0.25", "0.125"]
    assert first[3] == "%g" % P.pos[chosen[0], 0] and first[6] == "%g" % P.grav_accel_direct[chosen[0], 0]
    timings = run.logs.text["timings"]
    assert timings.startswith("DIRECT Nf= %d    part/sec=" % ntot)
    assert timings.endswith("  ia/part=%d \n\n" % n)


def test_no_target_gives_nan_timings_and_no_lines(tmp_path):
    P = particles(np.zeros((3, 3)), np.ones(3), 1)
    P.ti_endstep[:] = 4  # nobody active at ti_current 0
    run = make_run(P, tmp_path, [0, 1, 1, 0, 0, 0])
    assert ft.gravity_forcetest(run) == 0
    assert (tmp_path / "forcetest.txt").read_text() == ""
    timings = run.logs.text["timings"]
    # 0/(sumt+1e-20) = 0; 0/maxt is 0 (or -nan with a zero timer); 0/0 interactions is -nan
    assert timings.startswith("DIRECT Nf= 0    part/sec=0 | ")
    assert timings.endswith("  ia/part=-nan \n\n")


def test_disabled_options(tmp_path):
    P = particles(np.zeros((2, 3)), np.ones(2), 1)
    run = make_run(P, tmp_path, [0, 1, 1, 0, 0, 0])
    run.cfg.NOGRAVITY = True
    assert ft.gravity_forcetest(run) == 0 and not (tmp_path / "forcetest.txt").exists()


def test_create_file_and_open_error(tmp_path):
    P = particles(np.zeros((2, 3)), np.ones(2), 1)
    run = make_run(P, tmp_path, [0, 1, 1, 0, 0, 0])
    (tmp_path / "forcetest.txt").write_text("old\n")
    ft.create_forcetest_file(run)
    assert (tmp_path / "forcetest.txt").read_text() == ""
    run.params.OutputDir = str(tmp_path / "missing") + os.sep
    with pytest.raises(ft.EndRun) as err:
        ft.gravity_forcetest(run)
    assert err.value.code == 17 and "error in opening file" in err.value.message


def test_hypercube_order():
    assert hypercube_partners(0, 1) == []
    assert hypercube_partners(0, 4) == [1, 2, 3]
    assert hypercube_partners(2, 3) == [0, 1]
    assert sorted(hypercube_partners(3, 6) + [3]) == list(range(6))


class TwoRankView:
    """One rank of a pretend two-rank run: allgather returns both ranks' contributions."""

    def __init__(self, rank, other):
        self.rank, self.size, self.other = rank, 2, other

    def allgather(self, obj):
        return [obj, self.other] if self.rank == 0 else [self.other, obj]

    def allreduce_sum(self, value):
        return value  # only the per-rank count is needed by the assertions below

    def gather(self, obj, root=0):
        return [obj, obj]

    def barrier(self):
        pass


def test_remote_softening_quirk_without_unequalsoftenings(tmp_path):
    # target (type 1, h=1) on rank 0; source (type 2, h=3) on rank 1 whose P[0].Type is 2
    P0 = particles(np.zeros((1, 3)), [1.0], 1)
    src_pos = np.array([[2.0, 0, 0]], np.float32)
    other = (src_pos, np.array([1.0], np.float32), np.array([2], np.int32), 2)
    for unequal in (False, True):
        run = make_run(P0.take(slice(None)), tmp_path, [0, 1.0, 3.0, 0, 0, 0], unequal=unequal,
                       comm=TwoRankView(0, other))
        ft.gravity_forcetest(run)
        # either way the larger softening, h = 3: GADGET always takes dmax of both
        assert run.P.grav_accel_direct[0, 0] == pytest.approx(2.0 * spline_fac(1.0, 2.0, 3.0), rel=1e-6)
    # without UNEQUALSOFTENINGS a remote rank uses its own P[0].Type, not the target's
    other = (src_pos, np.array([1.0], np.float32), np.array([1], np.int32), 2)
    run = make_run(particles(np.zeros((1, 3)), [1.0], 1), tmp_path, [0, 1.0, 3.0, 0, 0, 0],
                   unequal=False, comm=TwoRankView(0, other))
    ft.gravity_forcetest(run)
    assert run.P.grav_accel_direct[0, 0] == pytest.approx(2.0 * spline_fac(1.0, 2.0, 3.0), rel=1e-6)
    run.cfg.UNEQUALSOFTENINGS = True
    ft.gravity_forcetest(run)
    assert run.P.grav_accel_direct[0, 0] == pytest.approx(2.0 * spline_fac(1.0, 2.0, 1.0), rel=1e-6)


# --- against GADGET-2's galaxy_forcetest run ------------------------------------------------
def read_param_file(path):
    values = {}
    for line in open(path):
        words = line.split("%")[0].split()
        if len(words) >= 2:
            values[words[0]] = words[1]
    return values


def read_format1_ics(path):
    """Minimal reader of a little-endian GADGET format-1 file with POS, VEL, ID (no mass block)."""
    data = open(path, "rb").read()

    def block(offset):
        size = int(np.frombuffer(data, "<i4", 1, offset)[0])
        assert int(np.frombuffer(data, "<i4", 1, offset + 4 + size)[0]) == size, "bad block marker"
        return offset + 4, size, offset + 8 + size

    start, size, nxt = block(0)
    assert size == 256
    npart = np.frombuffer(data, "<i4", 6, start)
    masses = np.frombuffer(data, "<f8", 6, start + 24)
    n = int(npart.sum())
    assert np.all(masses[npart > 0] > 0), "ICs with a mass block are not handled by this reader"
    start, size, nxt = block(nxt)
    pos = np.frombuffer(data, "<f4", 3 * n, start).reshape(n, 3)
    start, size, nxt = block(nxt)  # VEL
    start, size, nxt = block(nxt)
    ids = np.frombuffer(data, "<u4", n, start)
    types = np.repeat(np.arange(6), npart)
    return pos, masses[types], types, ids


@pytest.fixture(scope="module")
def galaxy_step0(shared_dir, tmp_path_factory):
    case = os.path.join(shared_dir, CASE)
    param = read_param_file(os.path.join(case, "galaxy_forcetest.param"))
    options = open(os.path.join(case, "Makefile.options")).read()
    forcetest = float(options.split("-DFORCETEST=")[1].split()[0])
    pos, mass, types, ids = read_format1_ics(os.path.join(shared_dir, "reference/ICs/galaxy_littleendian.dat"))
    P = particles(pos, mass, types, ids)
    length, mass_unit, vel = (float(param[k]) for k in ("UnitLength_in_cm", "UnitMass_in_g",
                                                        "UnitVelocity_in_cm_per_s"))
    unit_time = length / vel
    G = GRAVITY / length**3 * mass_unit * unit_time**2
    softening = 2.8 * np.array([float(param[t]) for t in SOFTENING_TAGS])
    outdir = tmp_path_factory.mktemp("forcetest")
    run = make_run(P, outdir, softening, G=G, forcetest=forcetest,
                   unequal="-DUNEQUALSOFTENINGS" in options, omega_lambda=float(param["OmegaLambda"]),
                   hubble=3.2407789e-18 * unit_time)
    run.rnd_table = None
    rng.set_random_numbers(run)  # begrun
    rng.set_random_numbers(run)  # every_timestep_stuff of step 0, before the forces
    ntot = ft.gravity_forcetest(run)
    ours = np.loadtxt(outdir / "forcetest.txt", ndmin=2)
    ref = np.loadtxt(os.path.join(case, "output/forcetest.txt"), ndmin=2)
    return ntot, ours, ref[ref[:, 1] == 0], run


def test_galaxy_step0_selects_gadgets_particles(galaxy_step0):
    ntot, ours, ref, run = galaxy_step0
    assert ntot == len(ref) == len(ours)
    # both files print the same float32 positions with %g: the sets must coincide exactly
    key = lambda rows: sorted(map(tuple, rows[:, [0, 3, 4, 5]]))  # noqa: E731
    assert key(ours) == key(ref)


def test_galaxy_step0_direct_forces_match_gadget(galaxy_step0):
    ntot, ours, ref, run = galaxy_step0
    order_ours = np.lexsort(ours[:, [5, 4, 3]].T)
    order_ref = np.lexsort(ref[:, [5, 4, 3]].T)
    a_ours = ours[order_ours, 6:9]
    a_ref = ref[order_ref, 6:9]
    assert np.array_equal(ours[order_ours, 3:6], ref[order_ref, 3:6])
    rel = np.linalg.norm(a_ours - a_ref, axis=1) / np.linalg.norm(a_ref, axis=1)
    # both are %g prints (6 digits, <= 5e-6 relative rounding per component)
    assert rel.max() < 1e-5
    # and the stored (unprinted) values agree with the print to its precision
    chosen = np.flatnonzero(rng.random_table(run)[run.P.id % 3000] < run.cfg.FORCETEST)
    stored = run.P.grav_accel_direct[chosen].astype(np.float64)
    printed = ours[:, 6:9]
    assert np.all(np.abs(stored - printed) <= 5e-6 * np.abs(stored) + 1e-30)
