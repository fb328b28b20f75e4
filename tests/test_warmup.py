"""make's compile step (pygadget2/warmup.py): the warm-up runs' inputs, how their results are
judged, and a refused option set.  That `make` really warms the cache, and that warming again
compiles nothing, is tested in tests/test_cli.py (next to each other: they share one cold
compilation, conftest's made_example)."""

import os
import subprocess
import sys

import numpy as np

from conftest import REPO_ROOT
from pygadget2 import snapformat, warmup
from pygadget2.options import parse_options
from pygadget2.parameters import TAGS


def _config(text):
    """A config-module-like namespace of the option set `text`."""
    namespace = {}
    from pygadget2 import options

    exec(compile(options.module_text(parse_options(text, "x")), "config.py", "exec"), namespace)
    return type("Config", (), namespace)


def _params(text):
    return dict(line.split(" ", 1) for line in text.splitlines())


def test_every_case_has_exactly_gadget2s_tags():
    cfg = _config("OPT += -DUNEQUALSOFTENINGS")
    for case in warmup.CASES:
        params = _params(warmup.parameter_text(case, cfg))
        assert sorted(params) == sorted(tag for tag, _kind in TAGS), case.name


def test_softenings_equal_unless_unequalsoftenings_and_box_when_periodic():
    case = warmup.CASES[0]
    plain = _params(warmup.parameter_text(case, _config("")))
    unequal = _params(warmup.parameter_text(case, _config("OPT += -DUNEQUALSOFTENINGS")))
    tags = ["Softening" + t for t in warmup.SOFTENING_TAGS]
    assert len({plain[t] for t in tags}) == 1
    assert len({unequal[t] for t in tags}) == len(tags)
    assert plain["PeriodicBoundariesOn"] == "0" and plain["BoxSize"] == "0"
    periodic = _params(warmup.parameter_text(case, _config("OPT += -DPERIODIC -DPMGRID=16")))
    assert periodic["PeriodicBoundariesOn"] == "1" and float(periodic["BoxSize"]) == case.box_size


def test_criteria_and_integrations_covered():
    kinds = {(c.params["ComovingIntegrationOn"], c.params["TypeOfOpeningCriterion"])
             for c in warmup.CASES}
    assert {("0", "0"), ("0", "1")} <= kinds and any(k[0] == "1" for k in kinds)
    several = {c.params["TypeOfOpeningCriterion"] for c in warmup.CASES if c.ranks > 1}
    assert several == {"0", "1"}
    assert [c.ranks for c in warmup.CASES] == sorted(c.ranks for c in warmup.CASES)  # 1 rank first


def test_gas_cases_write_gadget2_gas_ics(tmp_path):
    """The gas cases (SPH at 1 and 2 ranks, Newtonian and comoving) give IC files whose gas
    comes first with its U block, as GADGET-2's read_ic expects, and a gas softening."""
    gas = [c for c in warmup.CASES if "gas" in c.name]
    assert {(c.ranks, c.params["ComovingIntegrationOn"]) for c in gas} == {(1, "0"), (1, "1"), (2, "0")}
    cfg = _config("")
    for case in gas:
        warmup.write_ics(tmp_path / "ics.dat", case, cfg)
        snap = snapformat.read_snapshot(tmp_path / "ics.dat")
        assert snap.npart[0] > 50 and "U" in snap.data and np.all(snap.data["U"][0] > 0)
        assert float(_params(warmup.parameter_text(case, cfg))["SofteningGas"]) > 0


def test_ics_use_the_option_sets_id_type(tmp_path):
    case = warmup.CASES[0]
    for text, id_dtype in (("", np.uint32), ("OPT += -DLONGIDS", np.uint64)):
        path = tmp_path / ("ics_%s.dat" % id_dtype.__name__)
        warmup.write_ics(path, case, _config(text))
        snap = snapformat.read_snapshot(str(path))
        assert list(snap.npart) == [0, 80, 80, 80, 80, 80]
        ids = snap.field_all("ID")
        assert ids.dtype == id_dtype and sorted(ids) == list(range(1, 401))
    periodic = tmp_path / "periodic.dat"
    warmup.write_ics(periodic, case, _config("OPT += -DPERIODIC -DPMGRID=16"))
    pos = snapformat.read_snapshot(str(periodic)).field_all("POS")
    assert pos.min() >= 0 and pos.max() < case.box_size


