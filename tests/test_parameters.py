"""The GADGET-2 parameter-file parser (pygadget2/parameters.py; spec parameters.md §3-§5,
options.md §4 items 2-6), against GADGET-2's own files in the reference runs."""

import io
import json
import math
import os
import shutil
import types

import pytest

from conftest import ref_runs
from pygadget2 import options
from pygadget2.endrun import EndRun
from pygadget2.parameters import copy_usedvalues, TAGS, c_atof, c_atoi, read_parameter_file


def cfg_of(option_set):
    """The generated config module's namespace, without activating it in this process."""
    namespace = {}
    exec(compile(options.module_text(option_set), "config.py", "exec"), namespace)
    return types.SimpleNamespace(**namespace)


NO_OPTIONS = cfg_of(options.OptionSet())
PERIODIC = cfg_of(options.parse_options("OPT += -DPERIODIC", "t"))


def _param_name(run):
    return next(n for n in os.listdir(run) if n.endswith(".param"))


@pytest.mark.parametrize("run", ref_runs(), ids=os.path.basename)
def test_usedvalues_identical_to_gadget2(run, tmp_path, monkeypatch):
    name = _param_name(run)
    shutil.copy(os.path.join(run, name), tmp_path / name)
    shutil.copy(os.path.join(run, "outputs.txt"), tmp_path / "outputs.txt")
    (tmp_path / "output").mkdir()
    monkeypatch.chdir(tmp_path)
    cfg = cfg_of(options.read_options(os.path.join(run, "Makefile.options")))
    ntask = json.load(open(os.path.join(run, "run.json")))["np"]
    out, err = io.StringIO(), io.StringIO()
    params = read_parameter_file(name, ntask, cfg, out=out, err=err)
    assert (tmp_path / (name + "-usedvalues")).read_bytes() == \
        open(os.path.join(run, name + "-usedvalues"), "rb").read()
    assert not (tmp_path / "output" / "parameters-usedvalues").exists()  # begrun copies it later
    copy_usedvalues(name, params)
    assert (tmp_path / "output" / "parameters-usedvalues").read_bytes() == \
        open(os.path.join(run, "output", "parameters-usedvalues"), "rb").read()
    assert params.OutputDir.endswith("/")
    stdout = open(os.path.join(run, "stdout.txt")).read()
    if params.OutputListOn:
        assert out.getvalue() in stdout and out.getvalue().startswith("\nfound ")
        assert params.OutputListLength == len(params.OutputListTimes) > 0
    else:
        assert out.getvalue() == "" and params.OutputListTimes == []


def _good_param_text(**override):
    """A complete parameter file (all 65 tags) with small values."""
    values = {tag: ("x" if kind == "S" else "1") for tag, kind in TAGS}
    values.update(OutputDir="out", PeriodicBoundariesOn="0", OutputListOn="0",
                  TypeOfTimestepCriterion="0", NumFilesWrittenInParallel="1")
    values.update(override)
    return "".join("%s %s\n" % (tag, values[tag]) for tag, _ in TAGS if values[tag] is not None)


def _parse(tmp_path, text, ntask=1, cfg=NO_OPTIONS, name="run.param"):
    path = tmp_path / name
    path.write_bytes(text.encode("latin-1") if isinstance(text, str) else text)
    (tmp_path / "out").mkdir(exist_ok=True)
    out, err = io.StringIO(), io.StringIO()
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        try:
            params = read_parameter_file(name, ntask, cfg, out=out, err=err)
            return params, None, out.getvalue(), err.getvalue()
        except EndRun as stop:
            return None, stop, out.getvalue(), err.getvalue()
    finally:
        os.chdir(cwd)


def test_good_file(tmp_path, monkeypatch):
    params, stop, out, err = _parse(tmp_path, _good_param_text(TimeMax="3.5"))
    assert stop is None and out == "" and err == ""
    assert params.TimeMax == 3.5 and params.OutputDir == "out/" and params.BufferSize == 1
    used = (tmp_path / "run.param-usedvalues").read_text().splitlines()
    assert len(used) == 65 and used[0] == "InitCondFile" + " " * 23 + "x"
    monkeypatch.chdir(tmp_path)
    copy_usedvalues("run.param", params)
    assert (tmp_path / "out" / "parameters-usedvalues").read_bytes() == \
        (tmp_path / "run.param-usedvalues").read_bytes()


