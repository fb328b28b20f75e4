"""Options files -> flag sets -> generated config (pygadget2/options.py; spec options.md)."""

import importlib
import json
import os
import pathlib
import re
import shutil
import subprocess
import sys
import types

import numpy as np
import pytest

import pygadget2
from conftest import REPO_ROOT, ref_runs
from pygadget2 import options
from pygadget2.options import OptionSet, OptionsError, parse_options, read_options

DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data")

# options.md §1: the flag sets of GADGET-2's example Makefiles
EXAMPLE_SETS = {
    "galaxy": {"UNEQUALSOFTENINGS", "PEANOHILBERT", "WALLCLOCK", "SYNCHRONIZATION"},
    "gassphere": {"PEANOHILBERT", "WALLCLOCK", "SYNCHRONIZATION"},
    "lcdm": {"PERIODIC", "PEANOHILBERT", "WALLCLOCK", "PMGRID", "SYNCHRONIZATION"},
}


def _naive_flags(path):
    """Independent oracle for the simple reference files: every active `OPT += -DX[=v]` line."""
    found = {}
    for line in open(path):
        match = re.match(r"^\s*OPT\s*\+=\s*-D(\w+)(?:=(\S+))?\s*$", line)
        if match:
            found[match.group(1)] = match.group(2)
    return found


@pytest.mark.parametrize("run", ref_runs(), ids=os.path.basename)
def test_reference_options_files(run):
    path = os.path.join(run, "Makefile.options")
    got = read_options(path)
    expected = _naive_flags(path)
    assert got.defined == frozenset(expected)
    for name, text in expected.items():
        if text is None:
            assert got.flags[name] in (True, 1)
        else:
            assert got.flags[name] == pytest.approx(float(text))
    config = json.load(open(os.path.join(run, "run.json")))["config"]
    base = EXAMPLE_SETS[config.split("_")[0]]
    assert base <= got.defined


def test_reference_runs_present(shared_dir):
    assert len(ref_runs()) >= 10


def test_complete_gadget_makefile():
    got = read_options(os.path.join(DATA, "Makefile.gadget2"))
    assert got.flags == {
        "PERIODIC": True, "PEANOHILBERT": True, "WALLCLOCK": True, "PMGRID": 64,
        "PLACEHIGHRESREGION": 9, "ASMTH": 1.5, "SYNCHRONIZATION": True, "HAVE_HDF5": True,
        "OUTPUTPOTENTIAL": True, "OUTPUTTIMESTEP": True, "LONGIDS": True,
        "SELECTIVE_NO_GRAVITY": 30}
    assert isinstance(got.flags["PMGRID"], int) and isinstance(got.flags["ASMTH"], float)


def test_repository_makefile_options_is_galaxy_set():
    got = read_options(os.path.join(REPO_ROOT, "Makefile.options"))
    assert got.defined == EXAMPLE_SETS["galaxy"]
    text = open(os.path.join(REPO_ROOT, "Makefile.options")).read()
    for name in options.FLAG_ORDER[:37]:  # every flag of GADGET-2's Makefile is listed
        if name not in ("H5_USE_16_API",):
            assert re.search(r"-D%s\b" % name, text), name


PRISTINE = os.path.join(DATA, "Makefile.gadget2-2.0.7")  # GADGET-2.0.7's Makefile, unchanged


def test_pristine_gadget_makefile_lists_known_flags():
    """Every flag named in GADGET-2.0.7's own Makefile (active or commented) is known."""
    text = open(PRISTINE).read()
    names = set(re.findall(r"^#?OPT\s*\+=\s*-D(\w+)", text, re.M))
    assert len(names) > 30
    assert names <= options.KNOWN_FLAGS


def test_pristine_gadget_makefile_as_make_reads_it():
    """Its SYSTYPE blocks and `ifneq (HAVE_HDF5,$(findstring ...))` hold no OPT lines, so its
    flags are its active OPT lines."""
    got = read_options(PRISTINE)
    assert got.flags == {"PERIODIC": True, "UNEQUALSOFTENINGS": True, "PEANOHILBERT": True,
                         "WALLCLOCK": True, "PMGRID": 128, "SYNCHRONIZATION": True,
                         "HAVE_HDF5": True}
    assert got.defined == frozenset(_naive_flags(PRISTINE))


