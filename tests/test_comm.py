"""The communication layer (pygadget2/comm.py): at one rank, MPIComm answers the collectives
itself, as SerialComm does, without a message through MPI; at more ranks it asks MPI."""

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