def test_judge_sorts_ran_refused_failed():
    ran = warmup.judge(0, "x\nBegin Step 0, Time: 0\nBegin Step 1, Time: 1\n", "", 1.0)
    assert ran.ran and ran.refusal is None and ran.failure is None
    refused = warmup.judge(1, "pygadget2: not implemented yet: PMGRID (TreePM long-range force). "
                              "No snapshot or log file was written.\n", "", 1.0)
    assert not refused.ran and refused.refusal.startswith("not implemented yet: PMGRID")
    stopped = warmup.judge(0, "Code was compiled with LONG_X/Y/Z, but not with NOGRAVITY.\n"
                              "Stretched periodic boxes are not implemented for gravity yet.\n", "", 1.0)
    assert stopped.refusal == ("stopped at start-up: Stretched periodic boxes are not "
                               "implemented for gravity yet.")
    failed = warmup.judge(1, "Begin Step 0\n", "Traceback (most recent call last):\nKeyError: 3\n", 1.0)
    assert not failed.ran and failed.refusal is None and failed.failure.endswith("KeyError: 3")


def test_refused_option_set_is_skipped_not_failed(tmp_path, config_cache):
    options_file = tmp_path / "long.options"  # GADGET-2's own refusal: LONG_X without NOGRAVITY
    options_file.write_text("OPT += -DPERIODIC\nOPT += -DLONG_X=2\n")
    result = subprocess.run([sys.executable, "-m", "pygadget2.warmup", str(options_file)],
                            capture_output=True, text=True, cwd=REPO_ROOT)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert len(lines) == len(warmup.CASES)
    assert "skipped (stopped at start-up: Stretched periodic boxes are not implemented" in lines[0]
    assert all("... skipped (" in line for line in lines)
    assert "skipped (as above)" in lines[1]
    assert not os.path.exists(config_cache / "kernels") or not any(
        name.endswith(".nbi") for _r, _d, files in os.walk(config_cache / "kernels") for name in files)


def test_fingerprint_follows_modification_times(tmp_path):
    import shutil

    from pygadget2 import options

    copy = tmp_path / "pkg"
    shutil.copytree(options.PACKAGE_DIR, copy, ignore=shutil.ignore_patterns("__pycache__"))
    before = warmup.fingerprint(str(copy))
    assert warmup.fingerprint(str(copy)) == before
    stat = os.stat(copy / "peano.py")
    os.utime(copy / "peano.py", ns=(stat.st_atime_ns, stat.st_mtime_ns + 10 ** 9))
    assert warmup.fingerprint(str(copy)) != before  # numba would find its kernels stale


def test_bad_options_file_fails_with_its_problems(tmp_path, config_cache):
    options_file = tmp_path / "typo.options"
    options_file.write_text("OPT += -DPERIODC\n")
    result = subprocess.run([sys.executable, "-m", "pygadget2.warmup", str(options_file)],
                            capture_output=True, text=True, cwd=REPO_ROOT)
    assert result.returncode == 1 and result.stdout == ""
    assert "%s:1: unknown option -DPERIODC" % options_file in result.stderr


def test_byte_compile_writes_every_modules_byte_code(tmp_path):
    import importlib.util
    import shutil

    from pygadget2 import options

    copy = tmp_path / "pkg"
    shutil.copytree(options.PACKAGE_DIR, copy, ignore=shutil.ignore_patterns("__pycache__"))
    sources = sorted(copy.rglob("*.py"))
    assert not any(os.path.exists(importlib.util.cache_from_source(str(s))) for s in sources)
    assert warmup.byte_compile(str(copy))
    missing = [s.name for s in sources if not os.path.exists(importlib.util.cache_from_source(str(s)))]
    assert missing == []