@pytest.mark.parametrize("text,expected", [
    ("OPT += -DFORCETEST", {"FORCETEST": 1.0}),
    ("OPT += -DMAKEGLASS\nOPT += -DPMGRID=32", {"MAKEGLASS": 1, "PMGRID": 32}),
    ("OPT+=-DPMGRID=(1<<6)", {"PMGRID": 64}),
    ("OPT += -DPMGRID=0x40", {"PMGRID": 64}),
    ("OPT += -DSELECTIVE_NO_GRAVITY=2|4", {"SELECTIVE_NO_GRAVITY": 6}),
    ("OPT += -DPMGRID=7/2", {"PMGRID": 3}),
    ("OPT += -DLONG_X=60 -DNOGRAVITY", {"LONG_X": 60.0, "NOGRAVITY": True}),
    ("OPT += -DPERIODIC\nOPT = -DWALLCLOCK", {"WALLCLOCK": True}),
    ("OPT += -DPERIODIC -UPERIODIC", {}),
    ("OPT += -DWALLCLOCK#-DPERIODIC", {"WALLCLOCK": True}),
    ("#OPT += -DPERIODIC\n   #   OPT += -DLONGIDS", {}),
    ("CFLAGS += -DPERIODIC\nOPTIMIZE = -DLONGIDS", {}),
    ("OPT += -DPMGRID=128\nOPT += -DPMGRID=64", {"PMGRID": 64}),
])
def test_make_and_c_semantics(text, expected):
    assert parse_options(text, "x").flags == expected


def test_defaults_of_valued_flags():
    text = options.module_text(OptionSet())
    namespace = {}
    exec(compile(text, "config.py", "exec"), namespace)
    assert namespace["ASMTH"] == 1.25 and namespace["RCUT"] == 4.5
    assert namespace["PMGRID"] == 0 and isinstance(namespace["PMGRID"], int)
    assert namespace["FORCETEST"] == 0.0 and isinstance(namespace["FORCETEST"], float)
    assert namespace["PERIODIC"] is False and namespace["DEFINED"] == frozenset()
    assert str(namespace["FLOAT_DTYPE"]) == "float32" and str(namespace["ID_DTYPE"]) == "uint32"


def test_generated_module_attributes():
    opt = parse_options("OPT += -DDOUBLEPRECISION -DLONGIDS -DPMGRID=16 -DRCUT=5", "x")
    namespace = {}
    exec(compile(options.module_text(opt), "config.py", "exec"), namespace)
    for name in options.KNOWN_FLAGS:
        assert name in namespace
    assert str(namespace["FLOAT_DTYPE"]) == "float64" and str(namespace["ID_DTYPE"]) == "uint64"
    assert namespace["RCUT"] == 5.0 and namespace["PMGRID"] == 16
    assert namespace["DESCRIPTION"] == "-DPMGRID=16\n-DRCUT=5.0\n-DDOUBLEPRECISION\n-DLONGIDS\n"
    assert namespace["CONFIG_HASH"] == opt.config_hash()


def test_unknown_flags_reported_with_file_and_line(tmp_path):
    path = tmp_path / "Makefile"
    path.write_text("OPT += -DPERIODIC\n\nOPT += -DPERIODC\nOPT += -DISOTHERMAL  # typo\n")
    with pytest.raises(OptionsError) as err:
        read_options(path)
    problems = err.value.problems
    assert len(problems) == 2
    assert problems[0].startswith("%s:3: unknown option -DPERIODC" % path)
    assert "did you mean PERIODIC" in problems[0]
    assert problems[1].startswith("%s:4: unknown option -DISOTHERMAL" % path)


