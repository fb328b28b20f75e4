"""The one communication layer (spec: algorithms.md §11; architecture.md rule 2).

Every physics module that needs another rank's data asks a :class:`Comm` for it; nothing else
in pygadget2 touches `mpi4py`.  GADGET-2 talks to `MPI_COMM_WORLD` from every file; here the
drivers get a `Comm` from the run object and the kernels never see one.

Two implementations with the same methods:

* :class:`MPIComm` wraps an mpi4py communicator (used by the command line, also with one rank);
* :class:`SerialComm` is the single-process stand-in for tools and unit tests, so that reading a
  snapshot or testing a kernel does not initialise MPI.

Reductions over numpy arrays return new arrays; scalar reductions return Python scalars.
"""

import sys

import numpy as np


class SerialComm:
    """One rank, no MPI: every collective is the identity."""

    rank = 0
    size = 1

    def barrier(self):
        pass

    def bcast(self, obj, root=0):
        return obj

    def allreduce_sum(self, value):
        return _copy(value)

    def allreduce_max(self, value):
        return _copy(value)

    def allreduce_min(self, value):
        return _copy(value)

    def reduce_sum(self, value, root=0):
        return _copy(value)

    def allgather(self, obj):
        return [obj]

    def gather(self, obj, root=0):
        return [obj]

    def alltoall(self, objs):
        return list(objs)

    def alltoallv_array(self, array, send_counts):
        """Send `array[start_j:start_j+send_counts[j]]` to rank j; returns what arrived, in rank order."""
        return np.array(array, copy=True)

    def abort(self, code):
        sys.stdout.flush()
        raise SystemExit(code & 255)


class MPIComm:
    """A thin wrapper around an mpi4py communicator (COMM_WORLD by default)."""

    def __init__(self, comm=None):
        if comm is None:
            from mpi4py import MPI

            comm = MPI.COMM_WORLD
        self._comm = comm
        self.rank = comm.Get_rank()
        self.size = comm.Get_size()

    def barrier(self):
        self._comm.Barrier()

    def bcast(self, obj, root=0):
        return self._comm.bcast(obj, root=root)

    def _allreduce(self, value, op):
        from mpi4py import MPI

        mpi_op = {"sum": MPI.SUM, "max": MPI.MAX, "min": MPI.MIN}[op]
        if isinstance(value, np.ndarray):
            result = np.empty_like(value)
            self._comm.Allreduce(np.ascontiguousarray(value), result, op=mpi_op)
            return result
        return self._comm.allreduce(value, op=mpi_op)

    def allreduce_sum(self, value):
        return self._allreduce(value, "sum")

    def allreduce_max(self, value):
        return self._allreduce(value, "max")

    def allreduce_min(self, value):
        return self._allreduce(value, "min")

    def reduce_sum(self, value, root=0):
        from mpi4py import MPI

        if isinstance(value, np.ndarray):
            result = np.empty_like(value) if self.rank == root else None
            self._comm.Reduce(np.ascontiguousarray(value), result, op=MPI.SUM, root=root)
            return result
        return self._comm.reduce(value, op=MPI.SUM, root=root)

    def allgather(self, obj):
        return self._comm.allgather(obj)

    def gather(self, obj, root=0):
        return self._comm.gather(obj, root=root)

    def alltoall(self, objs):
        return self._comm.alltoall(list(objs))

    def alltoallv_array(self, array, send_counts):
        """Send consecutive slices of `array` (first axis) to ranks 0..size-1; returns the received
        slices concatenated in rank order."""
        array = np.ascontiguousarray(array)
        send_counts = np.asarray(send_counts, dtype=np.int64)
        recv_counts = np.asarray(self._comm.alltoall(list(send_counts)), dtype=np.int64)
        row = int(np.prod(array.shape[1:], dtype=np.int64))
        out = np.empty((int(recv_counts.sum()),) + array.shape[1:], dtype=array.dtype)
        send_displ = np.concatenate(([0], np.cumsum(send_counts)[:-1])) * row
        recv_displ = np.concatenate(([0], np.cumsum(recv_counts)[:-1])) * row
        from mpi4py import MPI

        mpitype = MPI._typedict[array.dtype.char]
        self._comm.Alltoallv(
            [array, send_counts * row, send_displ, mpitype],
            [out, recv_counts * row, recv_displ, mpitype],
        )
        return out

    def abort(self, code):
        sys.stdout.flush()
        sys.stderr.flush()
        self._comm.Abort(code)


def _copy(value):
    return value.copy() if isinstance(value, np.ndarray) else value
