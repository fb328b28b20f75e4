"""The one communication layer (spec: algorithms.md §11; architecture.md rule 2).

Every physics module that needs another rank's data asks a :class:`Comm` for it; nothing else
in pygadget2 touches `mpi4py`.  GADGET-2 talks to `MPI_COMM_WORLD` from every file; here the
drivers get a `Comm` from the run object and the kernels never see one.

Two implementations with the same methods:

* :class:`MPIComm` wraps an mpi4py communicator (used by the command line, also with one rank);
* :class:`SerialComm` is the single-process stand-in for tools and unit tests, so that reading a
  snapshot or testing a kernel does not initialise MPI.

Besides the reductions, the layer offers the two patterns GADGET-2's physics is built from:

* :meth:`Comm.sendrecv_records` – a pairwise exchange with one partner (the domain
  decomposition's particle exchange, in GADGET-2's partner order); :meth:`Comm.sendrecv_array`
  the same for plain arrays (the PM mesh patches and slabs), :meth:`Comm.alltoallv_array` the
  all-to-all of array slices (the slab transposes of the parallel FFT);
* :func:`export_rounds` – GADGET-2's export/import scheme of the tree walks (`gravtree.c`,
  `potential.c`, `density.c`, `hydra.c`): targets whose walk touched another rank's domain
  are sent there in bunches limited by the communication buffer, walked there, and the
  results come back and are added in GADGET-2's hypercube order (`rank ^ 1`, `rank ^ 2`, ...),
  so that the sums have GADGET-2's bits.  The physics supplies what is sent, how an imported
  target is evaluated and how a result is added; one rank takes the same path with nothing to
  send.

Records are numpy structured arrays; they travel as bytes.  Reductions over numpy arrays
return new arrays; scalar reductions return Python scalars.
"""

import sys

import numba
import numpy as np


def hypercube_partners(rank: int, size: int):
    """GADGET-2's partner order `rank ^ ngrp` for ngrp = 1 .. 2^PTask - 1 (partners < size)."""
    ptask = 0
    while (1 << ptask) < size:
        ptask += 1
    return [rank ^ ngrp for ngrp in range(1, 1 << ptask) if (rank ^ ngrp) < size]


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

    def allgather_array(self, array):
        return np.array(array, copy=True)[None]

    def gather(self, obj, root=0):
        return [obj]

    def alltoall(self, objs):
        return list(objs)

    def alltoallv_array(self, array, send_counts, out=None):
        """Send `array[start_j:start_j+send_counts[j]]` to rank j; returns what arrived, in rank
        order (into `out[:received]` if given: a buffer kept by the caller)."""
        if out is None:
            return np.array(array, copy=True)
        got = out[:array.shape[0]]
        got[...] = array
        return got

    def allgatherv_records(self, records):
        return [np.array(records, copy=True)]

    def alltoallv_records(self, per_rank, template):
        return [np.array(per_rank[0], copy=True)]

    def alltoall_counts(self, send_counts):
        return np.array(send_counts, np.int64)

    def alltoallv_packed(self, records, send_counts, recv_counts=None):
        return np.array(records, copy=True), np.asarray(send_counts, np.int64).copy()

    def sendrecv_records(self, records, partner, template):
        raise RuntimeError("SerialComm has no partner to exchange with")

    def sendrecv_array(self, array, partner, buffers=None):
        raise RuntimeError("SerialComm has no partner to exchange with")

    def abort(self, code):
        sys.stdout.flush()
        raise SystemExit(code & 255)


LOCAL_AT_ONE_RANK = ("barrier", "bcast", "allreduce_sum", "allreduce_max", "allreduce_min", "reduce_sum",
                     "allgather", "allgather_array", "gather", "alltoall", "alltoallv_array", "allgatherv_records",
                     "alltoallv_records", "alltoallv_packed", "alltoall_counts")