def test_missing_tag(tmp_path):
    _, stop, _, err = _parse(tmp_path, _good_param_text(TimeMax=None, BoxSize=None))
    assert stop.code == 0
    assert stop.message == (
        "Error. I miss a value for tag 'BoxSize' in parameter file 'run.param'.\n"
        "Error. I miss a value for tag 'TimeMax' in parameter file 'run.param'.\n")
    assert "run.param: 2 of the 65 required tags missing: BoxSize TimeMax" in err
    # GADGET-2 copies the usedvalues file into OutputDir even when errors were found (and so
    # overwrites the copy of the last good run); pygadget2 writes only the one beside the file
    assert (tmp_path / "run.param-usedvalues").exists()
    assert not (tmp_path / "out" / "parameters-usedvalues").exists()


def test_duplicated_tag(tmp_path):
    text = _good_param_text() + "TimeMax 2\n"
    _, stop, _, err = _parse(tmp_path, text)
    assert stop.code == 0
    assert stop.message == "Error in file run.param:   Tag 'TimeMax' not allowed or multiple defined.\n"
    assert "run.param:66: tag 'TimeMax' given again (first on line 22)" in err
    assert "TimeMax                            1\n" in (tmp_path / "run.param-usedvalues").read_text()


def test_unknown_tag_and_hash_comment_all_reported(tmp_path):
    text = "# a shell-style comment\n" + _good_param_text() + "TimeMaxx 2\n"
    _, stop, _, err = _parse(tmp_path, text)
    assert stop.message == ("Error in file run.param:   Tag '#' not allowed or multiple defined.\n"
                            "Error in file run.param:   Tag 'TimeMaxx' not allowed or multiple defined.\n")
    assert "run.param:1: '#' is not a comment character" in err
    assert "run.param:67: unknown tag 'TimeMaxx'; did you mean 'TimeMax'?" in err


def test_non_numeric_values_read_as_c_does(tmp_path):
    """GADGET-2 accepts them silently (atof/atoi); pygadget2 warns with file:line."""
    text = _good_param_text(TimeMax="abc", BufferSize="1.5", ICFormat="1e3", BoxSize="2.5kpc")
    params, stop, _, err = _parse(tmp_path, text)
    assert stop is None
    assert (params.TimeMax, params.BufferSize, params.ICFormat, params.BoxSize) == (0.0, 1, 1, 2.5)
    used = (tmp_path / "run.param-usedvalues").read_text()
    assert "TimeMax                            0\n" in used
    assert "BoxSize                            2.5\n" in used
    assert "run.param:22: value 'abc' of TimeMax is not a plain number; GADGET-2 (atof) reads 0" in err
    assert "run.param:60: value '1.5' of BufferSize is not an integer; GADGET-2 (atoi) reads 1" in err


def test_parser_rules(tmp_path):
    text = ("% comment line\n%TimeMax 7\n\nLonelyTag\n   \t\n"
            + _good_param_text(TimeMax="2.0   % trailing comment words", CourantFac="0.15;x"))
    params, stop, _, _ = _parse(tmp_path, text.replace("InitCondFile x", "InitCondFile\tIC\\file\r"))
    assert stop is None
    assert params.TimeMax == 2.0 and params.CourantFac == 0.15 and params.InitCondFile == "IC\\file"


def test_long_line_split_like_fgets(tmp_path):
    # 199 characters fill one fgets buffer: the rest of the line is parsed as a new line
    long_line = "OutputDir out" + " " * (199 - 13) + "Foo bar\n"
    text = _good_param_text(OutputDir=None) + long_line
    _, stop, _, err = _parse(tmp_path, text)
    assert stop.message == "Error in file run.param:   Tag 'Foo' not allowed or multiple defined.\n"
    assert "line longer than 199 characters" in err


def test_bytes_preserved_in_usedvalues(tmp_path):
    text = _good_param_text().encode().replace(b"SnapshotFileBase x", b"SnapshotFileBase sn\xe4p")
    params, stop, _, _ = _parse(tmp_path, text)
    assert stop is None
    assert b"SnapshotFileBase                   sn\xe4p\n" in (tmp_path / "run.param-usedvalues").read_bytes()


def test_string_too_long_refused(tmp_path):
    _, stop, _, err = _parse(tmp_path, _good_param_text(InitCondFile="a" * 100))
    assert stop.code == 0 and "InitCondFile has 100 characters" in err


def test_missing_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(EndRun) as info:
        read_parameter_file("nosuch.param", 1, NO_OPTIONS, out=io.StringIO(), err=io.StringIO())
    assert info.value.code == 0
    assert info.value.message == "\nParameter file nosuch.param not found.\n\n"


def test_usedvalues_not_writable(tmp_path):
    (tmp_path / "run.param-usedvalues").mkdir()
    _, stop, _, _ = _parse(tmp_path, _good_param_text())
    lines = stop.message.splitlines()
    assert lines[0] == "error opening file 'run.param-usedvalues' "
    assert len(lines) == 66 and lines[1].startswith("Error. I miss a value for tag 'InitCondFile'")


