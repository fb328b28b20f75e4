"""Neighbour search on the gravity tree: GADGET-2's `ngb.c` (`ngb_treefind_variable`,
`ngb_treefind_pairs`) (spec: algorithms.md SPH section; options.md PERIODIC, LONG_X/Y/Z).

GADGET-2 finds SPH neighbours with a range search on the gravity tree itself: nodes are skipped
when their cube does not overlap the search cube (the pairwise search widens the cube of a node
by the node's largest smoothing length `hmax` beyond the target's, and that of a particle by its
own Hsml), particles of type > 0 are passed over, and a pseudo-particle (a top-level leaf of
another rank) marks that rank for export.  The walk follows the tree's `nextnode` / `sibling`
links, so the neighbours come in the tree's depth-first order, and the sums over them are
formed in GADGET-2's order.

Here PACKET consecutive targets walk the tree together: a node is tested for every target
whose walk would reach it (a bit mask per node: the targets that opened its parent), and
opened if any of them opens it; a particle is given to the targets that reached it and whose
cube holds it.  For each target this is exactly its own walk (the same tests on the same
nodes, the same particles in the same order), but the nodes near the top are visited once per
packet instead of once per target.  The neighbours of each target go to a list that grows as
needed: there is no MAX_NGB limit.  (Only a search whose cube holds more than MAX_NGB = 20000
gas particles would have its candidates reordered by GADGET-2's `ngb_clear_buf`; that is not
reproduced.)

The tests of a node or particle for the PACKET targets are written per lane into bytes on the
stack and packed into the mask by one instruction (`stackbuf.movemask32`); a particle is then
stored in the lists of the set bits only.

Arithmetic as in GADGET-2: the search cube `center ± hsml` (and `± (hsml + hdiff)`) is formed
in FLOAT, the node extent `center ± 0.5·len` in double (compared in FLOAT after rounding it
outwards, which gives the same answers: `node_extent`); periodic distances are mapped to the
nearest image in double.
"""

from typing import NamedTuple

import numba
import numpy as np

from .allvars import row_slices
from .forcetree import C0, C1, C2, FATHER, LEN, NEXTNODE, SIBLING, lowest_bit
from .stackbuf import movemask32, stack_array_like_maker, stack_array_maker


class NgbTree(NamedTuple):
    """What the neighbour search reads of a tree and of the local particles."""

    extent: np.ndarray  # FLOAT (numnodes, 6): centre -/+ 0.5 len per dimension, rounded outwards (`node_extent`)
    nf: np.ndarray  # FLOAT (max_nodes, 8): node centre C0..C2 and LEN (forcetree layout)
    ni: np.ndarray  # int32 (max_nodes, 4): SIBLING, NEXTNODE, FATHER
    hmax: np.ndarray  # FLOAT (max_nodes,): largest Hsml below each node
    nextnode: np.ndarray  # int32: Nextnode of the particles, then of the pseudo-particles
    father: np.ndarray  # int32 (npart,): the node holding each particle
    leaf_node: np.ndarray  # int64: the node of each top-level leaf (a pseudo-particle's father)
    domain_task: np.ndarray  # int64: rank of each top-level leaf
    pos: np.ndarray  # FLOAT (npart, 3)
    ptype: np.ndarray  # int32 (npart,)
    hsml: np.ndarray  # FLOAT (n_gas,): Hsml of the local gas
    box: np.ndarray  # double (3,): periodic box per dimension (LONG_X/Y/Z applied)
    boxhalf: np.ndarray  # double (3,)
    opened: np.ndarray  # uint32 (threads, numnodes): each thread's scratch of the walk (`scratch_rows`)
    npart: int
    max_nodes: int
    periodic: bool


