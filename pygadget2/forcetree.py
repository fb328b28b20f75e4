"""The gravitational oct-tree: GADGET-2's `forcetree.c` (spec: algorithms.md §2, §3, §3.5, §7).

Index convention (as GADGET's): `0 .. npart-1` are particles, `npart .. npart+max_nodes-1` are
tree nodes (the root is `npart`), indices `>= npart+max_nodes` are pseudo-particles (top-level
leaves of other ranks).  Node data live in one buffer `nb` (FLOAT, (max_nodes, NODE_WIDTH), a
node per row, 64-byte aligned) seen through two views indexed by `no - npart`:

* `nf` (FLOAT, (max_nodes, 8)): centre of mass s[0..2], mass, len, geometric centre c[0..2];
* `ni` (int32, (max_nodes, 4)): bitflags, sibling, nextnode, father;

plus `vs` (centre-of-mass velocity), `hmax`, `maxsoft` (ADAPTIVE_GRAVSOFT_FORGAS) and, per
particle, `nextnode_p` / `father_p`.  Everything is stored in FLOAT (float32 unless
DOUBLEPRECISION) and summed in double in GADGET's order, so that the same tree is opened the
same way as in GADGET-2.

Kernels (pure numba functions of arrays):

* :func:`create_empty_nodes`, :func:`insert_particles`, :func:`update_node_data`,
  :func:`flag_localnodes` – `force_treebuild_single` (root = domain cube, the empty top-level
  nodes first, insertion in memory order with strict `>` in FLOAT, tiny-node random re-routing
  with the RndTable) + `force_update_node_recursive` (iterative, slot order) +
  `force_flag_localnodes`.  When the particles lie in top-level-leaf order (PEANOHILBERT, no
  gas), ranges of whole leaves are inserted on threads, their nodes moved into GADGET-2's slot
  order (:func:`place_nodes`), and the leaves' subtrees updated on threads
  (:func:`update_leaf_subtrees`) before the top-level nodes: the same slots and bits;
* :func:`walk` – `force_treeevaluate` / `force_treeevaluate_potential` for a list of targets
  (local particles, or imported ones given as (position, type, softening, OldAcc) with `mode`
  1, which skips the top-level nodes as GADGET does).  The parallel kernel is compiled once
  per option set (:func:`walk_kernel`: UNEQUALSOFTENINGS, ADAPTIVE_GRAVSOFT_FORGAS, PERIODIC,
  potential, criterion and mode are compile-time constants of a closure that captures only
  those flags, so numba's disk cache finds it again in the next process; a force walk compiled
  for the first time compiles its potential walk with it), walks packets of
  64 consecutive targets together (each target still meets exactly its own walk's nodes, in
  its own walk's order), hands the packets out one at a time, and reads the node buffer and
  the particle arrays in place (no per-walk copy).  Summation order (depth first, children in slot
  order, double sums), FLOAT storage and every opening test are GADGET's, so the results are
  bit for bit those of the straightforward walk (tests/test_forcetree.py has one in Python);
* :func:`kick_nodes`, :func:`drift_nodes`, :func:`update_len`, :func:`update_hmax` – the
  dynamic tree updates of §3.5.

The driver :func:`force_treebuild` makes a :class:`Tree` from the Run.
"""

import concurrent.futures
import math
import os
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np

from .allvars import MAXTOPNODES
from .endrun import EndRun
from .ewald import NO_TABLES, ewald_corr, ewald_pot_corr
from .kernelcache import warming_up
from .peano import leaves_of_positions, peano_hilbert_key
from .rng import id_words, low_id, rnd_index
from .stackbuf import stack_array_maker
from numba.cpython.unsafe.numbers import leading_zeros, trailing_zeros

# column indices of nf / ni
S0, S1, S2, MASS, LEN, C0, C1, C2 = range(8)
BITFLAGS, SIBLING, NEXTNODE, FATHER = range(4)
# the node buffer: nf = columns 0-7, ni = int columns 8-11 of one row
NODE_WIDTH = 12
NB_BITFLAGS, NB_SIBLING, NB_NEXTNODE, NB_FATHER = range(8, 12)


class TreeFull(EndRun):
    """GADGET-2's `maximum number of tree-nodes reached` (MaxNodes too small): the caller may
    build again with more nodes."""


class RandomTableNeeded(Exception):
    """The tree build reached a node below 10^-3 of a softening (GADGET-2 then places the
    particle by RndTable) and was given no table: the caller draws it and builds again."""


NEEDS_RANDOM_TABLE = -2  # insert_particles' answer when it needs the table it was not given


@dataclass
class Tree:
    """One gravity tree (GADGET's Nodes/Extnodes/Nextnode/Father and DomainNodeIndex)."""

    npart: int
    max_nodes: int
    numnodes: int  # Numnodestree (root and empty top-level nodes included)
    nf: np.ndarray
    ni: np.ndarray
    vs: np.ndarray
    hmax: np.ndarray
    maxsoft: np.ndarray
    nextnode_p: np.ndarray  # (npart + NTopleaves,)
    father_p: np.ndarray  # (npart,)
    domain_node_index: np.ndarray  # (NTopleaves,) node index of each top-level leaf
    my_start: int = 0
    my_last: int = 0
    nb: np.ndarray = None  # the node buffer (C order) that nf / ni view
    nbi: np.ndarray = None  # its int view (columns NB_BITFLAGS .. NB_FATHER)


# --------------------------------------------------------------------------------------------
# construction
# --------------------------------------------------------------------------------------------

@numba.njit(cache=True, nogil=True, inline="always")  # a call would count references of every array
def _init_node(nf, suns, k, length, cx, cy, cz):
    nf[k, LEN] = length
    nf[k, C0] = cx
    nf[k, C1] = cy
    nf[k, C2] = cz
    for j in range(8):
        suns[k, j] = -1


