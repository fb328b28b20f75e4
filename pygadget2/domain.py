"""Domain decomposition: GADGET-2's `domain.c` (spec: algorithms.md §11 and §3.1, logs.md §7.3).

`domain_decomposition(run)` is `domain_Decomposition()`: when due (or on the first call) it
wraps positions into the box (PERIODIC), finds the particle-extent cube (`DomainLen =
1.001·max extent`, centre, corner, `DomainFac = 2^18/DomainLen`), computes the Peano-Hilbert
keys, builds the top-level tree (local split while a node holds more than
`TotNumPart/(20·NTask²)` keys, then the global split of the gathered local leaves while more
than `TotNumPart/(20·NTask)`), numbers the leaves in PH order, sums the cost per leaf, splits
the leaves into NTask contiguous segments (`domain_findSplit`, `domain_shiftSplit`), prints
GADGET's lines and, with PEANOHILBERT, puts the particles into PH order (`peano.py`).

The result is a :class:`DomainState` stored as `run.domain`; the tree build (`forcetree.py`)
uses its cube and top-level tree.  Kernels here are numba functions of arrays; MPI goes through
`run.comm`: one allgather of every rank's counts and extent, the gathered local leaves of the
top-level tree, one reduction of the work and counts per leaf, the gathered toGo table and
GADGET-2's pairwise exchange of particles in its partner order.
"""

import time
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np

from . import peano
from .allvars import (BITS_PER_DIMENSION, MAX_REAL_NUMBER, MAXTOPNODES, PEANOCELLS, REDUC_FAC,
                      TOPNODEFACTOR, Particles, SphParticles)
from .endrun import EndRun
from .logs import c_g, d09
from .peano import daughter_shifts, leaf_of_key_shift


@dataclass
class DomainState:
    """The domain cube and top-level tree of the last decomposition (GADGET's Domain* and
    TopNodes globals)."""

    corner: np.ndarray  # (3,) double
    center: np.ndarray  # (3,) double
    length: float  # DomainLen (double)
    fac: float  # DomainFac
    top_daughter: np.ndarray  # int64 (NTopnodes,)
    top_size: np.ndarray  # int64
    top_startkey: np.ndarray  # int64
    top_count: np.ndarray  # int64
    top_leaf: np.ndarray  # int64 (leaf number, -1 for internal nodes)
    n_topnodes: int
    n_topleaves: int
    domain_task: np.ndarray  # int64 (NTopleaves,) rank of each leaf
    start_list: np.ndarray  # int64 (NTask,)
    end_list: np.ndarray  # int64 (NTask,)
    my_start: int
    my_last: int
    work: Any = None  # DomainWork per leaf
    count: Any = None  # DomainCount per leaf
    # the Peano-Hilbert keys of the local particles, in their order (used only within the
    # decomposition that made them, None after it: not kept in restart files)
    keys: Any = field(default=None, metadata={"restart": "rebuilt"})


# --------------------------------------------------------------------------------------------
# kernels
# --------------------------------------------------------------------------------------------

@numba.njit(cache=True)
def box_wrap(pos, boxsize):
    """`do_box_wrapping()`: repeated add/subtract of the box size until 0 <= x < L (in FLOAT)."""
    n = pos.shape[0]
    for i in range(n):
        for k in range(3):
            while pos[i, k] < 0:
                pos[i, k] = pos[i, k] + boxsize[k]
            while pos[i, k] >= boxsize[k]:
                pos[i, k] = pos[i, k] - boxsize[k]


@numba.njit(cache=True)
def _grown(a, n, fill):
    """A copy of `a` lengthened to `n` with `fill`."""
    b = np.full(n, fill, a.dtype)
    b[:a.shape[0]] = a
    return b