class MPIComm:
    """A thin wrapper around an mpi4py communicator (COMM_WORLD by default)."""

    def __init__(self, comm=None):
        if comm is None:
            from mpi4py import MPI

            comm = MPI.COMM_WORLD
        self._comm = comm
        self.rank = comm.Get_rank()
        self.size = comm.Get_size()
        if self.size == 1:
            self._answer_locally()

    def _answer_locally(self):
        """One rank: the collectives are SerialComm's identities (mpi4py would pickle every
        scalar through MPI: 5% of a small gas run); `abort` stays MPI's."""
        serial = SerialComm()
        for name in LOCAL_AT_ONE_RANK:
            setattr(self, name, getattr(serial, name))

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
        buffer = _scalar_buffer(value)
        if buffer is None:
            return self._comm.allreduce(value, op=mpi_op)
        result = np.empty_like(buffer)
        self._comm.Allreduce(buffer, result, op=mpi_op)  # MPI's own reduction, as GADGET-2's
        return _like_scalar(value, result)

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

    def allgather_array(self, array):
        """Every rank's `array` (one shape and dtype on all ranks), stacked in rank order: one
        buffer collective (a pickled allgather of two small arrays costs eight times as much)."""
        array = np.ascontiguousarray(array)
        out = np.empty((self.size,) + array.shape, array.dtype)
        self._comm.Allgather(array, out)
        return out

    def gather(self, obj, root=0):
        return self._comm.gather(obj, root=root)

    def alltoall(self, objs):
        return self._comm.alltoall(list(objs))

    def alltoallv_array(self, array, send_counts, out=None):
        """Send consecutive slices of `array` (first axis) to ranks 0..size-1; returns the received
        slices concatenated in rank order (in `out[:received]` if given: a buffer the caller keeps,
        so that a large receive does not fault in fresh pages every time)."""
        array = np.ascontiguousarray(array)
        send_counts = np.asarray(send_counts, dtype=np.int64)
        recv_counts = self.alltoall_counts(send_counts)
        row = int(np.prod(array.shape[1:], dtype=np.int64))
        shape = (int(recv_counts.sum()),) + array.shape[1:]
        if out is None:
            out = np.empty(shape, dtype=array.dtype)
        else:
            out = out[:shape[0]]
            assert out.shape == shape and out.dtype == array.dtype and out.flags.c_contiguous
        send, send_displ = _counts_and_displacements(send_counts, row)
        recv, recv_displ = _counts_and_displacements(recv_counts, row)
        from mpi4py import MPI

        mpitype = MPI._typedict[array.dtype.char]
        self._comm.Alltoallv([array, send, send_displ, mpitype], [out, recv, recv_displ, mpitype])
        return out

    def allgatherv_records(self, records):
        """Every rank's records (structured array, one dtype), as a list in rank order."""
        records = np.ascontiguousarray(records)
        counts = np.empty(self.size, np.int64)
        self._comm.Allgather(np.array([records.shape[0]], np.int64), counts)
        out = np.empty(int(counts.sum()), records.dtype)
        self._bytes_allgatherv(records, out, counts * records.dtype.itemsize)
        return np.split(out, np.cumsum(counts)[:-1])

    def alltoallv_records(self, per_rank, template):
        """Send `per_rank[j]` (structured arrays of `template`'s dtype) to rank j; returns the
        records received from each rank, as a list in rank order."""
        dtype = np.dtype(template)
        send_counts = np.array([len(r) for r in per_rank], np.int64)
        send = np.concatenate([np.asarray(r, dtype) for r in per_rank]) if len(per_rank) else np.zeros(0, dtype)
        out, recv_counts = self.alltoallv_packed(send, send_counts)
        return np.split(out, np.cumsum(recv_counts)[:-1])

    def alltoall_counts(self, send_counts):
        """`send_counts[j]` (an int, or a row of ints) to rank j; returns what each rank sent
        here (int64, rank order, the same shape)."""
        send = np.ascontiguousarray(send_counts, np.int64)
        recv = np.empty_like(send)
        self._comm.Alltoall(send, recv)
        return recv

    def alltoallv_packed(self, records, send_counts, recv_counts=None):
        """Send the consecutive slices of the record array `records` (`send_counts[j]` records
        for rank j, in rank order) without another copy; returns (the records received, in
        rank order, as one array; the counts received from each rank).  `recv_counts`, when
        the caller knows them (a reply to an exchange), saves the exchange of the counts."""
        if recv_counts is None:
            recv_counts = self.alltoall_counts(send_counts)
        out = np.empty(int(sum(recv_counts)), records.dtype)
        size = records.dtype.itemsize
        send, send_displ = _counts_and_displacements(send_counts, size)
        recv, recv_displ = _counts_and_displacements(recv_counts, size)
        from mpi4py import MPI

        self._comm.Alltoallv([_as_bytes(records), send, send_displ, MPI.BYTE],
                             [_as_bytes(out), recv, recv_displ, MPI.BYTE])
        return out, np.asarray(recv_counts, np.int64)

    def sendrecv_records(self, records, partner, template):
        """Send `records` to `partner` and receive what it sends (one pairwise exchange)."""
        dtype = np.dtype(template)
        records = np.ascontiguousarray(records, dtype)
        count = self._comm.sendrecv(records.shape[0], dest=partner, source=partner)
        out = np.empty(count, dtype)
        from mpi4py import MPI

        self._comm.Sendrecv([_as_bytes(records), MPI.BYTE], dest=partner, recvbuf=[_as_bytes(out), MPI.BYTE],
                            source=partner)
        return out

    def sendrecv_array(self, array, partner, buffers=None):
        """Send the numpy array `array` to `partner` and receive the array it sends (same
        dtype, flattened): one pairwise exchange of mesh data (the PM slab transfers).  With
        `buffers` (a pm_mesh.MeshBuffers) it is received into their kept "recv" buffer."""
        array = np.ascontiguousarray(array)
        count = self._comm.sendrecv(int(array.size), dest=partner, source=partner)
        out = np.empty(count, array.dtype) if buffers is None else buffers.empty("recv", (count,), array.dtype)
        from mpi4py import MPI

        self._comm.Sendrecv([_as_bytes(array), MPI.BYTE], dest=partner, recvbuf=[_as_bytes(out), MPI.BYTE],
                            source=partner)
        return out

    def send_array(self, array, dest):
        """Send the bytes of `array` to rank `dest` (received there by :meth:`recv_array`, in
        the order sent)."""
        from mpi4py import MPI

        self._comm.Send([_as_bytes(array), MPI.BYTE], dest=dest)

    def recv_array(self, nbytes, source):
        """The next `nbytes` bytes sent by rank `source` (:meth:`send_array`), as uint8."""
        from mpi4py import MPI

        out = np.empty(int(nbytes), np.uint8)
        self._comm.Recv([out, MPI.BYTE], source=source)
        return out

    def _bytes_allgatherv(self, send, out, byte_counts):
        from mpi4py import MPI

        counts, displ = _counts_and_displacements(byte_counts, 1)
        self._comm.Allgatherv([_as_bytes(send), MPI.BYTE], [_as_bytes(out), counts, displ, MPI.BYTE])

    def abort(self, code):
        sys.stdout.flush()
        sys.stderr.flush()
        self._comm.Abort(code)


