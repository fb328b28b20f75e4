"""The communication layer (pygadget2/comm.py): at one rank, MPIComm answers the collectives
itself, as SerialComm does, without a message through MPI; at more ranks it asks MPI."""

import os
import subprocess
import sys

import numpy as np
import pytest

from pygadget2.comm import LOCAL_AT_ONE_RANK, MPIComm


class _World:
    """An mpi4py communicator stand-in that fails on any call but its rank and size."""

    def __init__(self, size):
        self.size = size
        self.called = []

    def Get_rank(self):
        return 0

    def Get_size(self):
        return self.size

    def __getattr__(self, name):
        def refuse(*args, **kwargs):
            self.called.append(name)
            raise AssertionError("MPI called: %s" % name)

        return refuse


def test_one_rank_answers_every_collective_without_mpi():
    world = _World(1)
    comm = MPIComm(world)
    values = np.arange(6.0)
    assert comm.allreduce_sum(3) == 3 and comm.allreduce_max(2.5) == 2.5 and comm.allreduce_min(-1) == -1
    total = comm.allreduce_sum(values)
    assert total is not values and np.array_equal(total, values)
    assert comm.reduce_sum(values) is not values
    assert comm.bcast({"a": 1}) == {"a": 1}
    assert comm.allgather(7) == [7] and comm.gather(8) == [8] and comm.alltoall([5]) == [5]
    records = np.zeros(4, [("pos", "<f4", 3), ("type", "<i4")])
    records["type"] = [1, 2, 3, 4]
    got, counts = comm.alltoallv_packed(records, [4])
    assert got is not records and np.array_equal(got, records) and list(counts) == [4]
    assert np.array_equal(comm.allgatherv_records(records)[0], records)
    assert np.array_equal(comm.alltoallv_records([records], records.dtype)[0], records)
    assert np.array_equal(comm.alltoallv_array(values, [6]), values)
    comm.barrier()
    assert world.called == []


def test_more_ranks_ask_mpi():
    world = _World(2)
    comm = MPIComm(world)
    for name in ("barrier", "allgather"):
        with pytest.raises(AssertionError):
            getattr(comm, name)(*(() if name == "barrier" else (1,)))
    assert world.called == ["Barrier", "allgather"]
    assert set(LOCAL_AT_ONE_RANK) <= set(dir(comm))


COLLECTIVES_AT_TWO_RANKS = """
import numpy as np
from pygadget2.comm import MPIComm

comm = MPIComm()
me = comm.rank
rec_dtype = np.dtype([("x", np.float32, (3,)), ("id", np.uint32)])
mine = np.zeros(4, rec_dtype)
mine["id"] = np.arange(4) + 100 * me
mine["x"][:, 1] = mine["id"]

# rank 0 keeps 1 record and sends 3; rank 1 sends 2 and keeps 2
counts = [1, 3] if me == 0 else [2, 2]
got, lengths = comm.alltoallv_packed(mine, counts)
expected = {0: ([0, 100, 101], [1, 2]), 1: ([1, 2, 3, 102, 103], [3, 2])}[me]
assert list(got["id"]) == expected[0], got["id"]
assert list(lengths) == expected[1], lengths
assert np.array_equal(got["x"][:, 1], got["id"].astype(np.float32))

# the reply, with the counts known, brings every record back where it came from
back, _ = comm.alltoallv_packed(got, lengths, counts)
assert np.array_equal(back, mine)

# rows [2j, 2j+2) of a 2-D array go to rank j
base = np.arange(8, dtype=np.float64).reshape(4, 2)
out = comm.alltoallv_array(base + 10 * me, [2, 2])
assert np.array_equal(out, np.concatenate([base[2 * me:2 * me + 2] + 10 * r for r in (0, 1)])), out

# per-rank record lists
parts = comm.alltoallv_records([mine[:1], mine[1:3]], rec_dtype)
expected = {0: [[0], [100]], 1: [[1, 2], [101, 102]]}[me]
assert [list(p["id"]) for p in parts] == expected, parts
# every rank's records, rank 0 with one, rank 1 with two
gathered = comm.allgatherv_records(mine[:me + 1])
assert [list(g["id"]) for g in gathered] == [[0], [100, 101]], gathered

# export_rounds: rank 0 exports 5 targets to rank 1 in bunches of 3 (two rounds), rank 1
# exports nothing; both ranks run both rounds
from pygadget2.comm import export_rounds

value_dtype = np.dtype([("v", np.float64)])
n_local = 5 if me == 0 else 2
flags = np.zeros((n_local, 2), np.int8)
if me == 0:
    flags[:, 1] = 1
local_values = np.arange(n_local, dtype=np.float64) + 1
sums = local_values.copy()
seen = []

def make_payload(k):
    rec = np.zeros(k.shape[0], value_dtype)
    rec["v"] = local_values[k]
    return rec

def evaluate_imported(records):
    seen.append(records.shape[0])
    out = np.zeros(records.shape[0], value_dtype)
    out["v"] = records["v"] * 10
    return out

def add_result(k, res):
    sums[k] += res["v"]

assert export_rounds(comm, flags, 5, make_payload, evaluate_imported, add_result) == (2, 5 if me == 0 else 0)
assert list(sums) == ([11.0, 22.0, 33.0, 44.0, 55.0] if me == 0 else [1.0, 2.0]), sums
assert seen == ([0, 0] if me == 0 else [3, 2]), seen
nothing = np.zeros((n_local, 2), np.int8)
assert export_rounds(comm, nothing, 5, make_payload, evaluate_imported, add_result) == (1, 0)
assert seen[2:] == [0]  # one round with nothing to send, as GADGET-2's loop (iter= 1)
no_targets = np.zeros((0, 2), np.int8)
assert export_rounds(comm, no_targets, 5, make_payload, evaluate_imported, add_result) == (0, 0)
assert len(seen) == 3  # no round at all

import sys
open(sys.argv[1] + "/ok%d" % me, "w").close()
"""


def test_array_collectives_at_two_ranks(tmp_path):
    """alltoallv_packed (with and without known counts), alltoallv_array, alltoallv_records
    and allgatherv_records deliver every record to its rank, in rank order, at 2 real ranks; the
    export rounds run as many rounds on every rank as the rank with the most bunches."""
    mpiexec = os.path.join(os.path.dirname(sys.executable), "mpiexec")
    if not os.path.exists(mpiexec):
        pytest.skip("no mpiexec beside the interpreter (pip install mpich)")
    script = tmp_path / "collectives.py"
    script.write_text(COLLECTIVES_AT_TWO_RANKS)
    result = subprocess.run([mpiexec, "-n", "2", sys.executable, str(script), str(tmp_path)], capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert (tmp_path / "ok0").exists() and (tmp_path / "ok1").exists()