def ngb_tree(tree, P, hsml, domain_task, periodic=False, box=(0.0, 0.0, 0.0)) -> NgbTree:
    """The NgbTree of `tree` (a forcetree.Tree on the particles `P`), Hsml `hsml`."""
    if domain_task is None:
        domain_task = np.zeros(max(1, tree.domain_node_index.shape[0]), np.int64)
    box = np.asarray(box, np.float64)
    npart = tree.npart
    extent = np.empty((max(tree.numnodes, 1), 6), tree.nf.dtype)
    node_extent(tree.nf, tree.numnodes, extent)
    opened = np.empty((scratch_rows(), extent.shape[0]), np.uint32)
    return NgbTree(extent, tree.nf, tree.ni, tree.hmax, tree.nextnode_p, tree.father_p,
                   np.asarray(tree.domain_node_index, np.int64), np.asarray(domain_task, np.int64),
                   P.pos[:npart], P.type[:npart], hsml, box, 0.5 * box, opened, npart, tree.max_nodes,
                   bool(periodic))


def scratch_rows() -> int:
    """One row of walk scratch per thread of numba's pool (`numba.get_thread_id()` is below
    this), made once per search: an array per packet (1.4 MB at 10^6 particles) was mapped and
    unmapped by the C library 30 000 times a step, and the process grew by 4 MB a step.  A
    walk writes a node's entry before any node below it reads it, so a row needs no clearing
    between packets."""
    return max(1, int(numba.config.NUMBA_NUM_THREADS))


@numba.njit(cache=True)
def node_extent(nf, numnodes, out):
    """The node edges GADGET-2's tests compare with, centre - 0.5 len and centre + 0.5 len
    (double), stored in FLOAT rounded outwards: the lower edge up, the upper edge down.  For a
    FLOAT v, `lower > v` and `upper < v` in double are then the same tests in FLOAT
    (a double d and its FLOAT neighbours f_lo <= d <= f_hi: no FLOAT lies strictly between), so
    the walk compares its FLOAT search cube with FLOAT edges and keeps no double copy of either
    (half the bytes per node; the walk's speed was the same, measured on gassphere at 1 thread)."""
    for k in range(numnodes):
        half = 0.5 * nf[k, LEN]
        for d in range(3):
            lower = nf[k, C0 + d] - half
            upper = nf[k, C0 + d] + half
            out[k, 2 * d] = lower
            if out[k, 2 * d] < lower:
                out[k, 2 * d] = np.nextafter(out[k, 2 * d], np.float32(np.inf))
            out[k, 2 * d + 1] = upper
            if out[k, 2 * d + 1] > upper:
                out[k, 2 * d + 1] = np.nextafter(out[k, 2 * d + 1], np.float32(-np.inf))


@numba.njit(cache=True, inline="always")
def nearest(d, box, half):
    """NGB_PERIODIC_X: the nearest periodic image of a (double) coordinate difference."""
    if d > half:
        return d - box
    if d < -half:
        return d + box
    return d


LIST_ROOM = 128  # the first room of each neighbour list (doubled as needed)
PACKET = 32  # targets that walk together (the bits of a uint32 mask: movemask32 packs 32 lanes)
_lane_float = stack_array_like_maker(PACKET)  # lanes of the targets' FLOAT
_lane_byte = stack_array_maker(np.uint8, PACKET)


TARGET_SLICE = 1 << 15  # local targets copied and summed this many at a time (a multiple of PACKET)


def target_slices(m: int):
    """Slices of TARGET_SLICE of m local targets: the loops copy a slice's target data and
    hold its sums, not those of all targets at once (each target's walk and sums are its own,
    so the results do not depend on the slicing)."""
    return row_slices(m, TARGET_SLICE)


def run_packets(kernel, *args):
    """Call a prange-over-packets kernel with numba's dynamic scheduling, one packet at a time
    (the work per packet varies a lot, as in the gravity walk)."""
    old = numba.set_parallel_chunksize(1)
    try:
        kernel(*args)
    finally:
        numba.set_parallel_chunksize(old)


