"""ICs and parameters that GADGET-2 runs into nonsense or a crash (and pygadget2 into a Python
traceback) end the run at read time, before anything is allocated or written, with a message
naming the file and the field or tag (issue 7 part 7)."""

import math
import os

import h5py
import numpy as np
import pytest

from pygadget2 import read_ic, snapformat as sf
from pygadget2.endrun import EndRun
from small_ics import small_snapshot, write_small_ic
from test_io_read_ic import make_run
from test_parameters import _good_param_text, _parse


def _refusal(run, path):
    with pytest.raises(EndRun) as err:
        read_ic.read_ic(run, str(path))
    return err.value


@pytest.mark.parametrize("begin,tmax", [(0.0, 0.0), (1.0, 0.5), (0.0, math.nan), (0.0, math.inf)])
def test_time_span_must_be_positive_and_finite(tmp_path, begin, tmax):
    (path,) = write_small_ic(tmp_path / "ic")
    run = make_run(time_begin=begin, time_max=tmax)
    run.params.tag_lines.update(TimeBegin=21, TimeMax=22)
    stop = _refusal(run, path)
    assert stop.code == 1 and stop.message.startswith("pygadget2: TimeMax (test.param:22) = ")
    assert "later than TimeBegin (test.param:21)" in stop.message and "error 818" in stop.message
    assert run.P is None


def test_non_numeric_time_max_is_read_as_atof_does_then_refused(tmp_path, capsys):
    params, stop, _, err = _parse(tmp_path, _good_param_text(TimeBegin="0", TimeMax="abc"))
    assert stop is None and "value 'abc' of TimeMax is not a plain number; GADGET-2 (atof) reads 0" in err
    (path,) = write_small_ic(tmp_path / "ic")
    run = make_run()
    run.params = params
    params.ICFormat, params.ComovingIntegrationOn = 1, 0
    stop = _refusal(run, path)
    assert stop.message.startswith("pygadget2: TimeMax (run.param:22) = 0 must be a finite time later than "
                                   "TimeBegin (run.param:21) = 0")


def test_comoving_start_must_be_a_positive_scale_factor(tmp_path):
    (path,) = write_small_ic(tmp_path / "ic")
    stop = _refusal(make_run(time_begin=0.0, time_max=1.0, comoving=1), path)
    assert "with ComovingIntegrationOn the start is a scale factor" in stop.message


def test_restart_flag_2_compares_with_the_snapshot_time(tmp_path):
    snap = small_snapshot()
    snap.header["time"] = 2.0
    snap.header_raw = snap.file_headers[0] = snap.header.tobytes()
    (path,) = sf.write_snapshot(snap, tmp_path / "snapshot_004")
    stop = _refusal(make_run(restart_flag=2, time_begin=0.0, time_max=1.5), path)
    assert "later than the time 2 of the snapshot '%s' (header field time)" % path in stop.message
    read_ic.read_ic(make_run(restart_flag=2, time_begin=0.0, time_max=2.5), str(path))  # reads


def test_all_masses_zero(tmp_path):
    (path,) = write_small_ic(tmp_path / "ic", n=16, mass_block=np.zeros(16))
    stop = _refusal(make_run(), path)
    assert stop.code == 1 and stop.message.startswith(
        "pygadget2: initial conditions '%s': all 16 particle masses are zero" % path)
    # some massless particles are fine (GADGET-2 runs them)
    (path,) = write_small_ic(tmp_path / "ic2", n=16, mass_block=np.r_[np.zeros(8), np.ones(8)])
    read_ic.read_ic(make_run(), str(path))


def test_a_node_of_massless_particles_gives_nan_as_in_c():
    """GADGET-2 runs partly massless ICs: the kick of a node of zero mass divides 0 by 0 (NaN in C,
    harmless there); the numba kernel follows C instead of raising ZeroDivisionError."""
    from pygadget2 import forcetree

    vs = np.zeros((1, 3), np.float32)
    forcetree.kick_nodes_kernel(1, np.zeros((1, 8), np.float32), np.full((1, 4), -1, np.int32), vs,
                                np.array([1], np.int32), np.array([0]), np.ones((1, 3)), np.zeros(1, np.float32))
    assert np.isnan(vs).all()


@pytest.mark.parametrize("n", [1, 12])
def test_all_particles_at_one_point(tmp_path, n):
    snap = small_snapshot(n=n)
    snap.data["POS"][1][:] = [0.5, -2.0, 3.0]
    (path,) = sf.write_snapshot(snap, tmp_path / "ic")
    stop = _refusal(make_run(), path)
    assert stop.message.startswith("pygadget2: initial conditions '%s': all %d particles are at one point "
                                   "(0.5, -2, 3) (POS block): the particle distribution has zero extent" % (path, n))


