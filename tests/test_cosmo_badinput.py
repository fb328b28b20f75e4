"""Set-ups of periodic boxes and TreePM that GADGET-2 cannot run (issue 10): a clear message,
exit status 1, and the files of an earlier run left as they were.  (Bad Ewald table files:
tests/test_ewald.py.)"""

import numpy as np
import pytest

import cosmo_cases as cc

OLD_LOG = "an earlier run's energies\n"


def _refused(tmp_path, ics, options, message, **params):
    cc.write_ics(tmp_path / "ics.dat", *ics)
    (tmp_path / "output").mkdir()
    (tmp_path / "output" / "energy.txt").write_text(OLD_LOG)
    proc = cc.run_pygadget2(tmp_path, cc.options_text(*options), cc.param_text(**params))
    assert proc.returncode == 1, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert message in proc.stdout, proc.stdout[-3000:]
    assert "Nothing was written." in proc.stdout
    assert (tmp_path / "output" / "energy.txt").read_text() == OLD_LOG
    # the parameter echo GADGET-2 writes in any case, no log or snapshot
    assert {p.name for p in (tmp_path / "output").iterdir()} <= {"energy.txt", "parameters-usedvalues",
                                                              "pygadget2-config.txt"}
    return proc


def _box():
    pos, vel, m = cc.lattice_box(4, 10000.0)
    return {1: pos}, {1: vel}, {1: m}


def test_periodic_box_of_size_zero(tmp_path):
    _refused(tmp_path, _box(), ("PERIODIC",), "PERIODIC needs a positive BoxSize", BoxSize=0.0)


@pytest.mark.parametrize("flag,message", [("ASMTH=0", "ASMTH=0: the split scale must be positive"),
                                          ("ASMTH=-1.25", "ASMTH=-1.25: the split scale must be positive"),
                                          ("RCUT=0", "RCUT=0: the short-range cut-off must be positive")])
def test_split_scales_gadget2_cannot_use(tmp_path, flag, message):
    _refused(tmp_path, _box(), ("PERIODIC", "PMGRID=16", flag), message)


def _zoom_ics():
    rng = np.random.default_rng(1)
    low = 5000 + rng.uniform(-4000, 4000, (200, 3))
    high = 5000 + rng.uniform(-1500, 1500, (200, 3))
    return {1: high, 2: low}, {1: np.zeros_like(high), 2: np.zeros_like(low)}, {1: 0.1, 2: 1.0}


def test_pmgrid_too_small_for_the_zoom_region(tmp_path):
    _refused(tmp_path, _zoom_ics(), ("PMGRID=8", "UNEQUALSOFTENINGS", "PLACEHIGHRESREGION=2"),
             "PMGRID=8 is too small for the high-resolution region", PeriodicBoundariesOn=0)


def test_zoom_types_without_particles(tmp_path):
    _refused(tmp_path, _zoom_ics(), ("PMGRID=16", "UNEQUALSOFTENINGS", "PLACEHIGHRESREGION=16"),
             "PLACEHIGHRESREGION=16, but there are no particles of those types", PeriodicBoundariesOn=0)


def test_nonperiodic_mesh_too_small(tmp_path):
    pos, vel = cc.blob(100, 1000.0, (5000, 5000, 5000))
    _refused(tmp_path, ({1: pos}, {1: vel}, {1: 1.0}), ("PMGRID=4",),
             "PMGRID=4 is too small for a non-periodic mesh", PeriodicBoundariesOn=0)