@numba.njit(cache=True)
def topsplit(item_keys, item_counts, threshold, maxtopnodes, root_count):
    """Split the key range recursively into 8 (`domain_topsplit[_local]`).

    `item_keys` (sorted) are particle keys (count 1 each) for the local pass or the start keys
    of the gathered local leaves with their counts for the global pass.  A node is split while
    its count exceeds `threshold` and its size is >= 8.  Nodes are numbered as GADGET numbers
    them (8 daughters created together, then the daughters recursed depth first).
    Returns (daughter, size, startkey, count, ntopnodes) or ntopnodes = -1 if MAXTOPNODES is
    exceeded.
    """
    cap = min(maxtopnodes, 4096)  # grown by doubling up to maxtopnodes (no 6 × 1.6 MB per call)
    daughter = np.full(cap, -1, np.int64)
    size = np.zeros(cap, np.int64)
    startkey = np.zeros(cap, np.int64)
    count = np.zeros(cap, np.int64)
    pstart = np.zeros(cap, np.int64)
    blocks = np.zeros(cap, np.int64)
    size[0] = PEANOCELLS
    startkey[0] = 0
    count[0] = root_count
    pstart[0] = 0
    blocks[0] = item_keys.shape[0]
    ntop = 1
    prefix = np.zeros(item_keys.shape[0] + 1, np.int64)  # prefix[k]: the counts of items < k
    for p in range(item_keys.shape[0]):
        prefix[p + 1] = prefix[p] + item_counts[p]
    stack = np.empty(8 * 64 + 8, np.int64)
    stack[0] = 0
    nstack = 1
    while nstack > 0:
        nstack -= 1
        node = stack[nstack]
        if size[node] < 8:
            continue
        if ntop + 8 > maxtopnodes:
            return daughter, size, startkey, count, -1
        if ntop + 8 > cap:
            cap = min(2 * cap, maxtopnodes)
            daughter = _grown(daughter, cap, -1)
            size = _grown(size, cap, 0)
            startkey = _grown(startkey, cap, 0)
            count = _grown(count, cap, 0)
            pstart = _grown(pstart, cap, 0)
            blocks = _grown(blocks, cap, 0)
        daughter[node] = ntop
        sub_size = size[node] // 8
        # the items are sorted: each daughter's items are the run between two binary searches
        lo = pstart[node]
        end = pstart[node] + blocks[node]
        for i in range(8):
            sub = ntop + i
            size[sub] = sub_size
            daughter[sub] = -1
            startkey[sub] = startkey[node] + i * sub_size
            hi = end if i == 7 else lo + np.searchsorted(item_keys[lo:end], startkey[sub] + sub_size)
            pstart[sub] = lo
            blocks[sub] = hi - lo
            count[sub] = prefix[hi] - prefix[lo]
            lo = hi
        ntop += 8
        for i in range(7, -1, -1):
            sub = daughter[node] + i
            if count[sub] > threshold:
                stack[nstack] = sub
                nstack += 1
    return daughter[:ntop], size[:ntop], startkey[:ntop], count[:ntop], ntop


@numba.njit(cache=True)
def number_leaves(daughter):
    """`domain_walktoptree(0)`: leaf numbers in depth-first daughter order (= PH order)."""
    n = daughter.shape[0]
    leaf = np.full(n, -1, np.int64)
    stack = np.empty(8 * 64 + 8, np.int64)
    stack[0] = 0
    nstack = 1
    nleaves = 0
    while nstack > 0:
        nstack -= 1
        no = stack[nstack]
        if daughter[no] == -1:
            leaf[no] = nleaves
            nleaves += 1
        else:
            for i in range(7, -1, -1):
                stack[nstack] = daughter[no] + i
                nstack += 1
    return leaf, nleaves


@numba.njit(cache=True)
def sum_cost(keys, grav_cost, ti_endstep, ti_begstep, ptype, daughter, size, startkey, leaf,
             nleaves):
    """`domain_sumCost()` (local part): work, count and gas count per top-level leaf."""
    work = np.zeros(nleaves, np.float64)
    cnt = np.zeros(nleaves, np.int64)
    cnt_sph = np.zeros(nleaves, np.int64)
    shift = daughter_shifts(size)
    for n in range(keys.shape[0]):
        no = leaf_of_key_shift(keys[n], daughter, shift, size, startkey, leaf)
        cost = 1.0 + np.float64(grav_cost[n])
        if ti_endstep[n] > ti_begstep[n]:
            work[no] += cost / (ti_endstep[n] - ti_begstep[n])
        else:
            work[no] += cost
        cnt[no] += 1
        if ptype[n] == 0:
            cnt_sph[no] += 1
    return work, cnt, cnt_sph


# --------------------------------------------------------------------------------------------
# split of the leaves over the ranks
# --------------------------------------------------------------------------------------------