def test_output_list(tmp_path):
    (tmp_path / "times.txt").write_text("0.5 0.25\n\n 1e-1\n0.7,0.8\n0.9\n")
    params, stop, out, err = _parse(tmp_path, _good_param_text(OutputListOn="1",
                                                                OutputListFilename="times.txt"))
    assert stop is None and out == "\nfound 4 times in output-list.\n"
    assert params.OutputListTimes == [0.5, 0.25, 0.1, 0.7]
    assert "output list ends at ',0.8'" in err
    _, stop, _, _ = _parse(tmp_path, _good_param_text(OutputListOn="1", OutputListFilename="none.txt"))
    assert stop.message == "can't read output list in file 'none.txt'\n"


@pytest.mark.parametrize("override,ntask,cfg,message", [
    ({"NumFilesWrittenInParallel": "0"}, 1, NO_OPTIONS, "NumFilesWrittenInParallel MUST be at least 1\n"),
    ({"NumFilesWrittenInParallel": "2"}, 1, NO_OPTIONS,
     "NumFilesWrittenInParallel MUST be smaller than number of processors\n"),
    ({"PeriodicBoundariesOn": "0"}, 1, PERIODIC,
     "Code was compiled with periodic boundary conditions switched on.\n"
     "You must set `PeriodicBoundariesOn=1', or recompile the code.\n"),
    ({"PeriodicBoundariesOn": "1"}, 1, NO_OPTIONS,
     "Code was compiled with periodic boundary conditions switched off.\n"
     "You must set `PeriodicBoundariesOn=0', or recompile the code.\n"),
    ({"TypeOfTimestepCriterion": "1"}, 1, NO_OPTIONS, "The specified timestep criterion\nis not valid\n"),
    ({}, 1, cfg_of(options.parse_options("OPT += -DLONG_Z=0.2", "t")),
     "Code was compiled with LONG_X/Y/Z, but not with NOGRAVITY.\n"
     "Stretched periodic boxes are not implemented for gravity yet.\n"),
])
def test_startup_checks(tmp_path, override, ntask, cfg, message):
    _, stop, _, err = _parse(tmp_path, _good_param_text(**override), ntask=ntask, cfg=cfg)
    assert stop.code == 0 and stop.message == message
    assert err.startswith("run.param")


def test_startup_checks_in_gadget_order_all_noted(tmp_path):
    text = _good_param_text(NumFilesWrittenInParallel="3", TypeOfTimestepCriterion="2")
    _, stop, _, err = _parse(tmp_path, text, ntask=2)
    assert stop.message.startswith("NumFilesWrittenInParallel MUST be smaller")
    assert "run.param:43: NumFilesWrittenInParallel 3 > 2" in err
    assert "run.param:45: TypeOfTimestepCriterion must be 0" in err
    params, stop, _, _ = _parse(tmp_path, _good_param_text(PeriodicBoundariesOn="2",
                                                            TypeOfTimestepCriterion="-1"))
    assert stop is None  # values other than 0/1 and negative criteria pass (as in GADGET-2)


@pytest.mark.parametrize("text,value", [
    (b"1e3", 1000.0), (b"1.5x", 1.5), (b"abc", 0.0), (b"-.5e-1", -0.05), (b"1e", 1.0),
    (b"0x1.8p1", 3.0), (b"inf", math.inf), (b"-Infinity", -math.inf), (b"+7.", 7.0)])
def test_c_atof(text, value):
    assert c_atof(text) == value


def test_c_atof_nan_sign():
    assert math.isnan(c_atof(b"nan")) and math.copysign(1, c_atof(b"-nan")) < 0


@pytest.mark.parametrize("text,value", [
    (b"1.5", 1), (b"1e3", 1), (b"-12abc", -12), (b"x", 0), (b"+3", 3),
    (b"4294967297", 1), (b"2147483648", -2147483648), (b"99999999999999999999", -1)])
def test_c_atoi(text, value):
    assert c_atoi(text) == value


def test_with_values_replaces_tags_and_names_missing_ones():
    from pygadget2.parameters import with_values

    text = "% comment TimeMax\nTimeMax   3.0   % end\nTimeBegin 0.0\n\nOutputDir out/\n"
    out = with_values(text, {"TimeMax": "0.5", "OutputDir": "o2/"}, width=10)
    assert out.splitlines() == ["% comment TimeMax", "TimeMax    0.5", "TimeBegin 0.0", "", "OutputDir  o2/"]
    with pytest.raises(KeyError, match="SofteningGas"):
        with_values(text, {"SofteningGas": "1"})