def _scalar_buffer(value):
    """A one-element array for a Python or numpy int/float (a buffer collective, not a pickle:
    a few microseconds less per call, and MPI's own reduction as GADGET-2's); None otherwise."""
    if isinstance(value, np.generic) and value.dtype.kind in "iuf":
        return np.asarray(value).reshape(1)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    if isinstance(value, float):
        return np.array([value], np.float64)
    if -2**63 <= value < 2**63:
        return np.array([value], np.int64)
    return None


def _like_scalar(value, result):
    """result[0] as the type of `value` (int stays int, float float, a numpy scalar its dtype)."""
    if isinstance(value, np.generic):
        return result[0]
    return type(value)(result[0])


def _as_bytes(array):
    return np.ascontiguousarray(array).view(np.uint8).reshape(-1)


def _counts_and_displacements(counts, unit):
    """MPI's (counts, displacements) for `counts` items of `unit` elements each, as lists of
    ints: for a few ranks, numpy's cost per call would exceed that of the message."""
    scaled = [int(c) * unit for c in counts]
    displ = [0] * len(scaled)
    for k in range(1, len(scaled)):
        displ[k] = displ[k - 1] + scaled[k - 1]
    return scaled, displ


def _copy(value):
    return value.copy() if isinstance(value, np.ndarray) else value


# --------------------------------------------------------------------------------------------
# GADGET-2's export/import rounds of the tree walks
# --------------------------------------------------------------------------------------------

def export_list(export_flags):
    """(target index, task) of every export, in GADGET-2's order: targets in walk order, the
    tasks of one target ascending (the `for(j = 0; j < NTask; j++) if(Exportflag[j])` loop)."""
    targets, tasks = np.nonzero(export_flags)
    return targets.astype(np.int64, copy=False), tasks.astype(np.int64, copy=False)