class _Split:
    """The split of the top-level leaves over the ranks: DomainTask, DomainStartList,
    DomainEndList and the loads (counts, gas counts) per rank, found by :meth:`find` and
    balanced by :meth:`shift` (compiled: a plain-Python loop over the leaves cost 0.2 ms of
    every decomposition)."""

    def __init__(self, ntask, nleaves, count, count_sph, maxload, maxloadsph):
        self.count = np.ascontiguousarray(count, np.int64)
        self.count_sph = np.ascontiguousarray(count_sph, np.int64)
        self.maxload = int(maxload)
        self.maxloadsph = int(maxloadsph)
        self.domain_task = np.zeros(nleaves, np.int64)
        self.start = np.zeros(ntask, np.int64)
        self.end = np.zeros(ntask, np.int64)
        self.load = np.zeros(ntask, np.int64)
        self.loadsph = np.zeros(ntask, np.int64)

    def _arrays(self):
        return (self.count, self.count_sph, self.maxload, self.maxloadsph, self.domain_task, self.start,
                self.end, self.load, self.loadsph)

    def find(self, cpustart, ncpu, first, last):
        """`domain_findSplit()`: 0 on success, -1 if no split fits the memory bounds."""
        return int(find_split(cpustart, ncpu, first, last, *self._arrays()))

    def shift(self, work, ntask, nleaves):
        """`domain_shiftSplit()`: move boundary leaves while the work balance improves; returns
        the work per rank."""
        return shift_split(np.ascontiguousarray(work, np.float64), ntask, nleaves, *self._arrays())