def _make_packet_walk(periodic, pairs):
    """The range search of one packet for one setting of PERIODIC and of the search kind
    (compile-time constants of the closure: a run-time branch on them slows the walk down
    several times).  `pairs`: GADGET-2's `ngb_treefind_pairs`, else `ngb_treefind_variable`."""

    @numba.njit(cache=True, inline="always")
    def walk(t, tpos, th, q0, m, lists, counts, export_flags, opened, no, longest):
        """The neighbours of targets q0 .. q0+m-1 (m <= PACKET; centres `tpos`, half sides
        `th`, FLOAT) in tree order: target q0+i gets lists[i, :counts[i]].  Pseudo-particles
        reached by target q set export_flags[q, task].  The walk starts at node `no` with
        `longest` entries stored (`opened`: the targets that opened each node) and returns
        (-1, longest) at its end, or (p, longest) when particle p finds a list full: called
        again with `no` = p after the lists have grown, it goes on where it stopped.  (`lists`
        is never rebound here: numba would count references at every stored particle.)"""
        npart = t.npart
        first_pseudo = npart + t.max_nodes
        cx = numba.carray(_lane_float(tpos), PACKET)
        cy = numba.carray(_lane_float(tpos), PACKET)
        cz = numba.carray(_lane_float(tpos), PACKET)
        h = numba.carray(_lane_float(tpos), PACKET)
        smin0 = numba.carray(_lane_float(tpos), PACKET)
        smin1 = numba.carray(_lane_float(tpos), PACKET)
        smin2 = numba.carray(_lane_float(tpos), PACKET)
        smax0 = numba.carray(_lane_float(tpos), PACKET)
        smax1 = numba.carray(_lane_float(tpos), PACKET)
        smax2 = numba.carray(_lane_float(tpos), PACKET)
        inside_p = _lane_byte()  # per lane: does the item pass its tests? (packed by movemask32)
        inside = numba.carray(inside_p, PACKET)
        for i in range(PACKET):
            q = q0 + (i if i < m else 0)  # unused lanes copy the first target; masked out
            cx[i] = tpos[q, 0]
            cy[i] = tpos[q, 1]
            cz[i] = tpos[q, 2]
            h[i] = th[q]
        zero = h[0] - h[0]
        for i in range(PACKET):
            smin0[i] = cx[i] - h[i]
            smin1[i] = cy[i] - h[i]
            smin2[i] = cz[i] - h[i]
            smax0[i] = cx[i] + h[i]
            smax1[i] = cy[i] + h[i]
            smax2[i] = cz[i] + h[i]
        valid = np.uint32((1 << m) - 1)
        while no >= 0:
            if no < npart:  # a particle
                p = no
                no = t.nextnode[p]
                if t.ptype[p] > 0:
                    continue
                x = t.pos[p, 0]
                y = t.pos[p, 1]
                z = t.pos[p, 2]
                hp = t.hsml[p] if pairs else zero
                for i in range(PACKET):
                    hdiff = zero
                    if pairs:
                        hdiff = hp - h[i]
                        if hdiff < 0:
                            hdiff = zero
                    if periodic:
                        reach = h[i] + hdiff
                        fail = (_outside(np.float64(x - cx[i]), t.box[0], t.boxhalf[0], 0.0, reach)
                                | _outside(np.float64(y - cy[i]), t.box[1], t.boxhalf[1], 0.0, reach)
                                | _outside(np.float64(z - cz[i]), t.box[2], t.boxhalf[2], 0.0, reach))
                    elif pairs:
                        fail = ((x < smin0[i] - hdiff) | (x > smax0[i] + hdiff) | (y < smin1[i] - hdiff)
                                | (y > smax1[i] + hdiff) | (z < smin2[i] - hdiff) | (z > smax2[i] + hdiff))
                    else:
                        fail = ((x < smin0[i]) | (x > smax0[i]) | (y < smin1[i])
                                | (y > smax1[i]) | (z < smin2[i]) | (z > smax2[i]))
                    inside[i] = np.uint8(not fail)
                bits = movemask32(inside_p) & opened[t.father[p] - npart]
                if bits:
                    if longest == lists.shape[1]:  # `longest` bounds the lists: one may be full
                        longest = _longest(counts)
                        if longest == lists.shape[1]:
                            return p, longest
                    stored = bits
                    while stored:
                        i = lowest_bit(stored)
                        stored &= stored - np.uint32(1)
                        lists[i, counts[i]] = p
                        counts[i] += 1
                    longest += 1
                continue
            if no >= first_pseudo:  # another rank's top-level leaf
                leaf = no - first_pseudo
                bits = opened[t.leaf_node[leaf] - npart]
                while bits:
                    i = lowest_bit(bits)
                    bits ^= np.uint32(1) << np.uint32(i)
                    export_flags[q0 + i, t.domain_task[leaf]] = 1
                no = t.nextnode[no - t.max_nodes]
                continue
            k = no - npart
            father = t.ni[k, FATHER]
            reached = valid if father < 0 else opened[father - npart]
            hm = t.hmax[k] if pairs else zero
            e0 = t.extent[k, 0]
            e1 = t.extent[k, 1]
            e2 = t.extent[k, 2]
            e3 = t.extent[k, 3]
            e4 = t.extent[k, 4]
            e5 = t.extent[k, 5]
            half = 0.5 * t.nf[k, LEN]
            for i in range(PACKET):
                hdiff = zero
                if pairs:
                    hdiff = hm - h[i]
                    if hdiff < 0:
                        hdiff = zero
                if periodic:
                    reach = h[i] + hdiff
                    fail = (_outside(np.float64(t.nf[k, C0] - cx[i]), t.box[0], t.boxhalf[0], half, reach)
                            | _outside(np.float64(t.nf[k, C1] - cy[i]), t.box[1], t.boxhalf[1], half, reach)
                            | _outside(np.float64(t.nf[k, C2] - cz[i]), t.box[2], t.boxhalf[2], half, reach))
                elif pairs:
                    fail = ((e1 < smin0[i] - hdiff) | (e0 > smax0[i] + hdiff) | (e3 < smin1[i] - hdiff)
                            | (e2 > smax1[i] + hdiff) | (e5 < smin2[i] - hdiff) | (e4 > smax2[i] + hdiff))
                else:
                    fail = ((e1 < smin0[i]) | (e0 > smax0[i]) | (e3 < smin1[i])
                            | (e2 > smax1[i]) | (e5 < smin2[i]) | (e4 > smax2[i]))
                inside[i] = np.uint8(not fail)
            bits = movemask32(inside_p) & reached
            opened[k] = bits
            if bits:
                no = t.ni[k, NEXTNODE]
            else:
                no = t.ni[k, SIBLING]
        return -1, longest

    @numba.njit(cache=True)
    def grown_lists(t, tpos, th, q0, m, export_flags, room):
        """The walk of targets q0 .. q0+m-1: (lists, counts), target q0+i's list being
        lists[i, :counts[i]], the lists (`room` entries at first) doubled whenever one is
        full.  Not inlined into the SPH loops: the copies of the walk inlined there took minutes
        to compile (550 s for the hydro loop).  The walk is inlined here, at one call site."""
        counts = np.zeros(PACKET, np.int64)
        lists = np.empty((PACKET, room), np.int32)
        opened = t.opened[numba.get_thread_id()]
        no = t.npart
        longest = 0
        while True:
            no, longest = walk(t, tpos, th, q0, m, lists, counts, export_flags, opened, no, longest)
            if no < 0:
                return lists, counts
            lists = _doubled(lists, longest)

    @numba.njit(cache=True, inline="always")
    def packet(t, tpos, th, b, export_flags):
        """The neighbour lists of packet b of the targets: (first target q0, targets m,
        lists, counts), target q0+i's list being lists[i, :counts[i]]."""
        q0 = b * PACKET
        m = min(PACKET, tpos.shape[0] - q0)
        lists, counts = grown_lists(t, tpos, th, q0, m, export_flags, LIST_ROOM)
        return q0, m, lists, counts

    return grown_lists, packet