def bunch_bounds(export_targets, n_targets, bunch_size, ntask):
    """The target ranges [start, end) of GADGET-2's bunches: a bunch takes targets in order
    while fewer than `bunch_size - NTask` exports have been collected before the next one.
    `export_targets`: the target of each export, ascending (:func:`export_list`).

    Returns a list of (target start, target end, export start, export end)."""
    targets = np.ascontiguousarray(export_targets, np.int64)
    return [tuple(int(x) for x in row) for row in _bunch_bounds(targets, int(n_targets), int(bunch_size - ntask))]


@numba.njit(cache=True)
def _bunch_bounds(targets, n, limit):
    """GADGET-2's loop `while (nexport < limit) take the next target` read off the sorted
    export list (no array over all targets): a bunch that reaches the limit ends after the
    target of its limit-th export, with every export of that target; otherwise at the last
    target (so a bunch without exports follows a full one that ended before the last target)."""
    total = targets.shape[0]
    out = np.zeros((total // max(limit, 1) + 2, 4), np.int64)
    nb = 0
    start = 0
    e0 = 0
    while start < n:
        if limit > 0 and e0 + limit - 1 < total:
            last = targets[e0 + limit - 1]
            end = last + 1
            e1 = e0 + limit
            while e1 < total and targets[e1] == last:
                e1 += 1
        else:
            end = n
            e1 = total
        out[nb, 0] = start
        out[nb, 1] = end
        out[nb, 2] = e0
        out[nb, 3] = e1
        nb += 1
        start = end
        e0 = e1
    return out[:nb]


def _bunch_by_task(bounds, targets, tasks, r, size):
    """The local targets of bunch `r` (none past this rank's last bunch), one array per rank."""
    if r < len(bounds):
        e0, e1 = bounds[r][2], bounds[r][3]
        bunch_targets, bunch_tasks = targets[e0:e1], tasks[e0:e1]
    else:
        bunch_targets = bunch_tasks = np.zeros(0, np.int64)
    return [bunch_targets[bunch_tasks == j] for j in range(size)]


def export_rounds(comm, export_flags, bunch_size, make_payload, evaluate_imported, add_result):
    """GADGET-2's bunch loop for one walk whose local part is done (its export flags known).

    * `export_flags` (m, NTask): which local targets must also be walked on which rank;
    * `make_payload(targets)` -> records sent for those local target indices;
    * `evaluate_imported(records)` -> result records, one per imported record (mode 1 walk);
    * `add_result(targets, results)` adds results to local targets; it is called once per
      partner, in hypercube order, so that every target sums its contributions in GADGET-2's
      order (own rank first, then `rank ^ 1`, `rank ^ 2`, ...).

    Every rank runs the same number of rounds (the largest number of bunches of any rank);
    returns (rounds, number of exports of this rank)."""
    size = comm.size
    targets, tasks = export_list(export_flags)
    if size == 1:
        return (1 if export_flags.shape[0] else 0), 0
    bounds = bunch_bounds(targets, export_flags.shape[0], bunch_size, size)
    order = hypercube_partners(comm.rank, size)
    by_task = _bunch_by_task(bounds, targets, tasks, 0, size)
    lengths_out = [len(t) for t in by_task]
    # the first exchange of the counts carries each rank's number of bunches as well (GADGET-2's
    # loop runs until every rank is done: the largest number of bunches)
    both = comm.alltoall_counts(np.array([[n, len(bounds)] for n in lengths_out], np.int64))
    rounds = int(both[:, 1].max())
    recv_counts = both[:, 0]
    for r in range(rounds):
        if r > 0:
            by_task = _bunch_by_task(bounds, targets, tasks, r, size)
            lengths_out = [len(t) for t in by_task]
            recv_counts = None
        payload = make_payload(np.concatenate(by_task))
        # one record array per direction, no copies beyond MPI's buffers: every bunch array
        # is gone before the next one is made
        imported, lengths = comm.alltoallv_packed(payload, lengths_out, recv_counts)
        payload = None
        box = [imported]
        imported = None
        results = evaluate_imported(box.pop())  # the callee holds the only reference (may free it early)
        returned, _ = comm.alltoallv_packed(results, lengths, lengths_out)
        results = None
        returned = np.split(returned, np.cumsum(lengths_out)[:-1])
        for partner in order:
            if len(by_task[partner]):
                add_result(by_task[partner], returned[partner])
    return rounds, int(targets.size)