@numba.njit(cache=True)
def find_split(cpustart, ncpu, first, last, count, count_sph, maxload, maxloadsph, domain_task, start, end,
               load, loadsph):
    """`domain_findSplit(cpustart, ncpu, first, last)` on the split's arrays."""
    nleft = ncpu // 2
    total = 0
    sphload = 0
    for i in range(first, last + 1):
        total += count[i]
        sphload += count_sph[i]
    split = first + nleft
    load_left = 0
    for i in range(first, split):
        load_left += count[i]
    while split < last - (ncpu - nleft - 1) and split > 0:
        cur = max(np.float64(load_left // nleft), np.float64((total - load_left) // (ncpu - nleft)))
        new = max(np.float64((load_left + count[split]) // nleft),
                  np.float64((total - load_left - count[split]) // (ncpu - nleft)))
        if new <= cur:
            load_left += count[split]
            split += 1
        else:
            break
    load_left = 0
    sphload_left = 0
    for i in range(first, split):
        load_left += count[i]
        sphload_left += count_sph[i]
    if load_left > maxload * nleft or (total - load_left) > maxload * (ncpu - nleft):
        return -1
    if sphload_left > maxloadsph * nleft or (sphload - sphload_left) > maxloadsph * (ncpu - nleft):
        return -1
    ok_left = 0
    if nleft >= 2:
        ok_left = find_split(cpustart, nleft, first, split - 1, count, count_sph, maxload, maxloadsph,
                             domain_task, start, end, load, loadsph)
    ok_right = 0
    if ncpu - nleft >= 2:
        ok_right = find_split(cpustart + nleft, ncpu - nleft, split, last, count, count_sph, maxload,
                              maxloadsph, domain_task, start, end, load, loadsph)
    if ok_left != 0 or ok_right != 0:
        return -1
    if nleft == 1:
        domain_task[first:split] = cpustart
        load[cpustart] = load_left
        loadsph[cpustart] = sphload_left
        start[cpustart] = first
        end[cpustart] = split - 1
    if ncpu - nleft == 1:
        t = cpustart + nleft
        domain_task[split:last + 1] = t
        load[t] = total - load_left
        loadsph[t] = sphload - sphload_left
        start[t] = split
        end[t] = last
    return 0


@numba.njit(cache=True)
def shift_split(work, ntask, nleaves, count, count_sph, maxload, maxloadsph, domain_task, start, end, load,
                loadsph):
    """`domain_shiftSplit()` on the split's arrays; returns the work per rank."""
    lw = np.zeros(ntask, np.float64)
    for i in range(nleaves):
        lw[domain_task[i]] += work[i]
    it = 0
    while True:
        moved = 0
        for task in range(ntask - 1):
            maxw = max(lw[task], lw[task + 1])
            if lw[task] < lw[task + 1]:
                c = start[task + 1]
                newmaxw = max(lw[task] + work[c], lw[task + 1] - work[c])
                if newmaxw <= maxw and load[task] + count[c] <= maxload:
                    if loadsph[task] + count_sph[c] > maxloadsph:
                        continue
                    lw[task] += work[c]
                    lw[task + 1] -= work[c]
                    _move_leaf(c, task + 1, task, count, count_sph, load, loadsph)
                    domain_task[c] = task
                    start[task + 1] += 1
                    end[task] += 1
                    moved += 1
            else:
                c = end[task]
                newmaxw = max(lw[task] - work[c], lw[task + 1] + work[c])
                if newmaxw <= maxw and load[task + 1] + count[c] <= maxload:
                    if loadsph[task + 1] + count_sph[c] > maxloadsph:
                        continue
                    lw[task] -= work[c]
                    lw[task + 1] += work[c]
                    _move_leaf(c, task, task + 1, count, count_sph, load, loadsph)
                    domain_task[c] = task + 1
                    end[task] -= 1
                    start[task + 1] -= 1
                    moved += 1
        it += 1
        if not (moved > 0 and it < 10 * nleaves):
            break
    return lw


@numba.njit(cache=True, inline="always")
def _move_leaf(c, src, dst, count, count_sph, load, loadsph):
    load[dst] += count[c]
    loadsph[dst] += count_sph[c]
    load[src] -= count[c]
    loadsph[src] -= count_sph[c]


# --------------------------------------------------------------------------------------------
# driver
# --------------------------------------------------------------------------------------------

@numba.njit(cache=True)
def _extent(pos):
    """Per-axis minimum and maximum of `pos` (n,3) as doubles (±MAX_REAL_NUMBER if empty)."""
    xmin = np.full(3, MAX_REAL_NUMBER)
    xmax = np.full(3, -MAX_REAL_NUMBER)
    for i in range(pos.shape[0]):
        for j in range(3):
            x = np.float64(pos[i, j])
            if xmin[j] > x:
                xmin[j] = x
            if xmax[j] < x:
                xmax[j] = x
    return xmin, xmax


class _Summary:
    """What every rank needs to know of every other before a decomposition, gathered in one
    collective (GADGET-2 makes three: the type counts of the softening check, the extent's
    MPI_Allreduce and the MPI_Allgather of NumPart and N_gas): per rank the particles per
    type, NumPart, N_gas and the local extent (as doubles: the counts are exact below 2^53 and
    the minimum over ranks is the same as MPI's)."""

    def __init__(self, run):
        P = run.P
        xmin, xmax = _extent(P.pos)
        ntype = np.bincount(P.type, minlength=6)[:6]
        row = np.concatenate((ntype.astype(np.float64), np.array([P.n, run.n_gas], np.float64),
                              np.asarray(xmin, np.float64), np.asarray(xmax, np.float64)))
        rows = run.comm.allgather_array(row)
        self.ntype_total = rows[:, :6].sum(axis=0).astype(np.int64)
        self.numpart = rows[:, 6].astype(np.int64)
        self.n_gas = rows[:, 7].astype(np.int64)
        self.xmin = rows[:, 8:11].min(axis=0)
        self.xmax = rows[:, 11:14].max(axis=0)


def find_extent(summary):
    """`domain_findExtent()`: (corner, center, len, fac) of the particle-extent cube."""
    xmin, xmax = summary.xmin, summary.xmax
    length = 0.0
    for j in range(3):
        if xmax[j] - xmin[j] > length:
            length = xmax[j] - xmin[j]
    length *= 1.001
    center = 0.5 * (xmin + xmax)
    corner = 0.5 * (xmin + xmax) - 0.5 * length
    fac = 1.0 / length * float(1 << BITS_PER_DIMENSION)
    return corner, center, length, fac


_LEAF_RECORD = np.dtype([("key", np.int64), ("count", np.int64)])


def determine_top_tree(keys, tot_num_part, comm):
    """`domain_determineTopTree()`: local split, gather of the local leaves, global split."""
    ntask = comm.size
    sorted_keys = np.sort(keys)
    thr_local = tot_num_part / (TOPNODEFACTOR * ntask * ntask)
    daughter, size, startkey, count, ntop = topsplit(
        sorted_keys, np.ones(sorted_keys.shape[0], np.int64), thr_local, MAXTOPNODES,
        sorted_keys.shape[0])
    if ntop < 0:
        raise EndRun(13213, "task=%d: We are out of Topnodes. Increasing the constant MAXTOPNODES "
                            "might help.\n" % comm.rank, collective=False)
    is_leaf = daughter == -1
    local = np.empty(int(is_leaf.sum()), _LEAF_RECORD)
    local["key"], local["count"] = startkey[is_leaf], count[is_leaf]
    gathered = np.concatenate(comm.allgatherv_records(local))
    all_keys, all_counts = gathered["key"].copy(), gathered["count"].copy()
    order = np.argsort(all_keys, kind="stable")
    all_keys, all_counts = all_keys[order], all_counts[order]
    thr_global = tot_num_part / (TOPNODEFACTOR * ntask)
    daughter, size, startkey, count, ntop = topsplit(all_keys, all_counts, thr_global, MAXTOPNODES,
                                                     int(tot_num_part))
    if ntop < 0:
        raise EndRun(137213, "Task=%d: We are out of Topnodes. Increasing the constant MAXTOPNODES "
                             "might help.\n" % comm.rank, collective=False)
    leaf, nleaves = number_leaves(daughter)
    return daughter, size, startkey, count, leaf, ntop, nleaves


def check_softenings(run, ntype):
    """Without UNEQUALSOFTENINGS two present types (`ntype`: particles per type, all ranks)
    must have equal SofteningTable values."""
    if run.cfg.UNEQUALSOFTENINGS:
        return
    present = [t for t in range(6) if ntype[t] > 0]
    table = run.state.softening_table
    for t in present[1:]:
        if table[t] != table[present[0]]:
            raise EndRun(0, "Code was not compiled with UNEQUALSOFTENINGS, but some of the\n"
                            "softening lengths are unequal nevertheless.\nThis is not allowed.\n")


def is_due(run) -> bool:
    """GADGET's trigger: `NumForcesSinceLastDomainDecomp > TotNumPart·TreeDomainUpdateFrequency`
    (always true on the first call, when no decomposition exists yet)."""
    st = run.state
    limit = float(st.tot_num_part) * float(run.params.TreeDomainUpdateFrequency)
    if run.cfg.PMGRID and st.pm_ti_endstep == st.ti_current:
        st.num_forces_since_last_domain_decomp = int(1 + limit)
    if run.domain is None:
        return True
    return st.num_forces_since_last_domain_decomp > limit


def periodic_box(run):
    """The box side per axis: BoxSize, times LONG_X/Y/Z where set."""
    box = np.full(3, float(run.params.BoxSize))
    for k, name in enumerate(("LONG_X", "LONG_Y", "LONG_Z")):
        factor = getattr(run.cfg, name)
        if factor:
            box[k] *= float(factor)
    return box


def domain_decomposition(run, force: bool = False) -> bool:
    """GADGET's `domain_Decomposition()` for the Run; returns True if it was carried out.

    Done when due (see :func:`is_due`) or when `force` is set.  Resets
    `num_forces_since_last_domain_decomp`, sets `tree_reconstruct_flag`, stores the
    :class:`DomainState` as `run.domain`, moves the particles to the ranks that own their
    leaves, puts them into PH order (PEANOHILBERT) and adds the times to the cpu counters
    Domain and Peano.
    """
    if not (force or is_due(run)):
        return False
    comm = run.comm
    root = comm.rank == 0
    st = run.state
    t0 = time.perf_counter()
    if run.cfg.PERIODIC:
        box_wrap(run.P.pos, periodic_box(run))
    st.num_forces_since_last_domain_decomp = 0
    st.tree_reconstruct_flag = True
    run.tree = None  # stale once the particles move (rebuilt before its next use): not held at the exchange peak
    if root:
        print("domain decomposition... ", flush=True)
    summary = _Summary(run)
    check_softenings(run, summary.ntype_total)
    domain = decompose(run, summary)
    keys = exchange_particles(run, domain, summary)
    if root:
        print("domain decomposition done. ", flush=True)
    st.cpu["Domain"] += time.perf_counter() - t0
    domain.keys = None  # (8 bytes per particle no later step needs)
    if run.cfg.PEANOHILBERT:
        t0 = time.perf_counter()
        peano.peano_hilbert_order(run, keys)
        st.cpu["Peano"] += time.perf_counter() - t0
    run.domain = domain
    return True


def decompose(run, summary) -> DomainState:
    """`domain_decompose()` up to the exchange: extent, keys, top-level tree, costs, the split
    and its work-load shift, with GADGET's stdout lines."""
    comm = run.comm
    root = comm.rank == 0
    P = run.P
    corner, center, length, fac = find_extent(summary)
    keys = peano.peano_keys(P.pos, corner, fac)
    tot = int(run.state.tot_num_part)
    daughter, size, startkey, count, leaf, ntop, nleaves = determine_top_tree(keys, tot, comm)
    work, cnt, cnt_sph = sum_cost(keys, P.grav_cost, P.ti_endstep, P.ti_begstep, P.type,
                                  daughter, size, startkey, leaf, nleaves)
    if root:
        print("NTopleaves= %d" % nleaves, flush=True)
    # one reduction for the work and both counts (as doubles: exact below 2^53)
    sums = comm.allreduce_sum(np.stack((work, cnt.astype(np.float64), cnt_sph.astype(np.float64))))
    work, cnt, cnt_sph = sums[0].copy(), sums[1].astype(np.int64), sums[2].astype(np.int64)
    split = _find_split(run, nleaves, cnt, cnt_sph)
    list_work = split.shift(work, comm.size, nleaves)
    if root:
        ntask = comm.size
        print("work-load balance=%s   memory-balance=%s" % (
            c_g(list_work.max() / (_sequential_sum(list_work) / ntask)),
            c_g(split.load.max() / (float(split.load.sum()) / ntask))), flush=True)
    return DomainState(
        corner=corner, center=center, length=length, fac=fac,
        top_daughter=daughter, top_size=size, top_startkey=startkey, top_count=count,
        top_leaf=leaf, n_topnodes=ntop, n_topleaves=nleaves, domain_task=split.domain_task,
        start_list=split.start, end_list=split.end,
        my_start=int(split.start[comm.rank]), my_last=int(split.end[comm.rank]),
        work=work, count=cnt, keys=keys)


def _find_split(run, nleaves, cnt, cnt_sph):
    """`domain_findSplit(0, NTask, 0, NTopleaves-1)` within GADGET's memory bounds
    (`maxload = MaxPart·REDUC_FAC`).  Where GADGET-2 stops ("No domain decomposition that stays
    within memory bounds is possible."), pygadget2 raises MaxPart until a split fits and says so."""
    comm = run.comm
    alloc = run.alloc
    while True:
        maxload = int(alloc.max_part * REDUC_FAC)
        maxloadsph = int(alloc.max_part_sph * REDUC_FAC)
        split = _Split(comm.size, nleaves, cnt, cnt_sph, maxload, maxloadsph)
        if split.find(0, comm.size, 0, nleaves - 1) == 0:
            return split
        if nleaves < comm.size:
            raise EndRun(1, "pygadget2: the domain has %d top-level leaves, fewer than the %d ranks "
                            "(too few particles for this many ranks?)\n" % (nleaves, comm.size),
                         collective=True)
        grow_allocation(run, "No domain decomposition that stays within memory bounds is possible")


def grow_allocation(run, reason: str) -> None:
    """Raise MaxPart and MaxPartSph by a quarter where GADGET-2 would stop (pygadget2's arrays
    grow as needed; the bounds only steer the decomposition)."""
    alloc = run.alloc
    alloc.max_part = int(alloc.max_part * 1.25) + 1
    alloc.max_part_sph = int(alloc.max_part_sph * 1.25) + 1
    if run.comm.rank == 0:
        print("pygadget2: %s with PartAllocFactor %g; raising MaxPart to %d (as if "
              "PartAllocFactor were larger)" % (reason, float(run.params.PartAllocFactor), alloc.max_part),
              flush=True)


def _sequential_sum(values) -> float:
    total = 0.0
    for v in values:
        total += float(v)
    return total


# --------------------------------------------------------------------------------------------
# the particle exchange (domain_countToGo, domain_findExchangeNumbers,
# domain_exchangeParticles)
# --------------------------------------------------------------------------------------------

@numba.njit(cache=True)
def destinations(keys, daughter, size, startkey, leaf, domain_task):
    """The rank that owns each key's top-level leaf."""
    shift = daughter_shifts(size)
    out = np.empty(keys.shape[0], np.int64)
    for n in range(keys.shape[0]):
        out[n] = domain_task[leaf_of_key_shift(keys[n], daughter, shift, size, startkey, leaf)]
    return out


@numba.njit(cache=True)
def removal_plan(ptype, dest, partner, sphflag, send_count, n_gas):
    """What `domain_exchangeParticles` does to the local list before sending: the first
    `send_count` particles (gas if `sphflag`, else non-gas) bound for `partner` are taken out in
    scan order, each replaced by the last particle (for gas: by the last gas particle, whose
    place takes the last particle).  Returns (rows sent, rows kept in their new order, N_gas)."""
    numpart = ptype.shape[0]
    idx = np.arange(numpart)
    sent = np.empty(send_count, np.int64)
    count = 0
    i = 0
    ngas = n_gas
    while count < send_count and i < numpart:
        r = idx[i]
        if (ptype[r] == 0) != sphflag or dest[r] != partner:
            i += 1
            continue
        sent[count] = r
        if sphflag:
            idx[i] = idx[ngas - 1]
            idx[ngas - 1] = idx[numpart - 1]
            ngas -= 1
        else:
            idx[i] = idx[numpart - 1]
        count += 1
        numpart -= 1
    return sent[:count], idx[:numpart], ngas


def receive_order(numpart, n_gas, recv_count, sphflag):
    """The order of [kept rows, received rows] after `domain_exchangeParticles` stored what
    arrived: non-gas is appended; gas goes behind the local gas, the non-gas particles making
    room (the first `recv_count` of them move to the end, or all shift up if there are fewer)."""
    received = np.arange(numpart, numpart + recv_count)
    if not sphflag:
        return np.concatenate((np.arange(numpart), received))
    gas = np.arange(n_gas)
    rest = np.arange(n_gas, numpart)
    if rest.shape[0] > recv_count:
        rest = np.concatenate((rest[recv_count:], rest[:recv_count]))
    return np.concatenate((gas, received, rest))


class _ExchangeBook:
    """The global bookkeeping every rank keeps identically (list_NumPart, list_N_gas, toGo,
    toGoSph) and `domain_findExchangeNumbers`."""

    def __init__(self, run, summary, to_go, to_go_sph):
        self.ntask = run.comm.size
        self.numpart = summary.numpart.copy()
        self.n_gas = summary.n_gas.copy()
        self.to_go = to_go
        self.to_go_sph = to_go_sph
        self.bunch = int(run.bunch_sizes.domain)
        self.alloc = run.alloc

    def numbers(self, task, partner, sphflag):
        nt = self.ntask
        if sphflag:
            a, b = self.to_go_sph[task, partner], self.to_go_sph[partner, task]
        else:
            a = self.to_go[task, partner] - self.to_go_sph[task, partner]
            b = self.to_go[partner, task] - self.to_go_sph[partner, task]
        send, recv = min(a, self.bunch), min(b, self.bunch)
        send, recv = _fixed_point(send, recv, self.alloc.max_part, self.numpart[task], self.numpart[partner])
        if sphflag:
            send, recv = _fixed_point(send, recv, self.alloc.max_part_sph, self.n_gas[task], self.n_gas[partner])
        del nt
        return int(send), int(recv)

    def book(self, task, partner, sphflag, send, recv):
        self.numpart[task] += recv - send
        self.numpart[partner] -= recv - send
        if sphflag:
            self.n_gas[task] += recv - send
            self.n_gas[partner] -= recv - send
            self.to_go_sph[task, partner] -= send
            self.to_go_sph[partner, task] -= recv
        self.to_go[task, partner] -= send
        self.to_go[partner, task] -= recv


def _fixed_point(send, recv, limit, n_a, n_b):
    while True:
        old = (send, recv)
        send = min(limit - n_b + recv, send)
        recv = min(limit - n_a + send, recv)
        if (send, recv) == old:
            return send, recv


def exchange_particles(run, domain, summary) -> np.ndarray:
    """GADGET-2's exchange loop of `domain_decompose()`: while particles are on the wrong rank,
    print `exchange of %d%09d particles`, and for each partner group `ngrp` and each pair
    (task, task^ngrp), exchange gas and then the other particles within the bunch and memory
    limits.  Returns the keys of the local particles in their new order."""
    comm = run.comm
    keys = domain.keys
    if comm.size == 1:
        return keys
    dest = _destinations(domain, keys)
    book = _ExchangeBook(run, summary, *_count_to_go(run, dest))
    ptask = 0
    while (1 << ptask) < comm.size:
        ptask += 1
    sumtogo = int(book.to_go.sum())
    while sumtogo > 0:
        if comm.rank == 0:
            print("exchange of %s particles" % d09(sumtogo), flush=True)
        for ngrp in range(1, 1 << ptask):
            for task in range(comm.size):
                partner = task ^ ngrp
                if partner < comm.size and task < partner:
                    for sphflag in ((True, False) if run.state.tot_n_gas > 0 else (False,)):
                        send, recv = book.numbers(task, partner, sphflag)
                        book.book(task, partner, sphflag, send, recv)
                        if send == 0 and recv == 0:
                            continue  # (GADGET-2's exchange of nothing changes nothing)
                        if comm.rank == task:
                            keys, dest = _swap(run, domain, keys, dest, partner, sphflag, send, recv)
                        elif comm.rank == partner:
                            keys, dest = _swap(run, domain, keys, dest, task, sphflag, recv, send)
        new_sum = int(book.to_go.sum())
        if new_sum == sumtogo:
            grow_allocation(run, "the particle exchange is stuck at the memory bounds")
        sumtogo = new_sum
    return keys


def _destinations(domain, keys):
    return destinations(keys, domain.top_daughter, domain.top_size, domain.top_startkey,
                        domain.top_leaf, domain.domain_task)


def _count_to_go(run, dest):
    """`domain_countToGo()`: toGo[task, partner] and toGoSph of all ranks."""
    comm = run.comm
    leaving = dest != comm.rank
    local = np.bincount(dest[leaving], minlength=comm.size).astype(np.int64)
    local_sph = np.bincount(dest[leaving & (run.P.type == 0)], minlength=comm.size).astype(np.int64)
    both = comm.allgather_array(np.stack((local, local_sph)))
    return both[:, 0].copy(), both[:, 1].copy()


def _swap(run, domain, keys, dest, partner, sphflag, send_count, recv_count):
    """One `domain_exchangeParticles(partner, sphflag, send_count, recv_count)` on this rank."""
    P, SphP = run.P, run.SphP
    sent, kept, n_gas = removal_plan(P.type, dest, partner, sphflag, send_count, run.n_gas)
    if sent.shape[0] != send_count:
        raise EndRun(88, "Houston, we got a problem...\nThisTask=%d count=%d send_count=%d\n"
                     % (run.comm.rank, sent.shape[0], send_count), collective=False)
    cfg = run.cfg
    p_dtype = Particles.empty(1, cfg.FLOAT_DTYPE, cfg.ID_DTYPE, cfg).record_dtype()
    out_p = P.pack(sent, p_dtype)
    in_p = run.comm.sendrecv_records(out_p, partner, p_dtype)
    out_p = None
    n_in = in_p.shape[0]
    new_keys = np.concatenate((keys[kept], peano.peano_keys(np.ascontiguousarray(in_p["pos"]), domain.corner,
                                                             domain.fac)))
    new_dest = np.concatenate((dest[kept], np.full(n_in, run.comm.rank, np.int64)))
    if sphflag:
        s_dtype = SphParticles.empty(1, cfg.FLOAT_DTYPE).record_dtype()
        in_s = run.comm.sendrecv_records(SphP.pack(sent, s_dtype), partner, s_dtype)
        SphP.keep_and_append(kept[:n_gas], in_s)
        in_s = None
    P.keep_and_append(kept, in_p)  # in place, field by field (GADGET-2 moves the particles in place too)
    in_p = None
    if sphflag:  # (without gas the received rows stay where they were appended)
        order = receive_order(kept.shape[0], n_gas, n_in, sphflag)
        P.reorder(order)
        new_keys = new_keys[order]
        new_dest = new_dest[order]
    return new_keys, new_dest