@pytest.mark.parametrize("text,fragment", [
    ("OPT += -DPMGRID=12.5", "not a C integer expression"),
    ("OPT += -DPMGRID=", "empty value"),
    ("OPT += -DPMGRID=0", "must be positive"),
    ("OPT += -DASMTH=abc", "not a number"),
    ("OPT += -DSELECTIVE_NO_GRAVITY=2+", "not a C integer expression"),
    ("OPT += -DPMGRID=08", "not a C integer expression (malformed integer constant 08)"),
    ("OPT += -DMAKEGLASS=99999999999999999999", "too large for any C integer type"),
])
def test_bad_values(text, fragment):
    with pytest.raises(OptionsError) as err:
        parse_options(text, "f")
    assert fragment in str(err.value) and str(err.value).startswith("f:1:")


@pytest.mark.parametrize("flags,fragment", [
    ("-DADAPTIVE_GRAVSOFT_FORGAS", "ADAPTIVE_GRAVSOFT_FORGAS requires UNEQUALSOFTENINGS"),
    ("-DTWODIMS", "TWODIMS requires PERIODIC"),
    ("-DMAKEGLASS=1000", "MAKEGLASS requires PMGRID"),
    ("-DSFR", "SFR is not part of the public GADGET-2"),
    ("-DBLACK_HOLES", "BLACK_HOLES is not part of the public GADGET-2"),
    ("-DDEBUG", "DEBUG does not build"),
])
def test_build_refusals(flags, fragment):
    with pytest.raises(OptionsError) as err:
        parse_options("OPT += %s" % flags, "f")
    assert fragment in str(err.value)


@pytest.mark.parametrize("flags", [
    "-DADAPTIVE_GRAVSOFT_FORGAS -DUNEQUALSOFTENINGS", "-DTWODIMS -DPERIODIC -DNOGRAVITY",
    "-DMAKEGLASS=1000 -DPMGRID=16 -DPERIODIC", "-DCOOLING", "-DPLACEHIGHRESREGION=3"])
def test_buildable_counterparts_accepted(flags):
    parse_options("OPT += %s" % flags, "f")


def test_long_without_nogravity_is_a_startup_refusal():
    opt = parse_options("OPT += -DLONG_Y=5", "f")  # builds, but GADGET-2 stops at start-up
    assert options.startup_refusals(opt) == [
        "Code was compiled with LONG_X/Y/Z, but not with NOGRAVITY.\n"
        "Stretched periodic boxes are not implemented for gravity yet.\n"]
    assert options.startup_refusals(parse_options("OPT += -DLONG_Y=5 -DNOGRAVITY", "f")) == []


def test_hash_depends_on_content_only():
    a = parse_options("OPT += -DSELECTIVE_NO_GRAVITY=2+4+8+16 -DPERIODIC", "a")
    b = parse_options("OPT   +=  -DPERIODIC\nOPT += -DSELECTIVE_NO_GRAVITY=30  # same\n", "b")
    c = parse_options("OPT += -DPERIODIC", "c")
    assert a.config_hash() == b.config_hash() != c.config_hash()
    assert options.module_text(a) == options.module_text(b)


def _python(code, env_extra):
    env = dict(os.environ, **env_extra)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          cwd=REPO_ROOT)


def test_activation_in_a_fresh_process(config_cache):
    code = (
        "import sys, os\n"
        "from pygadget2 import options\n"
        "opt = options.read_options('tests/data/Makefile.gadget2')\n"
        "cfg = options.activate(opt)\n"
        "from pygadget2 import config\n"
        "assert config is cfg and sys.modules['pygadget2.config'] is cfg\n"
        "assert cfg.PMGRID == 64 and cfg.PERIODIC is True and cfg.NOGRAVITY is False\n"
        "assert os.environ['NUMBA_CACHE_DIR'] == options.kernel_cache_dir() == cfg.NUMBA_CACHE_DIR\n"
        "assert 'numba' not in sys.modules\n"
        "assert options.activate(options.read_options('tests/data/Makefile.gadget2')) is cfg\n"
        "try:\n"
        "    options.activate(options.OptionSet())\n"
        "except RuntimeError:\n"
        "    print('refused')\n"
        "print(cfg.CONFIG_HASH, cfg.SOURCE)\n")
    result = _python(code, {})
    assert result.returncode == 0, result.stderr
    lines = result.stdout.split()
    assert lines[0] == "refused"
    directory = config_cache / lines[1]
    assert (directory / "config.py").is_file() and not (directory / "numba").exists()
    assert lines[2] == os.path.join(REPO_ROOT, "tests", "data", "Makefile.gadget2")