@numba.njit(cache=True)
def _longest(counts):
    """The length of the longest list."""
    longest = 0
    for i in range(counts.shape[0]):
        if counts[i] > longest:
            longest = counts[i]
    return longest


@numba.njit(cache=True)
def _doubled(lists, used):
    """The lists with twice the room, their first `used` entries copied.  Explicit loops:
    numba's parfor pass turns array expressions here into checks that fail."""
    grown = np.empty((lists.shape[0], 2 * lists.shape[1]), np.int32)
    for i in range(lists.shape[0]):
        for n in range(used):
            grown[i, n] = lists[i, n]
    return grown


@numba.njit(cache=True, inline="always")
def _outside(d, box, boxhalf, half, reach):
    """The periodic test of one dimension: the nearest image of the (double) difference `d`
    of an item of half extent `half` lies beyond `reach` (FLOAT, `-reach` formed in FLOAT as
    GADGET-2's `-hsml - hdiff`)."""
    d = nearest(d, box, boxhalf)
    return (d + half < -reach) | (d - half > reach)


packet_in_box, in_box = _make_packet_walk(False, False)
packet_in_box_periodic, in_box_periodic = _make_packet_walk(True, False)
packet_pairs, pairs = _make_packet_walk(False, True)
packet_pairs_periodic, pairs_periodic = _make_packet_walk(True, True)