@numba.njit(cache=True)
def create_empty_nodes(npart, nf, suns, top_daughter, top_leaf, domain_node_index, max_nodes):
    """`force_create_empty_nodes`: the nodes of the top-level tree, created depth first with
    the children of a node in loop order i (x), j (y), k (z, innermost).  Returns the number of
    nodes (root included) or -1 when `max_nodes` is reached."""
    depth_max = 64
    st_no = np.empty(depth_max, np.int64)
    st_top = np.empty(depth_max, np.int64)
    st_bits = np.empty(depth_max, np.int64)
    st_x = np.empty(depth_max, np.int64)
    st_y = np.empty(depth_max, np.int64)
    st_z = np.empty(depth_max, np.int64)
    st_c = np.empty(depth_max, np.int64)
    nodecount = 1
    nextfree = 1  # slot of the next node (slot 0 = root)
    if top_daughter[0] < 0:
        domain_node_index[top_leaf[0]] = npart
        return nodecount
    sp = 0
    st_no[0] = 0
    st_top[0] = 0
    st_bits[0] = 1
    st_x[0] = 0
    st_y[0] = 0
    st_z[0] = 0
    st_c[0] = 0
    while sp >= 0:
        c = st_c[sp]
        if c >= 8 or top_daughter[st_top[sp]] < 0:
            sp -= 1
            continue
        st_c[sp] = c + 1
        i = c // 4
        j = (c // 2) % 2
        k = c % 2
        no = st_no[sp]
        top = st_top[sp]
        bits = st_bits[sp]
        x = st_x[sp]
        y = st_y[sp]
        z = st_z[sp]
        sub = 7 & peano_hilbert_key((x << 1) + i, (y << 1) + j, (z << 1) + k, bits)
        count = i + 2 * j + 4 * k
        if nextfree >= max_nodes:  # no room for this node (checked before it is written)
            return -1
        suns[no, count] = npart + nextfree
        plen = np.float64(nf[no, LEN])
        _init_node(nf, suns, nextfree, 0.5 * plen,
                   np.float64(nf[no, C0]) + (2 * i - 1) * 0.25 * plen,
                   np.float64(nf[no, C1]) + (2 * j - 1) * 0.25 * plen,
                   np.float64(nf[no, C2]) + (2 * k - 1) * 0.25 * plen)
        dtop = top_daughter[top] + sub
        if top_daughter[dtop] == -1:
            domain_node_index[top_leaf[dtop]] = npart + nextfree
        nextfree += 1
        nodecount += 1
        if nodecount >= max_nodes:
            return -1
        sp += 1
        st_no[sp] = nextfree - 1
        st_top[sp] = dtop
        st_bits[sp] = bits + 1
        st_x[sp] = 2 * x + i
        st_y[sp] = 2 * y + j
        st_z[sp] = 2 * z + k
        st_c[sp] = 0
    return nodecount


@numba.njit(cache=True, nogil=True)
def insert_particles(pos, ptype, pid, grav_cost, fsoft, rnd_table, notreernd, leaf_of, lo, hi,
                     domain_node_index, nf, suns, numnodes, max_nodes):
    """Insertion loop of `force_treebuild_single` for the particles `lo .. hi-1` (`pid`: the
    IdWords of the IDs; `leaf_of`: their top-level leaves, peano.leaves_of_positions); new
    nodes take the slots from `numnodes` on.  Returns (numnodes, failed particle or -1);
    NEEDS_RANDOM_TABLE instead of the particle if `rnd_table` is empty and was needed (nothing
    but the node arrays is changed then)."""
    npart = pos.shape[0]
    nfree = numnodes  # slot of the next free node
    for i in range(lo, hi):
        epsilon = fsoft[ptype[i]]
        leaf = leaf_of[i]
        th = domain_node_index[leaf]
        parent = -1
        subnode = 0
        while True:
            if th >= npart:  # internal node
                t = th - npart
                subnode = 0
                if pos[i, 0] > nf[t, C0]:
                    subnode += 1
                if pos[i, 1] > nf[t, C1]:
                    subnode += 2
                if pos[i, 2] > nf[t, C2]:
                    subnode += 4
                nn = suns[t, subnode]
                if nn >= 0:
                    parent = th
                    th = nn
                else:
                    suns[t, subnode] = i
                    break
            else:
                # the slot holds a particle: make a new node
                pt = parent - npart
                suns[pt, subnode] = npart + nfree
                plen = np.float64(nf[pt, LEN])
                lenhalf = 0.25 * plen
                cx = np.float64(nf[pt, C0]) + (lenhalf if subnode & 1 else -lenhalf)
                cy = np.float64(nf[pt, C1]) + (lenhalf if subnode & 2 else -lenhalf)
                cz = np.float64(nf[pt, C2]) + (lenhalf if subnode & 4 else -lenhalf)
                _init_node(nf, suns, nfree, 0.5 * plen, cx, cy, cz)
                subnode = 0
                if pos[th, 0] > nf[nfree, C0]:
                    subnode += 1
                if pos[th, 1] > nf[nfree, C1]:
                    subnode += 2
                if pos[th, 2] > nf[nfree, C2]:
                    subnode += 4
                if not notreernd:
                    if nf[nfree, LEN] < 1.0e-3 * epsilon:
                        if rnd_table.shape[0] == 0:
                            return numnodes, NEEDS_RANDOM_TABLE
                        rid = np.float32(np.float32(low_id(pid, i) & 0xffff) + grav_cost[i])
                        subnode = np.int64(8.0 * rnd_table[rnd_index(np.int64(rid))])
                        grav_cost[i] = grav_cost[i] + np.float32(1.0)
                        if subnode >= 8:
                            subnode = 7
                suns[nfree, subnode] = th
                th = npart + nfree
                numnodes += 1
                nfree += 1
                if numnodes >= max_nodes:
                    return numnodes, i
    return numnodes, -1


@numba.njit(cache=True)
def insert_pseudo_particles(npart, max_nodes, nf, suns, domain_node_index, my_start, my_last):
    """`force_insert_pseudo_particles`: top-level leaves of other ranks hang below the
    top-level node that holds their (geometric) centre.  Returns 0 or an error code."""
    nleaves = domain_node_index.shape[0]
    for i in range(nleaves):
        if i >= my_start and i <= my_last:
            continue
        t0 = domain_node_index[i] - npart
        sx = nf[t0, C0]
        sy = nf[t0, C1]
        sz = nf[t0, C2]
        th = npart
        while True:
            if th >= npart + max_nodes:
                return 888
            if th < npart:
                return 889
            t = th - npart
            sub = 0
            if sx > nf[t, C0]:
                sub += 1
            if sy > nf[t, C1]:
                sub += 2
            if sz > nf[t, C2]:
                sub += 4
            nn = suns[t, sub]
            if nn >= 0:
                th = nn
            else:
                suns[t, sub] = npart + max_nodes + i
                break
    return 0


@numba.njit(cache=True, nogil=True, inline="always")  # a call would count references of every array
def _node_moments(t, npart, max_nodes, nf, ni, suns, vs, hmax, maxsoft, pos, mass, vel, ptype,
                  hsml, n_gas, fsoft, unequal, adaptive):
    """The moments of node `t` from its children (all done): centre of mass, mass, velocity,
    hmax, softening flags (double sums of FLOAT products in slot order, stored as FLOAT)."""
    m = 0.0
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    v0 = 0.0
    v1 = 0.0
    v2 = 0.0
    hm = 0.0
    ms = 0.0
    maxsofttype = 7
    diffsoftflag = 0
    for j in range(8):
        p = suns[t, j]
        if p < 0:
            continue
        if p >= npart:
            if p >= npart + max_nodes:
                continue  # pseudo particle: mass still zero
            q = p - npart
            pm = nf[q, MASS]
            m += pm
            s0 += pm * nf[q, S0]
            s1 += pm * nf[q, S1]
            s2 += pm * nf[q, S2]
            v0 += pm * vs[q, 0]
            v1 += pm * vs[q, 1]
            v2 += pm * vs[q, 2]
            if hmax[q] > hm:
                hm = hmax[q]
            if unequal:
                if adaptive:
                    if maxsoft[q] > ms:
                        ms = maxsoft[q]
                else:
                    bf = ni[q, BITFLAGS]
                    diffsoftflag |= (bf >> 5) & 1
                    cst = (bf >> 2) & 7
                    if maxsofttype == 7:
                        maxsofttype = cst
                    elif cst != 7:
                        if fsoft[cst] > fsoft[maxsofttype]:
                            maxsofttype = cst
                            diffsoftflag = 1
                        elif fsoft[cst] < fsoft[maxsofttype]:
                            diffsoftflag = 1
        else:
            pm = mass[p]
            m += pm
            s0 += pm * pos[p, 0]
            s1 += pm * pos[p, 1]
            s2 += pm * pos[p, 2]
            v0 += pm * vel[p, 0]
            v1 += pm * vel[p, 1]
            v2 += pm * vel[p, 2]
            tp = ptype[p]
            if unequal:
                if adaptive:
                    if tp == 0 and p < n_gas:
                        if hsml[p] > ms:
                            ms = hsml[p]
                    elif fsoft[tp] > ms:
                        ms = fsoft[tp]
                else:
                    if maxsofttype == 7:
                        maxsofttype = tp
                    elif fsoft[tp] > fsoft[maxsofttype]:
                        maxsofttype = tp
                        diffsoftflag = 1
                    elif fsoft[tp] < fsoft[maxsofttype]:
                        diffsoftflag = 1
            if tp == 0 and p < n_gas:
                if hsml[p] > hm:
                    hm = hsml[p]
    if m != 0.0:
        s0 /= m
        s1 /= m
        s2 /= m
        v0 /= m
        v1 /= m
        v2 /= m
    else:
        s0 = nf[t, C0]
        s1 = nf[t, C1]
        s2 = nf[t, C2]
    nf[t, S0] = s0
    nf[t, S1] = s1
    nf[t, S2] = s2
    nf[t, MASS] = m
    if unequal and not adaptive:
        ni[t, BITFLAGS] = 4 * maxsofttype + 32 * diffsoftflag
    else:
        ni[t, BITFLAGS] = 0
    maxsoft[t] = ms
    vs[t, 0] = v0
    vs[t, 1] = v1
    vs[t, 2] = v2
    hmax[t] = hm


@numba.njit(cache=True, nogil=True)
def _update_below(start, last, done_last, npart, max_nodes, nf, ni, suns, vs, hmax, maxsoft, pos,
                  mass, vel, ptype, hsml, n_gas, fsoft, unequal, adaptive, nextnode_p, father_p):
    """`force_update_node_recursive` below node `start` (already entered: its sibling and father
    set, `last` the walk's item before its first child), without recursion; returns the walk's
    last item.  A node `q` with `done_last[q - npart] >= 0` (rows beyond `done_last` have none)
    was done already: it is linked in, and the walk goes on from its last item."""
    depth_max = 128
    st_no = np.empty(depth_max, np.int64)
    st_c = np.empty(depth_max, np.int64)
    sp = 0
    st_no[0] = start
    st_c[0] = 0
    while sp >= 0:
        no = st_no[sp]
        t = no - npart
        c = st_c[sp]
        while c < 8 and suns[t, c] < 0:
            c += 1
        if c < 8:
            p = suns[t, c]
            st_c[sp] = c + 1
            jj = c + 1
            while jj < 8 and suns[t, jj] < 0:
                jj += 1
            nextsib = suns[t, jj] if jj < 8 else ni[t, SIBLING]
            # link `last` to `p` (written out: a call in this loop would count array references)
            if last >= npart + max_nodes:
                nextnode_p[last - max_nodes] = p
            elif last >= npart:
                ni[last - npart, NEXTNODE] = p
            else:
                nextnode_p[last] = p
            last = p
            if p >= npart and p < npart + max_nodes:
                q = p - npart
                ni[q, SIBLING] = nextsib
                ni[q, FATHER] = no
                if q < done_last.shape[0] and done_last[q] >= 0:
                    last = done_last[q]
                else:
                    sp += 1
                    st_no[sp] = p
                    st_c[sp] = 0
            elif p < npart:
                father_p[p] = no
            continue
        _node_moments(t, npart, max_nodes, nf, ni, suns, vs, hmax, maxsoft, pos, mass, vel, ptype,
                      hsml, n_gas, fsoft, unequal, adaptive)
        sp -= 1
    return last


@numba.njit(cache=True)
def update_node_data(npart, max_nodes, nf, ni, suns, vs, hmax, maxsoft, pos, mass, vel, ptype,
                     hsml, n_gas, fsoft, unequal, adaptive, nextnode_p, father_p, done_last):
    """`force_update_node_recursive(root, -1, -1)`: node moments in slot order, bitflags,
    sibling / nextnode / father and the particles' Nextnode / Father; the last item of the walk
    gets -1.  Subtrees marked in `done_last` (see :func:`update_leaf_subtrees`) are linked in,
    not done again."""
    ni[0, SIBLING] = -1
    ni[0, FATHER] = -1
    last = _update_below(npart, npart, done_last, npart, max_nodes, nf, ni, suns, vs, hmax,
                         maxsoft, pos, mass, vel, ptype, hsml, n_gas, fsoft, unequal, adaptive,
                         nextnode_p, father_p)
    # terminate the walk
    if last >= npart:
        if last >= npart + max_nodes:
            nextnode_p[last - max_nodes] = -1
        else:
            ni[last - npart, NEXTNODE] = -1
    else:
        nextnode_p[last] = -1


@numba.njit(cache=True)
def set_top_siblings(npart, n_top, ni, suns):
    """Sibling and father of every top-level node (rows `0 .. n_top-1`, each created after its
    father), as the walk of :func:`update_node_data` sets them."""
    ni[0, SIBLING] = -1
    ni[0, FATHER] = -1
    for t in range(n_top):
        for c in range(8):
            p = suns[t, c]
            if p < npart or p >= npart + n_top:
                continue
            jj = c + 1
            while jj < 8 and suns[t, jj] < 0:
                jj += 1
            ni[p - npart, SIBLING] = suns[t, jj] if jj < 8 else ni[t, SIBLING]
            ni[p - npart, FATHER] = npart + t


@numba.njit(cache=True, nogil=True)
def update_leaf_subtrees(leaf_lo, leaf_hi, domain_node_index, done_last, npart, max_nodes, nf, ni,
                         suns, vs, hmax, maxsoft, pos, mass, vel, ptype, hsml, n_gas, fsoft, unequal,
                         adaptive, nextnode_p, father_p):
    """The walk of :func:`update_node_data` below the top-level leaves `leaf_lo .. leaf_hi-1`
    (their siblings set by :func:`set_top_siblings`), each leaf's last item kept in `done_last`.
    Subtrees of different leaves share no node and no particle, so threads may take disjoint
    ranges of leaves."""
    empty = np.full(0, -1, np.int64)
    for leaf in range(leaf_lo, leaf_hi):
        no = domain_node_index[leaf]
        done_last[no - npart] = _update_below(no, no, empty, npart, max_nodes, nf, ni, suns, vs,
                                              hmax, maxsoft, pos, mass, vel, ptype, hsml, n_gas,
                                              fsoft, unequal, adaptive, nextnode_p, father_p)


@numba.njit(cache=True)
def flag_localnodes(npart, ni, domain_node_index, my_start, my_last):
    """`force_flag_localnodes`: bit 0 = top-level node, bit 1 = top-level node with local
    particles."""
    for i in range(domain_node_index.shape[0]):
        no = domain_node_index[i]
        while no >= 0:
            if ni[no - npart, BITFLAGS] & 1:
                break
            ni[no - npart, BITFLAGS] |= 1
            no = ni[no - npart, FATHER]
    for i in range(my_start, my_last + 1):
        no = domain_node_index[i]
        while no >= 0:
            if ni[no - npart, BITFLAGS] & 2:
                break
            ni[no - npart, BITFLAGS] |= 2
            no = ni[no - npart, FATHER]


def tree_bytes(max_part: int, tree_alloc_factor: float, float_bytes: int = 4,
               adaptive: bool = False):
    """(bytes, sizeof(NODE)+sizeof(extNODE)) of `force_treeallocate` for the allocation line
    `\\nAllocated %g MByte for BH-tree. %d\\n\\n` (printed by init on the first allocation)."""
    max_nodes = int(tree_alloc_factor * max_part)
    f = float_bytes
    node = 4 * f + max(32, 4 * f + 16) + (f if adaptive else 0)
    extnode = 4 * f
    size = node + extnode
    nbytes = (max_nodes + 1) * size + (max_part + MAXTOPNODES) * 4 + max_part * 4
    return nbytes, size


def allocation_message(max_part: int, tree_alloc_factor: float, float_bytes: int = 4,
                       adaptive: bool = False) -> str:
    from .logs import c_g  # noqa: PLC0415
    nbytes, size = tree_bytes(max_part, tree_alloc_factor, float_bytes, adaptive)
    return "\nAllocated %s MByte for BH-tree. %d\n\n" % (c_g(nbytes / (1024.0 * 1024.0)), size)


def aligned_zeros(shape, dtype, align=64):
    """np.zeros(shape, dtype) whose data start at a multiple of `align` bytes (cache line)."""
    dtype = np.dtype(dtype)
    nbytes = int(np.prod(shape)) * dtype.itemsize
    raw = np.zeros(nbytes + align, np.uint8)
    start = (-raw.ctypes.data) % align
    return raw[start:start + nbytes].view(dtype).reshape(shape)


def _node_arrays(max_nodes, fdt):
    """The node buffer `nb` (FLOAT, (max_nodes, NODE_WIDTH), C order), its int view `nbi` and
    the views `nf` (columns 0-7) and `ni` (int columns 8-11): one node's floats and ints share
    a row (as GADGET's struct NODE), for the cache during the walk."""
    fdt = np.dtype(fdt)
    idt = np.int32 if fdt.itemsize == 4 else np.int64
    nb = aligned_zeros((max_nodes, NODE_WIDTH), fdt)
    nbi = nb.view(idt)
    return nb, nbi, nb[:, :8], nbi[:, 8:12]


@numba.njit(cache=True, nogil=True)
def place_nodes(npart, n_top, count, dest, nf_src, suns_src, nf, suns, domain_node_index, leaf_lo,
                leaf_hi):
    """Move the nodes `n_top .. n_top+count-1` that one thread built for the top-level leaves
    `leaf_lo .. leaf_hi-1` to the slots `dest ..` of the tree, with every reference to them
    renumbered, and the daughters of those leaves with them."""
    shift = dest - n_top
    first = npart + n_top  # the first node the thread made
    for k in range(count):
        src = n_top + k
        for col in range(LEN, C2 + 1):
            nf[dest + k, col] = nf_src[src, col]
        for j in range(8):
            v = suns_src[src, j]
            suns[dest + k, j] = v + shift if v >= first else v
    for leaf in range(leaf_lo, leaf_hi):
        row = domain_node_index[leaf] - npart
        for j in range(8):
            v = suns_src[row, j]
            suns[row, j] = v + shift if v >= first else v


# The threaded construction splits the particles into ranges of whole top-level leaves; below
# this many particles per thread the threads cost more than they save (1 in make's warm-up,
# kernelcache.warming_up, so that its tiny runs compile the threaded construction).
MIN_PARTICLES_PER_THREAD = 1 if warming_up() else 20000


def thread_cuts(leaf_of, descents, nthreads, min_per_thread=None):
    """Particle cuts `[0, c1, .., n]` for building the tree on several threads, or None.  The
    tree's slots are numbered in insertion order; when every top-level leaf's particles are
    contiguous (`descents == 0`, the Peano-Hilbert order of a collisionless run), the nodes of
    the leaves of one range of particles take consecutive slots, so a thread can build them
    alone and the slots be shifted afterwards.  Cuts fall between leaves."""
    n = leaf_of.shape[0]
    minimum = MIN_PARTICLES_PER_THREAD if min_per_thread is None else min_per_thread
    nparts = min(nthreads, n // max(1, minimum))
    if descents or nparts < 2:
        return None
    cuts = [0]
    for part in range(1, nparts):
        leaf = leaf_of[part * n // nparts]
        cut = int(np.searchsorted(leaf_of, leaf, side="left"))
        if cut <= cuts[-1]:
            cut = int(np.searchsorted(leaf_of, leaf, side="right"))
        if cuts[-1] < cut < n:
            cuts.append(cut)
    cuts.append(n)
    return cuts if len(cuts) > 2 else None


def leaf_ranges(leaf_of, cuts):
    """The top-level leaves of each range of particles (consecutive, from the first leaf with
    particles to the last)."""
    bounds = [int(leaf_of[c]) for c in cuts[:-1]] + [int(leaf_of[-1]) + 1]
    return list(zip(bounds[:-1], bounds[1:]))


_WORKERS = {"pool": None, "size": 0}  # threads kept from one tree build to the next


def _worker_pool(size):
    """A pool of at least `size` threads (starting a thread costs a few tenths of a millisecond,
    a noticeable part of a small tree's construction)."""
    if _WORKERS["size"] < size:
        _WORKERS["pool"] = concurrent.futures.ThreadPoolExecutor(size, thread_name_prefix="pygadget2-tree")
        _WORKERS["size"] = size
    return _WORKERS["pool"]


def in_threads(task, n):
    """[task(0), .., task(n-1)]: task(0) in this thread, the others on the worker threads (the
    kernels they call release the GIL).  Returns when all are done, also when one raised."""
    futures = [_worker_pool(n - 1).submit(task, part) for part in range(1, n)]
    try:
        first = task(0)
    finally:
        concurrent.futures.wait(futures)
    return [first] + [future.result() for future in futures]


def _insert_in_threads(P, pid, fsoft, rnd_table, notreernd, leaf_of, cuts, leaves, dni, nf, suns,
                       n_top, max_nodes):
    """`insert_particles` for the ranges of `cuts`, one thread each: the first range builds in
    place, the others in scratch node arrays (with a copy of the top-level nodes) whose nodes
    then move behind the earlier ones.  Returns the number of nodes, or None if the tree is
    full (the caller builds again on one thread, for GADGET-2's failing particle)."""
    nparts = len(cuts) - 1
    arrays = [(nf, suns)]
    for _part in range(1, nparts):
        nf_part = np.empty((max_nodes, NODE_WIDTH), nf.dtype)[:, :8]  # the type of nf: one compiled kernel
        suns_part = np.empty((max_nodes, 8), np.int32)
        nf_part[:n_top] = nf[:n_top]
        suns_part[:n_top] = suns[:n_top]
        arrays.append((nf_part, suns_part))

    def insert(part):
        return insert_particles(P.pos, P.type, pid, P.grav_cost, fsoft, rnd_table, notreernd, leaf_of,
                                cuts[part], cuts[part + 1], dni, arrays[part][0], arrays[part][1],
                                n_top, max_nodes)

    results = in_threads(insert, nparts)
    if any(failed == NEEDS_RANDOM_TABLE for _n, failed in results):
        raise RandomTableNeeded()
    counts = [numnodes - n_top for numnodes, _failed in results]
    if any(failed >= 0 for _n, failed in results) or n_top + sum(counts) >= max_nodes:
        return None
    dest = n_top + counts[0]
    for part in range(1, nparts):
        place_nodes(P.n, n_top, counts[part], dest, arrays[part][0], arrays[part][1], nf, suns, dni,
                    leaves[part][0], leaves[part][1])
        dest += counts[part]
    return dest


def force_treebuild(P, hsml, n_gas, domain, fsoft, rnd_table, max_nodes, unequal, adaptive,
                    notreernd, rank=0, nthreads=None):
    """`force_treebuild_single`: the local tree of the particles `P` (a `Particles`) on the
    cube and top-level tree of `domain` (a `domain.DomainState`), with the other ranks'
    top-level leaves as (still massless) pseudo-particles.  `P.grav_cost` is updated by the
    tiny-node re-routing.  The caller then updates the pseudo-particles
    (:func:`update_pseudoparticles`) and flags the top-level nodes (:func:`flag_local`).
    With `nthreads` (default numba's) above 1 and whole leaves in particle ranges
    (:func:`thread_cuts`), the insertion and the node moments run on threads: the same
    slots, the same tree, the same bits."""
    npart = P.n
    fdt = P.pos.dtype
    nb, nbi, nf, ni = _node_arrays(max_nodes, fdt)
    # every node's row is set to -1 when the node is created (_init_node), so rows of nodes
    # never created are never touched and cost no resident memory
    suns = np.empty((max_nodes, 8), np.int32)
    suns[0, :] = -1
    vs = np.zeros((max_nodes, 3), fdt)
    hmax = np.zeros(max_nodes, fdt)
    maxsoft = np.zeros(max_nodes, fdt)
    nleaves = domain.n_topleaves
    nextnode_p = np.full(npart + nleaves, -1, np.int32)
    father_p = np.full(npart, -1, np.int32)
    dni = np.zeros(nleaves, np.int64)
    nf[0, LEN] = domain.length
    nf[0, C0:C2 + 1] = domain.center
    fsoft = np.asarray(fsoft, np.float64)
    rnd_table = np.zeros(0) if rnd_table is None else np.asarray(rnd_table, np.float64)
    n_top = create_empty_nodes(npart, nf, suns, domain.top_daughter, domain.top_leaf, dni, max_nodes)
    if n_top < 0:
        raise TreeFull(11, "task %d: maximum number %d of tree-nodes reached.\nin create empty nodes\n"
                       % (rank, max_nodes), collective=False)
    leaf_of, descents = leaves_of_positions(P.pos, np.asarray(domain.corner, np.float64),
                                            float(domain.fac), domain.top_daughter, domain.top_size,
                                            domain.top_startkey, domain.top_leaf)
    pid = id_words(P.id)
    cuts = thread_cuts(leaf_of, descents, numba.get_num_threads() if nthreads is None else nthreads)
    if cuts is not None:
        leaves = leaf_ranges(leaf_of, cuts)
        grav_cost = P.grav_cost.copy() if rnd_table.shape[0] and not notreernd else None
        numnodes = _insert_in_threads(P, pid, fsoft, rnd_table, bool(notreernd), leaf_of, cuts, leaves,
                                      dni, nf, suns, n_top, max_nodes)
        if numnodes is None:  # full: GADGET-2's failing particle comes from the one-thread build
            if grav_cost is not None:
                P.grav_cost[:] = grav_cost
            return force_treebuild(P, hsml, n_gas, domain, fsoft, rnd_table, max_nodes, unequal,
                                   adaptive, notreernd, rank, nthreads=1)
    else:
        numnodes, failed = insert_particles(P.pos, P.type, pid, P.grav_cost, fsoft, rnd_table,
                                            bool(notreernd), leaf_of, 0, npart, dni, nf, suns, n_top,
                                            max_nodes)
        if failed == NEEDS_RANDOM_TABLE:
            raise RandomTableNeeded()
        if failed >= 0:
            raise TreeFull(1, "task %d: maximum number %d of tree-nodes reached.\nfor particle %d\n"
                           % (rank, max_nodes, failed), collective=False)
    status = insert_pseudo_particles(npart, max_nodes, nf, suns, dni, domain.my_start,
                                     domain.my_last)
    if status:
        raise EndRun(status, "", collective=False)
    if hsml is None or n_gas == 0:
        hsml = np.zeros(0, fdt)
    moments = (P.pos, P.mass, P.vel, P.type, hsml, n_gas, fsoft, bool(unequal), bool(adaptive),
               nextnode_p, father_p)
    done_last = np.full(0, -1, np.int64)
    if cuts is not None:
        done_last = np.full(n_top, -1, np.int64)
        set_top_siblings(npart, n_top, ni, suns)
        in_threads(lambda part: update_leaf_subtrees(leaves[part][0], leaves[part][1], dni, done_last,
                                                     npart, max_nodes, nf, ni, suns, vs, hmax, maxsoft,
                                                     *moments), len(leaves))
    update_node_data(npart, max_nodes, nf, ni, suns, vs, hmax, maxsoft, *moments, done_last)
    return Tree(npart=npart, max_nodes=max_nodes, numnodes=int(numnodes), nf=nf, ni=ni, vs=vs,
                nb=nb, nbi=nbi,
                hmax=hmax, maxsoft=maxsoft, nextnode_p=nextnode_p, father_p=father_p,
                domain_node_index=dni, my_start=domain.my_start, my_last=domain.my_last)


# --------------------------------------------------------------------------------------------
# walk
# --------------------------------------------------------------------------------------------

@numba.njit(cache=True, nogil=True)
def spline_force_factor(u):
    """The softened force kernel of algorithms.md §2 (GADGET's decimal literals): for
    u = r/h < 1 the force factor is `m · h^-3 · spline_force_factor(u)` (times the separation)."""
    if u < 0.5:
        return 10.666666666667 + u * u * (32.0 * u - 38.4)
    return (21.333333333333 - 48.0 * u + 38.4 * u * u - 10.666666666667 * u * u * u
            - 0.066666666667 / (u * u * u))


@numba.njit(cache=True, nogil=True)
def spline_potential_factor(u):
    """The softened potential kernel of algorithms.md §2: for u = r/h < 1 the potential is
    `m · h^-1 · spline_potential_factor(u)`."""
    if u < 0.5:
        return -2.8 + u * u * (5.333333333333 + u * u * (6.4 * u - 9.6))
    return (-3.2 + 0.066666666667 / u
            + u * u * (10.666666666667 + u * (-16.0 + u * (9.6 - 2.133333333333 * u))))


NTAB = 1000  # length of the short-range (erfc) tables of the TreePM walk
_NO_TYPES = np.zeros(6)
_NO_TABLE = np.zeros(NTAB, np.float32)


@numba.njit(cache=True)
def shortrange_tables():
    """`force_treeallocate`'s float tables of the TreePM split: for u = 3/NTAB·(i + ½),
    erfc(u) + 2u/√π·exp(−u²) (force) and erfc(u) (potential)."""
    force = np.empty(NTAB, np.float32)
    potential = np.empty(NTAB, np.float32)
    for i in range(NTAB):
        u = 3.0 / NTAB * (i + 0.5)
        force[i] = math.erfc(u) + 2.0 * u / math.sqrt(math.pi) * math.exp(-u * u)
        potential[i] = math.erfc(u)
    return force, potential


class WalkTargets(NamedTuple):
    """The targets of a walk: local particles, or particles imported from other ranks."""

    pos: np.ndarray  # (m,3) FLOAT
    type: np.ndarray  # (m,) int32
    soft: np.ndarray  # (m,) double: Hsml of gas targets (ADAPTIVE_GRAVSOFT_FORGAS), else 0
    old_acc: np.ndarray  # (m,) FLOAT


class WalkTree(NamedTuple):
    """What the walk reads of the tree (:func:`walk_tree`)."""

    nb: np.ndarray  # the tree's node buffer (FLOAT, row = no - npart)
    nbi: np.ndarray  # its int view (NB_BITFLAGS, NB_SIBLING, NB_NEXTNODE)
    pos: np.ndarray  # the particles' positions, masses and types (FLOAT, FLOAT, int32)
    mass: np.ndarray
    ptype: np.ndarray
    nextnode_p: np.ndarray  # Nextnode of the particles (and pseudo-particles after them)
    maxsoft: np.ndarray
    nextnode_pseudo: np.ndarray  # Nextnode of the pseudo-particles
    hsml: np.ndarray  # Hsml of the local gas particles (ADAPTIVE_GRAVSOFT_FORGAS)
    domain_task: np.ndarray  # int64, rank of each top-level leaf
    fsoft: np.ndarray  # ForceSoftening (double, per type)
    npart: int
    max_nodes: int
    n_gas: int


class WalkParams(NamedTuple):
    err_tol_force_acc: float
    theta: float  # ErrTolTheta (0: the relative criterion)
    boxsize: float
    # TreePM (short-range walk): per target type the cut-off Rcut, Rcut² and the table factor
    # 0.5/Asmth·(NTAB/3.0) (Asmth[1]/Rcut[1] for the PLACEHIGHRESREGION types), the erfc tables
    rcut: np.ndarray = _NO_TYPES
    rcut2: np.ndarray = _NO_TYPES
    asmthfac: np.ndarray = _NO_TYPES
    shortrange_force: np.ndarray = _NO_TABLE
    shortrange_pot: np.ndarray = _NO_TABLE
    # periodic tree without PMGRID: the scaled Ewald tables and 2·EN/BoxSize
    ewald_table: np.ndarray = NO_TABLES.table
    fac_intp: float = 0.0


class WalkResults(NamedTuple):
    acc: np.ndarray  # (m,3), the sums stored as acc_dtype
    pot: np.ndarray  # (m,) double
    cost: np.ndarray  # (m,) int32 interactions (of one target's walk)
    export_flags: np.ndarray  # (m, NTask) uint8
    ewald_cost: np.ndarray  # (m,) int64 interactions of the Ewald-correction walk


class WalkFlags(NamedTuple):
    """The compile-time switches of a walk kernel (one compiled kernel per combination)."""

    unequal: bool = False
    adaptive: bool = False
    periodic: bool = False
    want_pot: bool = False
    relative: bool = False
    mode: int = 0
    pseudo: bool = True
    ewald: bool = False  # PERIODIC without PMGRID: the Ewald correction (second walk / potcorr)
    shortrange: bool = False  # PMGRID: force_treeevaluate(_potential)_shortrange


@numba.njit(cache=True, nogil=True, inline="always")
def lowest_bit(bits):
    """Index of the lowest set bit of a non-zero unsigned mask (of a packet walk: uint32 in
    ngb, uint64 here)."""
    return np.int64(trailing_zeros(bits))


@numba.njit(cache=True, nogil=True, inline="always")
def _lane_span(mask):
    """The lanes [lo, hi) of a packet that hold every bit of `mask`, widened to whole groups
    of eight (a 512-bit register of doubles: with this machine's AVX-512, groups of eight made
    the walks of lcdm_gas and galaxy 1.05x faster than groups of four; groups of sixteen or
    the whole packet were slower)."""
    lo = lowest_bit(mask) & ~np.int64(7)
    hi = ((np.int64(63) - np.int64(leading_zeros(mask))) | np.int64(7)) + 1
    return lo, hi


@numba.njit(cache=True, nogil=True, inline="always")
def _nearest(d, periodic, boxsize, boxhalf):
    if periodic:
        if d > boxhalf:
            return d - boxsize
        if d < -boxhalf:
            return d + boxsize
    return d


# The walk reads the tree's node buffer `nb` (FLOAT values) and its int view `nbi` (bitflags,
# sibling, nextnode) in place, row `no - npart`, and a particle's x, y, z, m, type and next
# item from the particle arrays and `nextnode_p` themselves, as GADGET-2 reads Nodes[] and
# P[]: no per-walk copy (at 10^6 particles a copy of the rows held another 48 bytes per particle
# and node).  The opening tests form their products of FLOAT values (m·len², 0.6·len, len²) as
# they read them, in the precision GADGET-2 forms them.


@numba.njit(cache=True, nogil=True, inline="always")
def _open_bh(nb, t):
    """len² in FLOAT, as `force_treeevaluate` forms it."""
    return nb[t, LEN] * nb[t, LEN]


@numba.njit(cache=True, nogil=True, inline="always")
def _open_rel(nb, t):
    """mass·len² in double (`nop->u.d.mass * nop->len * nop->len` with a double left operand)."""
    return np.float64(nb[t, MASS]) * nb[t, LEN] * nb[t, LEN]


def check_walk_size(tree):
    """The walk's item indices are int32 (as GADGET's): refuse a tree beyond them."""
    if tree.npart + tree.max_nodes + tree.domain_node_index.shape[0] >= 2 ** 31:
        raise EndRun(1, "pygadget2: more than 2^31 tree items (particles + nodes) are not "
                        "supported by the tree walk\n", collective=False)


PACKET = 64  # targets walking the tree together (the bits of one uint64 mask)
PACKET_STACK = 1024  # nested subsets of a packet (far beyond any tree's depth)
# a packet's lanes on the walk's stack (see stackbuf): one row and eight rows (by softening type)
_lanes_f64 = stack_array_maker(np.float64, PACKET)
_lanes_i64 = stack_array_maker(np.int64, PACKET)
_lane_rows_f64 = stack_array_maker(np.float64, 8 * PACKET)


@numba.njit(cache=True, nogil=True, inline="always")
def _interaction(dx, dy, dz, r2, mass, h, h_inv, h3_inv, recompute_inv, want_pot, shortrange, ewald,
                 asmthfac, shortrange_force, shortrange_pot, ewald_table, fac_intp):
    """One particle-particle or particle-node term of `force_treeevaluate*`: (ax, ay, az,
    pot, ewald pot, counted) to add, in GADGET's arithmetic; `recompute_inv` for the adaptive
    softening, whose 1/h is formed per interaction."""
    r = np.sqrt(r2)
    if want_pot:
        fac = 1.0
        if shortrange:
            tabindex = np.int64(r * asmthfac)
            if tabindex >= NTAB:
                return 0.0, 0.0, 0.0, 0.0, 0.0, False
            fac = np.float64(shortrange_pot[tabindex])
        if r >= h:  # (a - b and a + (-b) are the same in IEEE arithmetic)
            if shortrange:
                p = -(fac * mass / r)
            else:
                p = -(mass / r)
        else:
            if recompute_inv:
                h_inv = 1.0 / h
            if shortrange:
                p = fac * mass * h_inv * spline_potential_factor(r * h_inv)
            else:
                p = mass * h_inv * spline_potential_factor(r * h_inv)
        pe = 0.0
        if ewald:
            pe = mass * ewald_pot_corr(dx, dy, dz, ewald_table, fac_intp)
        return 0.0, 0.0, 0.0, p, pe, True
    if r >= h:
        fac = mass / (r2 * r)
    else:
        if recompute_inv:
            h_inv = 1.0 / h
            h3_inv = h_inv * h_inv * h_inv
        fac = mass * h3_inv * spline_force_factor(r * h_inv)
    if shortrange:
        tabindex = np.int64(asmthfac * r)
        if tabindex >= NTAB:
            return 0.0, 0.0, 0.0, 0.0, 0.0, False
        fac *= np.float64(shortrange_force[tabindex])
    return dx * fac, dy * fac, dz * fac, 0.0, 0.0, True


@numba.njit(cache=True, nogil=True, inline="always")
def _softened_lanes(lanes, sx, sy, sz, mass, px, py, pz, hinv_row, h3inv_row, ax, ay, az, periodic,
                    boxsize, boxhalf, shortrange, asmthfac, shortrange_force):
    """The terms of the lanes in the bit mask `lanes` (within their softening h: r < h) of a
    particle or node at (sx, sy, sz) of mass `mass`, added to their sums one at a time
    (`shortrange`: times the erfc table's factor at lane j's `asmthfac[j]·r`, which the caller
    has found inside the table)."""
    while lanes:
        j = lowest_bit(lanes)
        lanes &= lanes - np.uint64(1)
        _, dx, dy, dz, r2 = _lane_separation(np.uint64(0), j, sx, sy, sz, px, py, pz, periodic, boxsize, boxhalf)
        r = np.sqrt(r2)
        fac = mass * h3inv_row[j] * spline_force_factor(r * hinv_row[j])
        if shortrange:
            fac *= np.float64(shortrange_force[np.int64(asmthfac[j] * r)])
        ax[j] += dx * fac
        ay[j] += dy * fac
        az[j] += dz * fac


@numba.njit(cache=True, nogil=True, inline="always")
def _lane_separation(mask, j, sx, sy, sz, px, py, pz, periodic, boxsize, boxhalf):
    """Whether lane j is in `mask`, and its separation (dx, dy, dz, r2) from (sx, sy, sz)."""
    live = ((mask >> np.uint64(j)) & np.uint64(1)) != 0
    dx = _nearest(sx - px[j], periodic, boxsize, boxhalf)
    dy = _nearest(sy - py[j], periodic, boxsize, boxhalf)
    dz = _nearest(sz - pz[j], periodic, boxsize, boxhalf)
    return live, dx, dy, dz, dx * dx + dy * dy + dz * dz


@numba.njit(cache=True, nogil=True, inline="always")
def _in_table(live, r, asmthfac, shortrange, shortrange_force):
    """Whether a live lane's term at distance r counts (the short-range walk drops a term
    whose table index `(int)(asmthfac·r)` reaches NTAB), and the table factor it takes (1
    without `shortrange`).  The index is formed only where it is inside the table: the
    discarded lanes of a vector loop may hold any r."""
    if not shortrange:
        return live, 1.0
    x = asmthfac * r
    inside = x < NTAB  # (int)x < NTAB for x >= 0
    return live & inside, np.float64(shortrange_force[np.int64(x) if inside else 0])


@numba.njit(cache=True, nogil=True, inline="always")
def _outside_rcut_lane(r2, rcut2, rcut, cx, cy, cz, px, py, pz, half_len, periodic, boxsize, boxhalf):
    """`_outside_rcut` without branches for one lane of a vector loop: beyond Rcut² and with the
    node's centre further than Rcut + len/2 in some coordinate."""
    eff = rcut + half_len
    dcx = _nearest(cx - px, periodic, boxsize, boxhalf)
    dcy = _nearest(cy - py, periodic, boxsize, boxhalf)
    dcz = _nearest(cz - pz, periodic, boxsize, boxhalf)
    far_box = (dcx < -eff) | (dcx > eff) | (dcy < -eff) | (dcy > eff) | (dcz < -eff) | (dcz > eff)
    return (r2 > rcut2) & far_box


@numba.njit(cache=True, nogil=True)
def _lane_softenings(nq, tp, h0, hinv0, h3inv0, unequal, hpair_t, hraise_t, hinv_t, h3inv_t, hp, hr2, hpi,
                     hp3):
    """Fill the (8, PACKET) arrays `hp`, `hr2`, `hpi`, `hp3` for the vector loops of a packet of
    `nq` targets of types `tp`: row k, lane j holds the softening h of lane j against a partner
    of softening type k, h² where h is raised above the target's own softening (else 0: no
    separation is below it), 1/h and 1/h³ (UNEQUALSOFTENINGS: `_softening_tables`' values);
    without UNEQUALSOFTENINGS every row holds the target's own (`h0`, `hinv0`, `h3inv0`).  Row 7
    (a node without a softening type: the lane-by-lane walk takes it) and the unused lanes hold
    h = 1."""
    hp[:] = 1.0
    hr2[:] = 0.0
    hpi[:] = 1.0
    hp3[:] = 1.0
    for k in range(8):
        for j in range(nq):
            if not unequal:
                hp[k, j], hpi[k, j], hp3[k, j] = h0[j], hinv0[j], h3inv0[j]
            elif k < 6:
                i = tp[j]
                hp[k, j], hpi[k, j], hp3[k, j] = hpair_t[i, k], hinv_t[i, k], h3inv_t[i, k]
                if hraise_t[i, k]:
                    hr2[k, j] = hpair_t[i, k] * hpair_t[i, k]


def _make_walk_kernel(unequal, adaptive, periodic, want_pot, relative, mode, pseudo=True, ewald=False,
                      shortrange=False, vector=None):
    """The parallel walk over a list of targets, compiled for one option set: the flags are
    compile-time constants of the closure, so their branches vanish (numba caches each option
    set separately; the closure must capture nothing but these plain flags, or its cache key
    would change from one process to the next).  `pseudo`: the tree may hold pseudo-particles
    (top-level leaves of other ranks).  `shortrange`: the TreePM walk (Rcut box test, erfc
    table factor, interactions beyond the table dropped); `ewald`: the Ewald correction (the
    correction walk after each force walk, `m·potcorr` per potential interaction).

    Packets of PACKET consecutive targets walk the tree together: a bit mask says which of
    them are still inside the current subtree.  At a node each target of the mask makes its
    own walk's decision (open, use, or skip); the packet descends with the openers and takes
    the others up again at the node's sibling (a stack of (sibling, mask)).  So every target
    meets exactly the nodes and particles of its own walk, in the same order, and its sums
    have the same bits; the tree rows are read once per packet instead of once per target.

    `vector` (the default wherever the option set allows it: the force walk, PMGRID's
    short-range one too, without ADAPTIVE_GRAVSOFT_FORGAS): at a node or particle, all lanes
    of the packet between its lowest and highest bit are computed at once, with no branch, so
    that the compiler forms them eight at a time in SIMD registers; the decisions and terms of
    lanes outside the mask are discarded, and the few terms within a softening length are
    added one lane at a time afterwards.  Each lane still adds exactly its own walk's terms in
    its own order: a discarded term adds +0.0, which leaves the bits of a sum alone (the sums
    start at +0.0 and so never become -0.0)."""

    if vector is None:
        vector = not (adaptive or want_pot)
    elif vector and (adaptive or want_pot):
        raise ValueError("the vector walk has no ADAPTIVE_GRAVSOFT_FORGAS or potential form")

    @numba.njit(cache=True, parallel=True, error_model="numpy")
    def walk_kernel(targets, tree, params, results):
        """For each target q of the WalkTargets `targets` (position, type, gas softening `soft`
        (ADAPTIVE_GRAVSOFT_FORGAS), OldAcc): the walk of the WalkTree `tree` of GADGET's
        `force_treeevaluate` (or `force_treeevaluate_potential` if `want_pot`; the
        `_shortrange` variants with `shortrange`) with `aold = ErrTolForceAcc·OldAcc` and
        `theta` = ErrTolTheta (BH criterion unless `relative`).  `mode` 0 = local targets
        (pseudo-particles set `export_flags[q, task] = 1`), 1 = imported targets.  Results go
        to the WalkResults `results`: acc / pot / cost (the number of interactions, -1 signals
        the endrun(986/988) of a massive node without softening type) / ewald_cost."""
        tpos, ttype, tsoft, toldacc = targets.pos, targets.type, targets.soft, targets.old_acc
        nb, nbi, maxsoft, hsml, fsoft = tree.nb, tree.nbi, tree.maxsoft, tree.hsml, tree.fsoft
        ppos, pmass, ptype, pnext = tree.pos, tree.mass, tree.ptype, tree.nextnode_p
        nextnode_pseudo, domain_task = tree.nextnode_pseudo, tree.domain_task
        npart, max_nodes, n_gas = tree.npart, tree.max_nodes, tree.n_gas
        errtolforceacc, theta, boxsize = params.err_tol_force_acc, params.theta, params.boxsize
        sr_force, sr_pot, ewald_table, fac_intp = (params.shortrange_force, params.shortrange_pot,
                                                   params.ewald_table, params.fac_intp)
        acc, pot, cost, export_flags = results.acc, results.pot, results.cost, results.export_flags
        ewald_cost = results.ewald_cost
        m = tpos.shape[0]
        boxhalf = 0.5 * boxsize
        hpair_t, hraise_t, hinv_t, h3inv_t = _softening_tables(fsoft)
        # packets handed out one at a time (the caller sets the parallel chunk size to 1): the
        # cost per packet varies a lot
        for b in numba.prange((m + PACKET - 1) // PACKET):
            q0 = b * PACKET
            nq = min(PACKET, m - q0)
            px = numba.carray(_lanes_f64(), PACKET)
            py = numba.carray(_lanes_f64(), PACKET)
            pz = numba.carray(_lanes_f64(), PACKET)
            soft = np.empty(PACKET)
            aold = numba.carray(_lanes_f64(), PACKET)
            h0 = np.empty(PACKET)  # a target's softening of all interactions without UNEQUALSOFTENINGS
            hinv0 = np.empty(PACKET)
            h3inv0 = np.empty(PACKET)
            tp = np.empty(PACKET, np.int64)
            ax = numba.carray(_lanes_f64(), PACKET)
            ay = numba.carray(_lanes_f64(), PACKET)
            az = numba.carray(_lanes_f64(), PACKET)
            nint = numba.carray(_lanes_i64(), PACKET)
            for j in range(PACKET):  # (a slice assignment here made the walk 1.4x slower, measured)
                ax[j] = ay[j] = az[j] = 0.0
                nint[j] = 0
            pt_ = np.zeros(PACKET)
            failed = np.zeros(PACKET, np.bool_)
            for j in range(nq):
                q = q0 + j
                tp[j] = ttype[q]
                px[j] = np.float64(tpos[q, 0])
                py[j] = np.float64(tpos[q, 1])
                pz[j] = np.float64(tpos[q, 2])
                soft[j] = np.float64(tsoft[q])
                aold[j] = errtolforceacc * np.float64(toldacc[q])
                h0[j] = soft[j] if (adaptive and tp[j] == 0) else fsoft[tp[j]]
                hinv0[j] = 1.0 / h0[j] if h0[j] > 0 else 0.0
                h3inv0[j] = hinv0[j] * hinv0[j] * hinv0[j]
            if vector:
                for j in range(nq, PACKET):  # the vector loops also compute the unused lanes
                    px[j] = py[j] = pz[j] = aold[j] = 0.0
                hp = numba.carray(_lane_rows_f64(), (8, PACKET))
                hr2 = numba.carray(_lane_rows_f64(), (8, PACKET))
                hpi = numba.carray(_lane_rows_f64(), (8, PACKET))
                hp3 = numba.carray(_lane_rows_f64(), (8, PACKET))
                _lane_softenings(nq, tp, h0, hinv0, h3inv0, unequal, hpair_t, hraise_t, hinv_t, h3inv_t,
                                 hp, hr2, hpi, hp3)
                # the short-range walk's Rcut, Rcut² and table factor of each lane's type
                lrcut = numba.carray(_lanes_f64(), PACKET)
                lrcut2 = numba.carray(_lanes_f64(), PACKET)
                lasmth = numba.carray(_lanes_f64(), PACKET)
                for j in range(PACKET):
                    lrcut[j] = lrcut2[j] = lasmth[j] = 0.0
                    if shortrange and j < nq:
                        lrcut[j] = params.rcut[tp[j]]
                        lrcut2[j] = params.rcut2[tp[j]]
                        lasmth[j] = params.asmthfac[tp[j]]
            stack_node = np.empty(PACKET_STACK, np.int64)
            stack_mask = np.empty(PACKET_STACK, np.uint64)
            sp = 0
            mask = np.uint64(0xFFFFFFFFFFFFFFFF) if nq == PACKET else (np.uint64(1) << np.uint64(nq)) - np.uint64(1)
            no = npart
            while no >= 0:
                while sp > 0 and stack_node[sp - 1] == no:  # back at the sibling of a subtree
                    sp -= 1
                    mask = stack_mask[sp]
                if pseudo:
                    if no >= npart + max_nodes:  # pseudo particle
                        if mode == 0:
                            task = domain_task[no - (npart + max_nodes)]
                            mm = mask
                            while mm:
                                export_flags[q0 + lowest_bit(mm), task] = 1
                                mm &= mm - np.uint64(1)
                        no = nextnode_pseudo[no - (npart + max_nodes)]
                        continue
                if no < npart:
                    t = np.uint64(no)
                    sx = np.float64(ppos[t, 0])
                    sy = np.float64(ppos[t, 1])
                    sz = np.float64(ppos[t, 2])
                    mass = np.float64(pmass[t])
                    pt = ptype[t]
                    if vector:  # every lane of the span at once, unused ones discarded
                        lo, hi = _lane_span(mask)
                        near = np.uint64(0)
                        for j in range(lo, hi):
                            live, dx, dy, dz, r2 = _lane_separation(mask, j, sx, sy, sz, px, py, pz, periodic, boxsize, boxhalf)
                            r = np.sqrt(r2)
                            counted, tab = _in_table(live, r, lasmth[j], shortrange, sr_force)
                            fac = mass / (r2 * r)
                            if shortrange:
                                fac *= tab
                            far = counted & (r >= hp[pt, j])
                            ax[j] += dx * fac if far else 0.0
                            ay[j] += dy * fac if far else 0.0
                            az[j] += dz * fac if far else 0.0
                            nint[j] += np.int64(counted)
                            near |= np.uint64(counted & ~far) << np.uint64(j)
                        _softened_lanes(near, sx, sy, sz, mass, px, py, pz, hpi[pt], hp3[pt], ax, ay, az,
                                        periodic, boxsize, boxhalf, shortrange, lasmth, sr_force)
                        no = pnext[t]
                        continue
                    mm = mask
                    while mm:
                        j = lowest_bit(mm)
                        mm &= mm - np.uint64(1)
                        dx = _nearest(sx - px[j], periodic, boxsize, boxhalf)
                        dy = _nearest(sy - py[j], periodic, boxsize, boxhalf)
                        dz = _nearest(sz - pz[j], periodic, boxsize, boxhalf)
                        r2 = dx * dx + dy * dy + dz * dz
                        h = h0[j]
                        h_inv = hinv0[j]
                        h3_inv = h3inv0[j]
                        if unequal:
                            if adaptive:
                                h = soft[j] if tp[j] == 0 else fsoft[tp[j]]
                                if pt == 0 and no < n_gas:
                                    if h < hsml[t]:
                                        h = hsml[t]
                                elif h < fsoft[pt]:
                                    h = fsoft[pt]
                            else:
                                h = hpair_t[tp[j], pt]
                                h_inv = hinv_t[tp[j], pt]
                                h3_inv = h3inv_t[tp[j], pt]
                        # (the accumulation below stays written out twice: a helper taking the
                        # packet's arrays made the two-thread walk 1.6x slower, measured)
                        fx, fy, fz, p, pe, counted = _interaction(
                            dx, dy, dz, r2, mass, h, h_inv, h3_inv, unequal and adaptive, want_pot, shortrange,
                            ewald, params.asmthfac[tp[j]] if shortrange else 0.0, sr_force, sr_pot,
                            ewald_table, fac_intp)
                        if counted:
                            ax[j] += fx
                            ay[j] += fy
                            az[j] += fz
                            pt_[j] += p
                            if ewald and want_pot:
                                pt_[j] += pe
                            nint[j] += 1
                    no = pnext[t]
                    continue
                t = np.uint64(no - npart)
                sx = np.float64(nb[t, S0])
                sy = np.float64(nb[t, S1])
                sz = np.float64(nb[t, S2])
                mass = np.float64(nb[t, MASS])
                bf = nbi[t, NB_BITFLAGS]
                if mode == 1:
                    if (bf & 3) == 1:
                        no = nbi[t, NB_SIBLING]
                        continue
                openers = np.uint64(0)
                mst = (bf >> 2) & 7 if unequal else 0
                if vector and mst != 7:  # every lane of the span at once, unused ones discarded
                    raise_opens = ((bf >> 5) & 1) != 0
                    mlen2 = _open_rel(nb, t)
                    len2 = _open_bh(nb, t)
                    lim = 0.60 * nb[t, LEN]
                    cx = nb[t, C0]
                    cy = nb[t, C1]
                    cz = nb[t, C2]
                    half_len = 0.5 * nb[t, LEN]
                    lo, hi = _lane_span(mask)
                    near = np.uint64(0)
                    for j in range(lo, hi):
                        live, dx, dy, dz, r2 = _lane_separation(mask, j, sx, sy, sz, px, py, pz, periodic, boxsize, boxhalf)
                        if shortrange:  # a node beyond Rcut is skipped, neither opened nor used
                            live = live & ~_outside_rcut_lane(r2, lrcut2[j], lrcut[j], cx, cy, cz, px[j], py[j],
                                                              pz[j], half_len, periodic, boxsize, boxhalf)
                        if relative:
                            op = (mlen2 > r2 * r2 * aold[j]) | ((abs(cx - px[j]) < lim) & (abs(cy - py[j]) < lim)
                                                                & (abs(cz - pz[j]) < lim))
                        else:
                            op = len2 > r2 * theta * theta
                        h = hp[mst, j]
                        if unequal:
                            op = op | ((r2 < hr2[mst, j]) & raise_opens)
                        use = live & (~op)
                        if mode == 1:
                            use = use & ((bf & 1) == 0)
                        r = np.sqrt(r2)
                        counted, tab = _in_table(use, r, lasmth[j], shortrange, sr_force)
                        fac = mass / (r2 * r)
                        if shortrange:
                            fac *= tab
                        far = counted & (r >= h)
                        ax[j] += dx * fac if far else 0.0
                        ay[j] += dy * fac if far else 0.0
                        az[j] += dz * fac if far else 0.0
                        nint[j] += np.int64(counted)
                        near |= np.uint64(counted & ~far) << np.uint64(j)
                        openers |= np.uint64(live & op) << np.uint64(j)
                    _softened_lanes(near, sx, sy, sz, mass, px, py, pz, hpi[mst], hp3[mst], ax, ay, az,
                                    periodic, boxsize, boxhalf, shortrange, lasmth, sr_force)
                    mm = np.uint64(0)
                else:  # (and a node without softening type: opened, or the walk fails there)
                    mm = mask
                while mm:
                    j = lowest_bit(mm)
                    bit = np.uint64(1) << np.uint64(j)
                    mm &= mm - np.uint64(1)
                    dx = _nearest(sx - px[j], periodic, boxsize, boxhalf)
                    dy = _nearest(sy - py[j], periodic, boxsize, boxhalf)
                    dz = _nearest(sz - pz[j], periodic, boxsize, boxhalf)
                    r2 = dx * dx + dy * dy + dz * dz
                    if shortrange:
                        if want_pot or r2 > params.rcut2[tp[j]]:  # the potential walk tests every node
                            if _outside_rcut(nb[t, C0] - px[j], nb[t, C1] - py[j], nb[t, C2] - pz[j],
                                             params.rcut[tp[j]] + 0.5 * nb[t, LEN], periodic, boxsize, boxhalf):
                                continue
                    if not relative:
                        if _open_bh(nb, t) > r2 * theta * theta:
                            openers |= bit
                            continue
                    else:
                        if _open_rel(nb, t) > r2 * r2 * aold[j]:
                            openers |= bit
                            continue
                        lim = 0.60 * nb[t, LEN]
                        if abs(nb[t, C0] - px[j]) < lim:
                            if abs(nb[t, C1] - py[j]) < lim:
                                if abs(nb[t, C2] - pz[j]) < lim:
                                    openers |= bit
                                    continue
                    h = h0[j]
                    h_inv = hinv0[j]
                    h3_inv = h3inv0[j]
                    if unequal:
                        if adaptive:
                            h = soft[j] if tp[j] == 0 else fsoft[tp[j]]
                            if h < maxsoft[t]:
                                h = np.float64(maxsoft[t])
                                if r2 < h * h:
                                    openers |= bit
                                    continue
                        else:
                            mst = (bf >> 2) & 7
                            if mst == 7:
                                if mass > 0:
                                    failed[j] = True  # its walk ends here (endrun follows)
                                openers |= bit
                                continue
                            h = hpair_t[tp[j], mst]
                            h_inv = hinv_t[tp[j], mst]
                            h3_inv = h3inv_t[tp[j], mst]
                            if hraise_t[tp[j], mst]:
                                if r2 < h * h:
                                    if (bf >> 5) & 1:
                                        openers |= bit
                                        continue
                    if mode == 1:
                        if bf & 1:
                            continue
                    fx, fy, fz, p, pe, counted = _interaction(
                        dx, dy, dz, r2, mass, h, h_inv, h3_inv, unequal and adaptive, want_pot, shortrange,
                        ewald, params.asmthfac[tp[j]] if shortrange else 0.0, sr_force, sr_pot,
                        ewald_table, fac_intp)
                    if counted:
                        ax[j] += fx
                        ay[j] += fy
                        az[j] += fz
                        pt_[j] += p
                        if ewald and want_pot:
                            pt_[j] += pe
                        nint[j] += 1
                if openers:
                    if openers != mask:
                        stack_node[sp] = nbi[t, NB_SIBLING]
                        stack_mask[sp] = mask
                        sp += 1
                        mask = openers
                    no = nbi[t, NB_NEXTNODE]
                else:
                    no = nbi[t, NB_SIBLING]
            for j in range(nq):
                q = q0 + j
                if failed[j]:
                    nint[j] = -1
                if want_pot:
                    pot[q] = pt_[j]
                else:
                    acc[q, 0] = ax[j]
                    acc[q, 1] = ay[j]
                    acc[q, 2] = az[j]
                    if ewald and nint[j] >= 0:
                        ex, ey, ez, ecost = _ewald_walk(px[j], py[j], pz[j], aold[j], tree, nextnode_pseudo,
                                                        domain_task, export_flags[q], npart, max_nodes, theta,
                                                        boxsize, ewald_table, fac_intp, relative, mode, pseudo)
                        acc[q, 0] = acc[q, 0] + ex  # FLOAT tree sum + double correction, as C
                        acc[q, 1] = acc[q, 1] + ey
                        acc[q, 2] = acc[q, 2] + ez
                        ewald_cost[q] = ecost
                cost[q] = nint[j]

    return walk_kernel


@numba.njit(cache=True, nogil=True, inline="always")
def _outside_rcut(dxx, dyy, dzz, eff_dist, periodic, boxsize, boxhalf):
    """The short-range walks' test: a node whose (nearest-image) centre is further than
    `eff_dist` = Rcut + len/2 from the target in some coordinate is skipped."""
    d = _nearest(dxx, periodic, boxsize, boxhalf)
    if d < -eff_dist or d > eff_dist:
        return True
    d = _nearest(dyy, periodic, boxsize, boxhalf)
    if d < -eff_dist or d > eff_dist:
        return True
    d = _nearest(dzz, periodic, boxsize, boxhalf)
    return d < -eff_dist or d > eff_dist


@numba.njit(cache=True, nogil=True, inline="always")
def _wrap_once(u, boxsize, boxhalf):
    if u > boxhalf:
        u -= boxsize
    if u < -boxhalf:
        u += boxsize
    return u


@numba.njit(cache=True, nogil=True)
def _ewald_walk(px, py, pz, aold, tree, nextnode_pseudo, domain_task, export_row, npart, max_nodes,
                theta, boxsize, table, fac_intp, relative, mode, pseudo):
    """GADGET's `force_treeevaluate_ewald_correction` for one target: (Σ ax, ay, az, cost).
    A node the force walk would open is still used when it lies entirely on one side of the
    periodic boundary (`|nearest(centre − x)| ≤ (BoxSize − len)/2` per coordinate) and is not
    larger than 0.2·BoxSize."""
    nb, nbi, ppos, pmass, pnext = tree.nb, tree.nbi, tree.pos, tree.mass, tree.nextnode_p
    boxhalf = 0.5 * boxsize
    ax = 0.0
    ay = 0.0
    az = 0.0
    count = 0
    no = npart
    while no >= 0:
        if pseudo:
            if no >= npart + max_nodes:
                if mode == 0:
                    export_row[domain_task[no - (npart + max_nodes)]] = 1
                no = nextnode_pseudo[no - (npart + max_nodes)]
                continue
        if no < npart:
            t = np.uint64(no)
            dx = _nearest(ppos[t, 0] - px, True, boxsize, boxhalf)
            dy = _nearest(ppos[t, 1] - py, True, boxsize, boxhalf)
            dz = _nearest(ppos[t, 2] - pz, True, boxsize, boxhalf)
            mass = np.float64(pmass[t])
            no = pnext[t]
        else:
            t = np.uint64(no - npart)
            dx = _nearest(nb[t, S0] - px, True, boxsize, boxhalf)
            dy = _nearest(nb[t, S1] - py, True, boxsize, boxhalf)
            dz = _nearest(nb[t, S2] - pz, True, boxsize, boxhalf)
            mass = np.float64(nb[t, MASS])
            bf = nbi[t, NB_BITFLAGS]
            r2 = dx * dx + dy * dy + dz * dz
            openflag = False
            if not relative:
                if _open_bh(nb, t) > r2 * theta * theta:
                    openflag = True
            elif _open_rel(nb, t) > r2 * r2 * aold:
                openflag = True
            else:
                lim = 0.60 * nb[t, LEN]
                if abs(nb[t, C0] - px) < lim:
                    if abs(nb[t, C1] - py) < lim:
                        if abs(nb[t, C2] - pz) < lim:
                            openflag = True
            if openflag:
                ln = nb[t, LEN]
                edge = 0.5 * (boxsize - ln)
                if (abs(_wrap_once(nb[t, C0] - px, boxsize, boxhalf)) > edge
                        or abs(_wrap_once(nb[t, C1] - py, boxsize, boxhalf)) > edge
                        or abs(_wrap_once(nb[t, C2] - pz, boxsize, boxhalf)) > edge
                        or ln > 0.20 * boxsize):
                    no = nbi[t, NB_NEXTNODE]
                    continue
            no = nbi[t, NB_SIBLING]
            if mode == 1:
                if bf & 1:
                    continue
        cx, cy, cz = ewald_corr(dx, dy, dz, table, fac_intp)
        ax += mass * cx
        ay += mass * cy
        az += mass * cz
        count += 1
    return ax, ay, az, count


@numba.njit(cache=True)
def _softening_tables(fsoft):
    """For target type i and partner type k: the softening max(fsoft[i], fsoft[k]) of an
    interaction with UNEQUALSOFTENINGS, whether it is raised above the target's, and 1/h, 1/h³
    (the values the walk would compute for each interaction)."""
    nt = fsoft.shape[0]
    hpair = np.empty((nt, nt), np.float64)
    hraise = np.empty((nt, nt), np.bool_)
    hinv = np.empty((nt, nt), np.float64)
    h3inv = np.empty((nt, nt), np.float64)
    for i in range(nt):
        for k in range(nt):
            h = fsoft[i]
            hraise[i, k] = h < fsoft[k]
            if hraise[i, k]:
                h = fsoft[k]
            hpair[i, k] = h
            h_inv = 1.0 / h
            hinv[i, k] = h_inv
            h3inv[i, k] = h_inv * h_inv * h_inv
    return hpair, hraise, hinv, h3inv


_WALK_KERNELS = {}


def walk_kernel(unequal, adaptive, periodic, want_pot, relative, mode, pseudo=True, ewald=False,
                shortrange=False):
    """The compiled walk for these switches (made on first use, cached on disk by numba)."""
    key = (bool(unequal), bool(adaptive), bool(periodic), bool(want_pot), bool(relative),
           int(mode), bool(pseudo), bool(ewald), bool(shortrange))
    kernel = _WALK_KERNELS.get(key)
    if kernel is None:
        kernel = _WALK_KERNELS[key] = _make_walk_kernel(*key)
    return kernel


def has_pseudo_particles(tree):
    """Whether the tree holds top-level leaves of other ranks (only then must the walk test
    for pseudo-particle indices)."""
    return tree.domain_node_index.shape[0] > tree.my_last - tree.my_start + 1


def local_targets(P, targets, hsml=None, n_gas=0, adaptive=False) -> WalkTargets:
    """The WalkTargets of the local particles `targets` (sorted unique indices; no copies when
    they are all particles in order)."""
    n = P.n
    if len(targets) == n and (n == 0 or (targets[0] == 0 and targets[-1] == n - 1)):
        tpos, ttype, toldacc = P.pos, P.type, P.old_acc
    else:
        tpos, ttype, toldacc = P.pos[targets], P.type[targets], P.old_acc[targets]
    tsoft = np.zeros(len(targets), np.float64)
    if adaptive and hsml is not None and n_gas > 0:
        gas = targets < n_gas
        tsoft[gas] = hsml[targets[gas]]
    return WalkTargets(tpos, np.asarray(ttype, np.int32), tsoft, toldacc)


def walk_tree(tree, P, fsoft, hsml=None, n_gas=0, domain_task=None) -> WalkTree:
    """The WalkTree of `tree` and the particles `P` (views, no copies: the walk reads the
    current node data and positions)."""
    if hsml is None or n_gas == 0:
        hsml, n_gas = np.zeros(0, P.pos.dtype), 0
    if domain_task is None:
        domain_task = np.zeros(max(1, tree.domain_node_index.shape[0]), np.int64)
    check_walk_size(tree)
    return WalkTree(tree.nb, tree.nbi, P.pos, P.mass, np.asarray(P.type, np.int32), tree.nextnode_p, tree.maxsoft, tree.nextnode_p[tree.npart:], hsml,
                    np.asarray(domain_task, np.int64), np.asarray(fsoft, np.float64),
                    tree.npart, tree.max_nodes, int(n_gas))


def walk_flags(cfg, tree, want_pot, theta, mode=0) -> WalkFlags:
    """The WalkFlags of an option set for a walk with opening angle `theta` (0 = relative):
    with PMGRID the short-range walk, PERIODIC without PMGRID the Ewald-corrected one."""
    return WalkFlags(unequal=bool(cfg.UNEQUALSOFTENINGS), adaptive=bool(cfg.ADAPTIVE_GRAVSOFT_FORGAS),
                     periodic=bool(cfg.PERIODIC), want_pot=bool(want_pot), relative=float(theta) == 0.0,
                     mode=int(mode), pseudo=has_pseudo_particles(tree),
                     ewald=bool(cfg.PERIODIC) and not cfg.PMGRID, shortrange=bool(cfg.PMGRID))


def walk(view: WalkTree, targets: WalkTargets, params: WalkParams, flags: WalkFlags, ntask=1,
         acc_dtype=np.float64) -> WalkResults:
    """Walk the tree `view` for `targets`; the sums are formed in double and stored as
    `acc_dtype` (FLOAT for the caller that only keeps the rounded value: the same rounding as a
    later astype, half the memory)."""
    m = targets.pos.shape[0]
    results = WalkResults(np.zeros((m, 3), acc_dtype), np.zeros(m, np.float64), np.zeros(m, np.int32),
                          np.zeros((m, max(1, ntask)), np.uint8), np.zeros(m, np.int64))
    kernel = walk_kernel(*flags)
    compiled_before = sum(kernel.stats.cache_misses.values())
    old_chunk = numba.set_parallel_chunksize(1)
    try:
        kernel(targets, view, params, results)
    finally:
        numba.set_parallel_chunksize(old_chunk)
    if (not flags.want_pot and sum(kernel.stats.cache_misses.values()) > compiled_before
            and potential_twins_wanted()):
        compile_potential_twin(flags, (targets, view, params, results))
    return results


def potential_twins_wanted() -> bool:
    """False when PYGADGET2_POTENTIAL_TWINS=0: no potential walk is compiled ahead (the test
    suite sets this; it compiles some fifty walk variants, few of which ever need a potential)."""
    return os.environ.get("PYGADGET2_POTENTIAL_TWINS", "1") != "0"


def compile_potential_twin(flags: WalkFlags, args) -> None:
    """Compile the potential walk of a force walk that was just compiled, for the same
    argument types.  The potential walk runs only with OUTPUTPOTENTIAL or
    COMPUTE_POTENTIAL_ENERGY; compiled here, on the path that is compiling anyway, it is in
    numba's disk cache when an option set with those options first runs (two parallel kernels,
    about 8 s of compilation that run would otherwise spend; issue 7)."""
    twin = walk_kernel(*flags._replace(want_pot=True))
    twin.compile(tuple(numba.typeof(a) for a in args))


# --------------------------------------------------------------------------------------------
# dynamic updates (§3.5)
# --------------------------------------------------------------------------------------------

@numba.njit(cache=True, error_model="numpy")  # C semantics: x/0 gives inf/NaN, as GADGET-2
def kick_nodes_kernel(npart, nf, ni, vs, father_p, idx, dv, mass):
    """For each kicked particle `idx[q]`, every ancestor node gets `vs += dv·m/M_node`, in the
    FLOAT arithmetic of `advance_and_find_timesteps` (dv, m and M_node are FLOAT there; dv·m is
    the same FLOAT product for every ancestor, so it is formed once).  Serial, in particle
    order: each node's sum must be formed in GADGET-2's order.  (A version kicking the
    subtrees below depth 3 on the two threads, each in particle order, gave the same bits but
    no speed-up on this machine's two cores: measured and left out.)"""
    for q in range(idx.shape[0]):
        if idx[q] >= father_p.shape[0]:  # not in this tree (init's tree of the gas alone)
            continue
        dvx, dvy, dvz = dv[q, 0] * mass[q], dv[q, 1] * mass[q], dv[q, 2] * mass[q]
        no = father_p[idx[q]]
        while no >= 0:
            t = np.uint64(no - npart)  # unsigned: no negative-index wrap test on each access (20% here)
            node_mass = nf[t, MASS]
            vs[t, 0] = vs[t, 0] + dvx / node_mass  # FLOAT arithmetic, as in C
            vs[t, 1] = vs[t, 1] + dvy / node_mass
            vs[t, 2] = vs[t, 2] + dvz / node_mass
            no = ni[t, FATHER]


def kick_nodes(tree, idx, dv, mass):
    """`Extnodes[no].vs += dv·m/M_node` for all ancestors of the particles `idx` (dv (k,3),
    mass (k,) or the full mass array indexed by idx)."""
    idx = np.asarray(idx, np.int64)
    dv = np.asarray(dv, tree.vs.dtype).reshape(-1, 3)
    mass = np.asarray(mass, tree.vs.dtype)
    if mass.shape[0] != idx.shape[0]:
        mass = mass[idx]
    kick_nodes_kernel(tree.npart, tree.nf, tree.ni, tree.vs, tree.father_p, idx, dv, mass)


@numba.njit(cache=True)
def drift_nodes_kernel(nf, vs, numnodes, dt):
    for t in range(numnodes):
        nf[t, S0] = nf[t, S0] + vs[t, 0] * dt
        nf[t, S1] = nf[t, S1] + vs[t, 1] * dt
        nf[t, S2] = nf[t, S2] + vs[t, 2] * dt


def drift_nodes(tree, dt_drift):
    """`s += vs·dt_drift` for every node of the tree (predict.c)."""
    drift_nodes_kernel(tree.nf, tree.vs, tree.numnodes, float(dt_drift))


@numba.njit(cache=True)
def update_len_kernel(npart, nf, ni, father_p, pos):
    """`force_update_node_len_local`: enlarge the parent node of each particle that left it and
    propagate upwards (FLOAT arithmetic, x-component of the centre offset, 0.999999 factor)."""
    for i in range(min(pos.shape[0], father_p.shape[0])):  # the particles in this tree
        no = father_p[i]
        if no < 0:
            continue
        t = no - npart
        distmax = nf[t, LEN] - nf[t, LEN]  # FLOAT zero
        for k in range(3):
            dist = pos[i, k] - nf[t, C0 + k]
            if dist < 0:
                dist = -dist
            if dist > distmax:
                distmax = dist
        if distmax + distmax > nf[t, LEN]:
            nf[t, LEN] = distmax + distmax
            p = ni[t, FATHER]
            while p >= 0:
                tp = p - npart
                dm = nf[tp, C0] - nf[t, C0]
                if dm < 0:
                    dm = -dm
                dm = dm + dm + nf[t, LEN]
                if 0.999999 * dm > nf[tp, LEN]:
                    nf[tp, LEN] = dm
                    t = tp
                    p = ni[tp, FATHER]
                else:
                    break


def update_len(tree, pos):
    """`force_update_len()` (single rank; the top-level exchange of the MPI version and the
    pseudo-particle update are no-ops with one rank)."""
    update_len_kernel(tree.npart, tree.nf, tree.ni, tree.father_p, pos)


@numba.njit(cache=True)
def update_hmax_kernel(npart, ni, hmax, father_p, hsml):
    for i in range(min(hsml.shape[0], father_p.shape[0])):
        no = father_p[i]
        if no < 0:
            continue
        t = no - npart
        if hsml[i] > hmax[t]:
            hmax[t] = hsml[i]
            _raise_hmax_above(npart, ni, hmax, t)


@numba.njit(cache=True, inline="always")
def _raise_hmax_above(npart, ni, hmax, t):
    """The ancestors of node t take its hmax where it is larger (stopping at the first that
    does not grow, as GADGET-2's loops do)."""
    p = ni[t, FATHER]
    while p >= 0:
        tp = p - npart
        if hmax[t] > hmax[tp]:
            hmax[tp] = hmax[t]
            t = tp
            p = ni[tp, FATHER]
        else:
            break


def update_hmax(tree, hsml):
    """`force_update_hmax()` (local part): node hmax grows to the gas particles' Hsml."""
    update_hmax_kernel(tree.npart, tree.ni, tree.hmax, tree.father_p, hsml)


# --------------------------------------------------------------------------------------------
# the top-level nodes across ranks (force_update_pseudoparticles, force_update_len's
# top-level part)
# --------------------------------------------------------------------------------------------

def moment_dtype(fdt):
    """GADGET's `struct DomainNODE`: the moments of one top-level leaf sent to the other ranks."""
    return np.dtype([("s", fdt, (3,)), ("vs", fdt, (3,)), ("mass", fdt), ("bitflags", np.int32),
                     ("maxsoft", fdt), ("len", fdt)])


def local_leaf_moments(tree) -> np.ndarray:
    """The moments of this rank's top-level leaves (`force_exchange_pseudodata`'s read-out)."""
    nodes = tree.domain_node_index[tree.my_start:tree.my_last + 1] - tree.npart
    out = np.zeros(nodes.shape[0], moment_dtype(tree.nf.dtype))
    out["s"] = tree.nf[nodes, S0:S2 + 1]
    out["vs"] = tree.vs[nodes]
    out["mass"] = tree.nf[nodes, MASS]
    out["bitflags"] = tree.ni[nodes, BITFLAGS]
    out["maxsoft"] = tree.maxsoft[nodes]
    out["len"] = tree.nf[nodes, LEN]
    return out


@numba.njit(cache=True)
def treeupdate_pseudos_kernel(npart, nf, ni, vs, maxsoft, dni, my_start, my_last, ms, mvs, mmass,
                              mbits, mmaxsoft, fsoft, unequal, adaptive):
    """`force_treeupdate_pseudos`: each other rank's top-level leaf and its ancestors take the
    leaf's moments (FLOAT arithmetic, as GADGET-2 does it: the old local value is replaced)."""
    for i in range(dni.shape[0]):
        if my_start <= i <= my_last:
            continue
        t = dni[i] - npart
        sold0, sold1, sold2 = nf[t, S0], nf[t, S1], nf[t, S2]
        vold0, vold1, vold2 = vs[t, 0], vs[t, 1], vs[t, 2]
        massold = nf[t, MASS]
        massnew = mmass[i]
        maxsofttype = (mbits[i] >> 2) & 7
        diffsoftflag = (mbits[i] >> 5) & 1
        msoft = mmaxsoft[i]
        while True:
            mm = nf[t, MASS] + massnew - massold
            if mm > 0:
                m0 = nf[t, MASS]
                nf[t, S0] = (m0 * nf[t, S0] + massnew * ms[i, 0] - massold * sold0) / mm
                nf[t, S1] = (m0 * nf[t, S1] + massnew * ms[i, 1] - massold * sold1) / mm
                nf[t, S2] = (m0 * nf[t, S2] + massnew * ms[i, 2] - massold * sold2) / mm
                vs[t, 0] = (m0 * vs[t, 0] + massnew * mvs[i, 0] - massold * vold0) / mm
                vs[t, 1] = (m0 * vs[t, 1] + massnew * mvs[i, 1] - massold * vold1) / mm
                vs[t, 2] = (m0 * vs[t, 2] + massnew * mvs[i, 2] - massold * vold2) / mm
            nf[t, MASS] = mm
            if unequal:
                if adaptive:
                    if maxsoft[t] < msoft:
                        maxsoft[t] = msoft
                    msoft = maxsoft[t]
                else:
                    bf = ni[t, BITFLAGS]
                    diffsoftflag |= (bf >> 5) & 1
                    own = (bf >> 2) & 7
                    if maxsofttype == 7:
                        maxsofttype = own
                    elif own != 7:
                        if fsoft[own] > fsoft[maxsofttype]:
                            maxsofttype = own
                            diffsoftflag = 1
                        elif fsoft[own] < fsoft[maxsofttype]:
                            diffsoftflag = 1
                    ni[t, BITFLAGS] = (bf & 3) + 4 * maxsofttype + 32 * diffsoftflag
            no = ni[t, FATHER]
            if no < 0:
                break
            t = no - npart


def update_pseudoparticles(tree, comm, fsoft, unequal, adaptive) -> None:
    """`force_update_pseudoparticles`: share the moments of every rank's top-level leaves and
    put the other ranks' into this rank's top-level nodes (nothing to do on one rank)."""
    if comm.size == 1:
        return
    moments = np.concatenate(comm.allgatherv_records(local_leaf_moments(tree)))
    treeupdate_pseudos_kernel(tree.npart, tree.nf, tree.ni, tree.vs, tree.maxsoft, tree.domain_node_index,
                              tree.my_start, tree.my_last, moments["s"], moments["vs"], moments["mass"],
                              moments["bitflags"], moments["maxsoft"], np.asarray(fsoft, np.float64),
                              bool(unequal), bool(adaptive))


def flag_local(tree) -> None:
    """`force_flag_localnodes` on the tree (bit 0: top-level node, bit 1: with local particles)."""
    flag_localnodes(tree.npart, tree.ni, tree.domain_node_index, tree.my_start, tree.my_last)


@numba.njit(cache=True)
def update_len_toptree_kernel(npart, nf, ni, dni, my_start, my_last, leaf_len):
    """`force_update_node_len_toptree`: the other ranks' top-level leaves take their owner's
    side length if larger, and their ancestors grow to contain them (x-offset, 0.999999)."""
    for i in range(dni.shape[0]):
        if my_start <= i <= my_last:
            continue
        t = dni[i] - npart
        if nf[t, LEN] < leaf_len[i]:
            nf[t, LEN] = leaf_len[i]
        p = ni[t, FATHER]
        while p >= 0:
            tp = p - npart
            dm = nf[tp, C0] - nf[t, C0]
            if dm < 0:
                dm = -dm
            dm = dm + dm + nf[t, LEN]
            if 0.999999 * dm > nf[tp, LEN]:
                nf[tp, LEN] = dm
                t = tp
                p = ni[tp, FATHER]
            else:
                break


def update_len_all(tree, pos, comm) -> None:
    """`force_update_len()`: the local nodes, then the side lengths of every rank's top-level
    leaves shared and applied to the top-level tree."""
    update_len(tree, pos)
    if comm.size == 1:
        return
    moments = np.concatenate(comm.allgatherv_records(local_leaf_moments(tree)))
    update_len_toptree_kernel(tree.npart, tree.nf, tree.ni, tree.domain_node_index, tree.my_start,
                              tree.my_last, np.ascontiguousarray(moments["len"]))


@numba.njit(cache=True)
def update_hmax_toptree_kernel(npart, ni, hmax, dni, my_start, my_last, leaf_hmax):
    """`force_update_node_hmax_toptree`: the other ranks' top-level leaves take their owner's
    hmax if larger, and their ancestors grow to it."""
    for i in range(dni.shape[0]):
        if my_start <= i <= my_last:
            continue
        t = dni[i] - npart
        if hmax[t] < leaf_hmax[i]:
            hmax[t] = leaf_hmax[i]
        _raise_hmax_above(npart, ni, hmax, t)


def update_hmax_all(tree, hsml, comm) -> None:
    """`force_update_hmax()`: the local nodes grow to the gas particles' Hsml, then the hmax of
    every rank's top-level leaves is shared and applied to the top-level tree."""
    update_hmax(tree, hsml)
    if comm.size == 1:
        return
    nodes = tree.domain_node_index[tree.my_start:tree.my_last + 1] - tree.npart
    local = np.zeros(nodes.shape[0], np.dtype([("hmax", tree.hmax.dtype)]))
    local["hmax"] = tree.hmax[nodes]
    leaf_hmax = np.ascontiguousarray(np.concatenate(comm.allgatherv_records(local))["hmax"])
    update_hmax_toptree_kernel(tree.npart, tree.ni, tree.hmax, tree.domain_node_index, tree.my_start,
                               tree.my_last, leaf_hmax)