def test_lazy_activation_from_environment(config_cache):
    code = ("import pygadget2, sys\n"
            "assert 'pygadget2.config' not in sys.modules\n"
            "from pygadget2 import config as cfg\n"
            "print(cfg.UNEQUALSOFTENINGS, cfg.PERIODIC, sorted(cfg.DEFINED))\n")
    result = _python(code, {"PYGADGET2_OPTIONS": "Makefile.options"})
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("True False")
    result = _python(code, {"PYGADGET2_OPTIONS": ""})
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False False []"


def test_numba_cache_dir_set_when_numba_already_imported(config_cache):
    code = ("import numba\n"
            "from pygadget2 import options\n"
            "cfg = options.activate(options.OptionSet())\n"
            "assert numba.config.CACHE_DIR == cfg.NUMBA_CACHE_DIR, numba.config.CACHE_DIR\n")
    result = _python(code, {})
    assert result.returncode == 0, result.stderr


def test_check_command_line(config_cache, tmp_path):
    ok = subprocess.run([sys.executable, "-m", "pygadget2.options", "--check", "Makefile.options"],
                        capture_output=True, text=True, cwd=REPO_ROOT)
    assert ok.returncode == 0, ok.stderr
    assert "  -DUNEQUALSOFTENINGS\n" in ok.stdout
    bad = tmp_path / "Makefile"
    bad.write_text("OPT += -DPERIODIC\nOPT += -DNOSUCHFLAG\n")
    fail = subprocess.run([sys.executable, "-m", "pygadget2.options", "--check", str(bad)],
                          capture_output=True, text=True, cwd=REPO_ROOT)
    assert fail.returncode == 1
    assert "%s:2: unknown option -DNOSUCHFLAG" % bad in fail.stderr


# --- one kernel cache per installation and source state (issue 7 part 1) -------------------
def _activated_dirs(options_file):
    code = ("import os\n"
            "from pygadget2 import options\n"
            "cfg = options.activate(options.read_options(%r))\n"
            "print(cfg.CONFIG_DIR)\n"
            "print(os.environ['NUMBA_CACHE_DIR'])\n" % options_file)
    result = _python(code, {})
    assert result.returncode == 0, result.stderr
    return result.stdout.splitlines()


def test_option_sets_share_one_kernel_cache(config_cache):
    galaxy_config, galaxy_kernels = _activated_dirs("Makefile.options")
    other_config, other_kernels = _activated_dirs("tests/data/Makefile.gadget2")
    assert galaxy_config != other_config
    assert galaxy_kernels == other_kernels
    assert os.path.dirname(galaxy_kernels) == str(config_cache / "kernels")
    assert os.path.basename(galaxy_kernels).startswith(pygadget2.__version__ + "-")