@numba.njit(cache=True, inline="always")
def packet_neighbours(tree, tpos, th, b, export_flags, periodic, pairs_search):
    """The neighbour lists of packet b of the targets (`packet`'s (q0, m, lists, counts)) for
    the search kind and PERIODIC setting of the caller (compile-time constants there)."""
    if periodic:
        return pairs_periodic(tree, tpos, th, b, export_flags) if pairs_search else \
            in_box_periodic(tree, tpos, th, b, export_flags)
    return pairs(tree, tpos, th, b, export_flags) if pairs_search else in_box(tree, tpos, th, b, export_flags)


@numba.njit(cache=True, inline="always")
def n_packets(n_targets):
    return (n_targets + PACKET - 1) // PACKET


CHUNK = 64  # a target's neighbours are taken this many at a time into stack lanes
chunk_float = stack_array_maker(np.float64, CHUNK)
chunk_index = stack_array_maker(np.int64, CHUNK)


@numba.njit(cache=True, inline="always")
def index_lane():
    """CHUNK int64 lanes on the caller's stack (inlined: the buffer must be the caller's own)."""
    return numba.carray(chunk_index(), CHUNK)


@numba.njit(cache=True, inline="always")
def float_lanes7():
    """Seven rows of CHUNK double lanes, each its own buffer on the caller's stack (a lane struct
    is an index_lane and 7·k float rows, built as `Lanes(index_lane(), *float_lanes7(), ...)`)."""
    return (numba.carray(chunk_float(), CHUNK), numba.carray(chunk_float(), CHUNK),
            numba.carray(chunk_float(), CHUNK), numba.carray(chunk_float(), CHUNK),
            numba.carray(chunk_float(), CHUNK), numba.carray(chunk_float(), CHUNK),
            numba.carray(chunk_float(), CHUNK))


@numba.njit(cache=True, inline="always")
def within(candidates, tpos, h2, hj2, pairs, tree, periodic, lane):
    """The candidates of a target at `tpos` (FLOAT (3,)) that its loop takes: r² < h² (`pairs`:
    also r² < h_j² from `hj2`, and r > 0, as hydro_evaluate), compacted in the walk's order into
    `lane.j`, with their separations (double, from FLOAT differences as GADGET-2's; the nearest
    image where `periodic`) in `lane.dx/dy/dz`.  Branch-free: every candidate is stored at the
    next free slot, which advances only when it is taken.  Returns the number taken."""
    taken = 0
    for n in range(candidates.shape[0]):
        j = np.uint64(candidates[n])  # unsigned: no negative-index fix-up at each load
        dx = np.float64(tpos[0] - tree.pos[j, 0])
        dy = np.float64(tpos[1] - tree.pos[j, 1])
        dz = np.float64(tpos[2] - tree.pos[j, 2])
        if periodic:
            dx = nearest(dx, tree.box[0], tree.boxhalf[0])
            dy = nearest(dy, tree.box[1], tree.boxhalf[1])
            dz = nearest(dz, tree.box[2], tree.boxhalf[2])
        r2 = dx * dx + dy * dy + dz * dz
        lane.j[taken] = j
        lane.dx[taken] = dx
        lane.dy[taken] = dy
        lane.dz[taken] = dz
        if pairs:
            taken += ((r2 < h2) | (r2 < hj2[j])) & (r2 > 0)  # r > 0 exactly when r² > 0
        else:
            taken += r2 < h2
    return taken