def test_non_finite_values(tmp_path):
    snap = small_snapshot(n=10)
    snap.data["VEL"][1][6, 2] = np.inf
    (path,) = sf.write_snapshot(snap, tmp_path / "ic")
    stop = _refusal(make_run(), path)
    assert stop.message.startswith("pygadget2: file '%s', block VEL: 1 of the type-1 particles have non-finite "
                                   "values (NaN or inf), the first of them particle 6 of type 1" % path)


def test_truncated_hdf5_ic(tmp_path):
    (path,) = write_small_ic(tmp_path / "ic", fmt=3)
    data = open(path, "rb").read()
    open(path, "wb").write(data[:len(data) // 2])
    stop = _refusal(make_run(ic_format=3), str(tmp_path / "ic"))
    assert stop.message.startswith("pygadget2: file '%s': HDF5 cannot open the file:" % path)
    assert "truncated file" in stop.message


def _patch_header(path, **fields):
    data = bytearray(open(path, "rb").read())
    header = np.frombuffer(bytes(data[4:260]), sf.HEADER_DTYPE)[0].copy()
    for key, value in fields.items():
        header[key] = value
    data[4:260] = header.tobytes()
    open(path, "wb").write(bytes(data))


def test_absurd_high_word_refused_before_allocation(tmp_path, capsys):
    (path,) = write_small_ic(tmp_path / "ic", n=64)
    _patch_header(path, npartTotalHighWord=[0, 256, 0, 0, 0, 0])
    run = make_run()
    stop = _refusal(run, path)
    assert stop.message == (
        "pygadget2: file '%s': the header gives 1099511627840 type-1 particles in total (npart[1] = 64 + "
        "npartTotalHighWord[1] = 256 times 2^32), but the file holds 64 (npart[1]); GADGET-2 would allocate "
        "memory and distribute the particles for the wrong total.\n" % path)
    assert run.P is None and "Allocated" not in capsys.readouterr().out


def test_absurd_high_word_in_hdf5_named_by_its_attribute(tmp_path):
    (path,) = write_small_ic(tmp_path / "ic", fmt=3)
    with h5py.File(path, "r+") as h5:
        h5["Header"].attrs["NumPart_Total_HighWord"] = np.array([0, 3, 0, 0, 0, 0], np.uint32)
    stop = _refusal(make_run(ic_format=3), tmp_path / "ic")
    assert "NumPart_ThisFile[1] = 32 + NumPart_Total_HighWord[1] = 3 times 2^32" in stop.message


def test_multi_file_totals_that_disagree_with_the_files(tmp_path):
    names = write_small_ic(tmp_path / "ic", nfiles=2, n=30)
    assert [os.path.basename(n) for n in names] == ["ic.0", "ic.1"]
    read_ic.read_ic(make_run(), str(tmp_path / "ic"))  # consistent: reads
    _patch_header(names[1], npartTotal=[0, 31, 0, 0, 0, 0])
    stop = _refusal(make_run(), tmp_path / "ic")
    assert stop.message.startswith("pygadget2: file '%s': the header gives 31 type-1 particles in total "
                                   "(npartTotal[1] = 31), but the 2 files hold 30 (npart[1] summed over the "
                                   "files)" % names[1])


@pytest.mark.parametrize("case", ["time_span", "high_word"])
def test_command_line_stops_with_a_message_and_writes_no_snapshot(tmp_path, config_cache, case):
    from test_cli import _param_file, pygadget2

    (path,) = write_small_ic(tmp_path / "ic", n=64)
    if case == "high_word":
        _patch_header(path, npartTotalHighWord=[0, 256, 0, 0, 0, 0])
    name = _param_file(tmp_path, InitCondFile="ic", TimeBegin="0", TimeMax="0" if case == "time_span" else "1",
                       PartAllocFactor="1.5", TreeAllocFactor="5", ComovingIntegrationOn="0")
    result = pygadget2([name], tmp_path)
    assert result.returncode == 1 and "Traceback" not in result.stderr
    expected = {"time_span": "pygadget2: TimeMax (run.param:22) = 0 must be a finite time later than TimeBegin",
                "high_word": "pygadget2: file 'ic': the header gives 1099511627840 type-1 particles"}[case]
    assert expected in result.stdout
    assert "endrun called with an error level of 1" in result.stdout
    assert not [f for f in os.listdir(tmp_path / "out") if f.startswith(("x_", ".x_"))]  # SnapshotFileBase x