def _package_copy(destination):
    shutil.copytree(options.PACKAGE_DIR, destination,
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    return str(destination)


def test_kernel_cache_follows_the_sources(config_cache, tmp_path):
    installed = options.kernel_cache_dir()
    same = _package_copy(tmp_path / "same")
    assert options.kernel_cache_dir(same) == installed  # content, not location or mtime
    edited = _package_copy(tmp_path / "edited")
    with open(os.path.join(edited, "peano.py"), "a") as handle:
        handle.write("# a callee of the tree kernels changed\n")
    assert options.kernel_cache_dir(edited) != installed
    added = _package_copy(tmp_path / "added")
    open(os.path.join(added, "tools", "new_module.py"), "w").close()
    assert options.kernel_cache_dir(added) not in (installed, options.kernel_cache_dir(edited))


def test_kernel_cache_follows_version_and_toolchain(config_cache, monkeypatch):
    installed = options.kernel_cache_dir()
    other_version = options.kernel_cache_dir(version="0.1.0.post1")
    assert os.path.basename(other_version).startswith("0.1.0.post1-")
    assert other_version != installed
    real_version = options.importlib.metadata.version
    monkeypatch.setattr(options.importlib.metadata, "version",
                        lambda name: "0.0.1" if name == "numba" else real_version(name))
    assert options.kernel_cache_dir() != installed


def _referenced_names(code):
    names = set(code.co_names) | set(code.co_freevars)
    for const in code.co_consts:
        if hasattr(const, "co_names"):
            names |= _referenced_names(const)
    return names


def test_no_kernel_reads_the_configuration():
    """The shared kernel cache is right only if no compiled kernel depends on the options
    except through its arguments and closure flags (numba freezes globals into the code)."""
    import numba.core.registry

    kernels = []
    for name in sorted(f[:-3] for f in os.listdir(options.PACKAGE_DIR)
                       if f.endswith(".py") and f != "__main__.py"):
        module = importlib.import_module("pygadget2." + name)
        for attr, value in vars(module).items():
            assert not (isinstance(value, types.ModuleType) and value.__name__ == "pygadget2.config"), \
                "pygadget2.%s holds the config module as a global (%s)" % (name, attr)
            if isinstance(value, numba.core.registry.CPUDispatcher):
                kernels.append(value)
    from pygadget2 import forcetree

    walk = forcetree.walk_kernel(True, False, False, True, True, 0)
    kernels.append(walk)
    assert len(kernels) > 30
    for kernel in kernels:
        names = _referenced_names(kernel.py_func.__code__)
        assert not names & {"cfg", "config", "options"}, kernel.py_func.__qualname__
        for name in names:
            value = kernel.py_func.__globals__.get(name)
            assert not (isinstance(value, types.ModuleType) and value.__name__ in (
                "pygadget2.config", "pygadget2.options")), (kernel.py_func.__qualname__, name)
    cells = [cell.cell_contents for cell in walk.py_func.__closure__ or ()]
    assert cells and all(type(value) in (bool, int) for value in cells)


# --- make's conditionals (issue 7 part 7) ----------------------------------------------
SYSTYPE_BLOCKS = """\
OPT += -DPEANOHILBERT
CC = mpicc
SYSTYPE="Opteron"
#SYSTYPE="MPA"
ifeq ($(SYSTYPE),"MPA")
CC = mpicc
OPT += -DPERIODIC
endif
ifeq ($(SYSTYPE),"Opteron")
OPT += -DWALLCLOCK
ifneq ($(CC),icc)
OPT += -DLONGIDS
else
OPT += -DDOUBLEPRECISION
endif
else ifeq ($(SYSTYPE),"Opteron")
OPT += -DNOGRAVITY
else
OPT += -DNOTREERND
endif
"""


@pytest.mark.parametrize("text,expected", [
    (SYSTYPE_BLOCKS, {"PEANOHILBERT", "WALLCLOCK", "LONGIDS"}),
    (SYSTYPE_BLOCKS.replace('SYSTYPE="Opteron"\n', 'SYSTYPE = "MPA"\n'), {"PEANOHILBERT", "PERIODIC", "NOTREERND"}),
    (SYSTYPE_BLOCKS.replace('SYSTYPE="Opteron"\n', 'SYSTYPE="MPA"\nCC = icc\n'), {"PEANOHILBERT", "PERIODIC", "NOTREERND"}),
    (SYSTYPE_BLOCKS.replace('SYSTYPE="Opteron"\n', 'SYSTYPE="Opteron"\nCC = icc\n'),
     {"PEANOHILBERT", "WALLCLOCK", "DOUBLEPRECISION"}),
    # the trailing blanks of a value count before a comment (make's rule): no block matches
    (SYSTYPE_BLOCKS.replace('SYSTYPE="Opteron"\n', 'SYSTYPE="Opteron"   # ours\n'), {"PEANOHILBERT", "NOTREERND"}),
    ("A = 1\nB := $(A)\nA = 2\nifeq ($(B),1)\nOPT += -DPERIODIC\nendif\n", {"PERIODIC"}),
    ("A = 1\nB = $(A)\nA = 2\nifeq ($(B),1)\nOPT += -DPERIODIC\nendif\n", set()),
    ("A ?= 1\nA ?= 2\nA += 3\nifeq ($(A),1 3)\nOPT += -DLONGIDS\nendif\n", {"LONGIDS"}),
    ("X = yes\nifdef X\nOPT += -DLONGIDS\nendif\nE =\nifndef E\nOPT += -DWALLCLOCK\nendif\n",
     {"LONGIDS", "WALLCLOCK"}),
    ("ifeq 'a' \"a\"\nOPT += -DLONGIDS\nendif\nifneq (a, a)\nOPT += -DPERIODIC\nendif\n", {"LONGIDS"}),
    ("FLAGS = -DLONGIDS\nOPT += $(FLAGS) ${MORE}\nMORE = -DWALLCLOCK\n", {"LONGIDS", "WALLCLOCK"}),
    ("X = -DLONGIDS\nOPT = $(X)\nX = -DPERIODIC\n", {"PERIODIC"}),  # recursive: expanded when used
    ("X = -DLONGIDS\nOPT := $(X)\nX = -DPERIODIC\nOPT += $(X)\n", {"LONGIDS", "PERIODIC"}),  # simple
    ("ifeq (1,2)\nifeq ($(shell hostname),x)\nOPT += -DPERIODIC\nendif\nelse\nOPT += -DLONGIDS\nendif\n",
     {"LONGIDS"}),
    ("define RECIPE\nOPT += -DPERIODIC\nendef\nall:\n\tOPT += -DNOGRAVITY\nOPT += -DLONGIDS\n", {"LONGIDS"}),
])
def test_make_conditionals(text, expected, tmp_path):
    path = tmp_path / "Makefile"
    path.write_text(text)
    assert read_options(path).defined == frozenset(expected)
    oracle = _make_oracle(path, tmp_path)
    if oracle is not None:
        assert oracle == frozenset(expected)


def _make_oracle(path, scratch):
    """The -D names GNU make itself puts into $(OPT) for `path` (None without make)."""
    if shutil.which("make") is None:
        return None
    printer = scratch / "print-opt.mk"
    printer.write_text("pygadget2-print-opt: ; @printf '%s\\n' '$(OPT)'\n")
    result = subprocess.run(["make", "-s", "-f", str(path), "-f", str(printer), "pygadget2-print-opt"],
                            capture_output=True, text=True, cwd=scratch, env={"PATH": os.environ["PATH"]})
    assert result.returncode == 0, result.stderr
    return frozenset(t[2:].split("=")[0] for t in result.stdout.split() if t.startswith("-D"))


def test_make_oracle_agrees_on_the_gadget_makefiles(tmp_path):
    for path in (PRISTINE, os.path.join(DATA, "Makefile.gadget2")):
        oracle = _make_oracle(pathlib.Path(path), tmp_path)
        if oracle is None:
            pytest.skip("make not installed")
        assert oracle == read_options(path).defined, path


@pytest.mark.parametrize("text,line,fragment", [
    ("ifeq (PMGRID,$(findstring PMGRID,$(OPT)))\nOPT += -DASMTH=2\nendif\n", 2,
     "OPT line inside the conditional of line 1, which pygadget2 cannot decide (it calls the make "
     "function $(findstring ...))"),
    ("ifeq ($(SYSTYPE),\"MPA\")\nOPT += -DPERIODIC\nendif\n", 2,
     "SYSTYPE is not set in this file (make would take it from the environment"),
    ("ifdef USE_HDF5\nelse\nOPT += -DLONGIDS\nendif\n", 3, "USE_HDF5 is not set in this file"),
    ("ifeq ($(findstring x,y),)\nSYSTYPE = a\nendif\nifeq ($(SYSTYPE),a)\nOPT += -DPERIODIC\nendif\n",
     5, "SYSTYPE is set inside the conditional of line 1"),
    ("OPT += $(EXTRA_FLAGS)\n", 1, "cannot expand this OPT value: EXTRA_FLAGS is not set in this file"),
    ("OPT += -DPERIODIC\nifeq (a,a)\nOPT += -DLONGIDS\n", 2, "missing endif for this conditional"),
    ("endif\n", 1, "endif without a conditional"),
    ("OPT != echo -DPERIODIC\n", 1, "OPT is set by the shell (!=)"),
    ("OPT = -DLONGIDS\nOPT = $(OPT) -DPERIODIC\n", 2, "OPT refers to itself"),
    ("include Makefile.systype\nOPT += -DPERIODIC\n", 1, "pygadget2 reads only this file"),
    ("ifeq (a,b\nOPT += -DPERIODIC\nendif\n", 1, "invalid syntax in conditional"),
])
def test_undecidable_makefiles_are_refused(text, line, fragment, tmp_path):
    path = tmp_path / "Makefile"
    path.write_text(text)
    with pytest.raises(OptionsError) as err:
        read_options(path)
    assert any(p.startswith("%s:%d: " % (path, line)) and fragment in p for p in err.value.problems), \
        err.value.problems


def test_functions_without_opt_lines_do_not_matter():
    text = ("OPT += -DLONGIDS\nifneq (HAVE_HDF5,$(findstring HAVE_HDF5,$(OPT)))\nHDF5LIB =\nendif\n"
            "ifeq ($(UNSET),x)\nCC = icc\nendif\n")
    assert parse_options(text, "x").defined == {"LONGIDS"}


# --- C's integer types in -D values (issue 7 part 7) ----------------------------------
@pytest.mark.parametrize("value,fragment", [
    ("(1<<64)", "1 << 64: shift count 64 is not in 0..31, the width of int (undefined in C)"),
    ("1<<31", "1 << 31 = 2147483648 overflows int (undefined in C)"),
    ("1L<<64", "shift count 64 is not in 0..63, the width of long"),
    ("1<<-1", "shift count -1 is not in 0..31"),
    ("-1<<2", "left shift of a negative value"),
    ("2147483647+1", "overflows int"),
    ("(0-2147483647-1)/-1", "overflows int"),
    ("5/(2-2)", "division by zero"),
    ("0xffffffffffffffff", "= 18446744073709551615 does not fit in a C long (64 bits)"),
])
def test_values_c_leaves_undefined_are_refused(value, fragment, tmp_path):
    path = tmp_path / "Makefile"
    path.write_text("OPT += -DPEANOHILBERT\nOPT += -DSELECTIVE_NO_GRAVITY=%s\n" % value)
    with pytest.raises(OptionsError) as err:
        read_options(path)
    assert err.value.problems == [err.value.problems[0]]
    problem = err.value.problems[0]
    assert problem.startswith("%s:2: value '%s' of -DSELECTIVE_NO_GRAVITY" % (path, value)), problem
    assert fragment in problem, problem


@pytest.mark.parametrize("value,expected", [
    ("1u<<31", 2 ** 31), ("1L<<40", 2 ** 40), ("2147483648", 2 ** 31),  # long
    ("0-1u", 2 ** 32 - 1), ("-1", -1), ("~0", -1), ("0xffffffff", 2 ** 32 - 1),
    ("-7/2", -3), ("-7%2", -1), ("(1<<5)-1", 31), ("-2147483647-1", -2 ** 31),
    ("1u-2L", -1),  # long holds every unsigned int: the result is signed
    ("1ul-2", 2 ** 64 - 1),  # unsigned long wraps (refused as a flag value: above LONG_MAX)
])
def test_c_integer_types(value, expected):
    from pygadget2 import cexpr

    assert cexpr.CExpression(value, integer=True).evaluate().value == expected


def test_floating_values_follow_c():
    from pygadget2 import cexpr

    assert parse_options("OPT += -DASMTH=3/2", "x").flags["ASMTH"] == 1.0  # int division first
    assert parse_options("OPT += -DASMTH=3/2.", "x").flags["ASMTH"] == 1.5
    assert parse_options("OPT += -DRCUT=1.1f", "x").flags["RCUT"] == float(np.float32(1.1))
    assert cexpr.CExpression("1.1f*3", integer=False).evaluate().ctype == "float"
    with pytest.raises(OptionsError, match="not a valid C expression: 1 << 40"):
        parse_options("OPT += -DFORCETEST=(1<<40)*1e-12", "x")
