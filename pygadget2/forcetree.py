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
  `force_flag_localnodes`;
* :func:`walk` – `force_treeevaluate` / `force_treeevaluate_potential` for a list of targets
  (local particles, or imported ones given as (position, type, softening, OldAcc) with `mode`
  1, which skips the top-level nodes as GADGET does).  The parallel kernel is compiled once
  per option set (:func:`walk_kernel`: UNEQUALSOFTENINGS, ADAPTIVE_GRAVSOFT_FORGAS, PERIODIC,
  potential, criterion and mode are compile-time constants of a closure that captures only
  those flags, so numba's disk cache finds it again in the next process), hands out blocks of
  16 consecutive targets one at a time, and reads a per-walk copy of the nodes and particles
  as exact doubles (:func:`walk_arrays`).  Summation order (depth first, children in slot
  order, double sums), FLOAT storage and every opening test are GADGET's, so the results are
  bit for bit those of the straightforward walk (tests/test_forcetree.py has one in Python);
* :func:`kick_nodes`, :func:`drift_nodes`, :func:`update_len`, :func:`update_hmax` – the
  dynamic tree updates of §3.5.

The driver :func:`force_treebuild` makes a :class:`Tree` from the Run.
"""

import warnings
from dataclasses import dataclass

import numba
import numpy as np

from .endrun import EndRun
from .peano import BITS_PER_DIMENSION, peano_hilbert_key
from .domain import daughter_shifts, leaf_of_key_shift

RNDTABLE = 3000
MAXTOPNODES = 200000

# column indices of nf / ni
S0, S1, S2, MASS, LEN, C0, C1, C2 = range(8)
BITFLAGS, SIBLING, NEXTNODE, FATHER = range(4)
# the node buffer: nf = columns 0-7, ni = int columns 8-11 of one row
NODE_WIDTH = 12
NB_BITFLAGS, NB_SIBLING, NB_NEXTNODE, NB_FATHER = range(8, 12)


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

@numba.njit(cache=True)
def _init_node(nf, ni, suns, k, length, cx, cy, cz):
    nf[k, LEN] = length
    nf[k, C0] = cx
    nf[k, C1] = cy
    nf[k, C2] = cz
    for j in range(8):
        suns[k, j] = -1


@numba.njit(cache=True)
def create_empty_nodes(npart, nf, ni, suns, top_daughter, top_leaf, domain_node_index, max_nodes):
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
        suns[no, count] = npart + nextfree
        plen = np.float64(nf[no, LEN])
        _init_node(nf, ni, suns, nextfree, 0.5 * plen,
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


@numba.njit(cache=True)
def insert_particles(pos, ptype, pid, grav_cost, fsoft, rnd_table, notreernd, corner, fac,
                     top_daughter, top_size, top_startkey, top_leaf, domain_node_index,
                     nf, ni, suns, numnodes, max_nodes):
    """Insertion loop of `force_treebuild_single`.  Returns (numnodes, failed particle or -1)."""
    npart = pos.shape[0]
    nfree = numnodes  # slot of the next free node
    top_shift = daughter_shifts(top_size)
    for i in range(npart):
        epsilon = fsoft[ptype[i]]
        key = peano_hilbert_key(np.int64((np.float64(pos[i, 0]) - corner[0]) * fac),
                                np.int64((np.float64(pos[i, 1]) - corner[1]) * fac),
                                np.int64((np.float64(pos[i, 2]) - corner[2]) * fac),
                                BITS_PER_DIMENSION)
        leaf = leaf_of_key_shift(key, top_daughter, top_shift, top_size, top_startkey, top_leaf)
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
                _init_node(nf, ni, suns, nfree, 0.5 * plen, cx, cy, cz)
                subnode = 0
                if pos[th, 0] > nf[nfree, C0]:
                    subnode += 1
                if pos[th, 1] > nf[nfree, C1]:
                    subnode += 2
                if pos[th, 2] > nf[nfree, C2]:
                    subnode += 4
                if not notreernd:
                    if nf[nfree, LEN] < 1.0e-3 * epsilon:
                        rid = np.float32(np.float32(pid[i] & 0xffff) + grav_cost[i])
                        subnode = np.int64(8.0 * rnd_table[np.int64(rid) % RNDTABLE])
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


@numba.njit(cache=True)
def _link(last, no, npart, max_nodes, ni, nextnode_p):
    if last >= 0:
        if last >= npart:
            if last >= npart + max_nodes:
                nextnode_p[last - max_nodes] = no
            else:
                ni[last - npart, NEXTNODE] = no
        else:
            nextnode_p[last] = no


@numba.njit(cache=True)
def update_node_data(npart, max_nodes, nf, ni, suns, vs, hmax, maxsoft, pos, mass, vel, ptype,
                     hsml, n_gas, fsoft, unequal, adaptive, nextnode_p, father_p):
    """`force_update_node_recursive(root, -1, -1)` without recursion: node moments in slot
    order (double sums of FLOAT products, stored as FLOAT), bitflags, sibling / nextnode /
    father and the particles' Nextnode / Father; the last item of the walk gets -1."""
    depth_max = 128
    st_no = np.empty(depth_max, np.int64)
    st_c = np.empty(depth_max, np.int64)
    last = -1
    # enter root
    _link(last, npart, npart, max_nodes, ni, nextnode_p)
    last = npart
    ni[0, SIBLING] = -1
    ni[0, FATHER] = -1
    sp = 0
    st_no[0] = npart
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
            _link(last, p, npart, max_nodes, ni, nextnode_p)
            last = p
            if p >= npart and p < npart + max_nodes:
                ni[p - npart, SIBLING] = nextsib
                ni[p - npart, FATHER] = no
                sp += 1
                st_no[sp] = p
                st_c[sp] = 0
            elif p < npart:
                father_p[p] = no
            continue
        # all children done: moments of `no`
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
        sp -= 1
    # terminate the walk
    if last >= npart:
        if last >= npart + max_nodes:
            nextnode_p[last - max_nodes] = -1
        else:
            ni[last - npart, NEXTNODE] = -1
    else:
        nextnode_p[last] = -1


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


def force_treebuild(P, hsml, n_gas, domain, fsoft, rnd_table, max_nodes, unequal, adaptive,
                    notreernd, rank=0):
    """Build the tree for the particles `P` (a `Particles`) on the cube and top-level tree of
    `domain` (a `domain.DomainState`).  `P.grav_cost` is updated by the tiny-node re-routing."""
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
    if rnd_table is None:
        rnd_table = np.zeros(RNDTABLE)
    numnodes = create_empty_nodes(npart, nf, ni, suns, domain.top_daughter, domain.top_leaf, dni,
                                  max_nodes)
    if numnodes < 0:
        raise EndRun(11, "task %d: maximum number %d of tree-nodes reached.\nin create empty nodes\n"
                     % (rank, max_nodes), collective=False)
    numnodes, failed = insert_particles(
        P.pos, P.type, P.id, P.grav_cost, fsoft, np.asarray(rnd_table, np.float64), bool(notreernd),
        np.asarray(domain.corner, np.float64), float(domain.fac), domain.top_daughter,
        domain.top_size, domain.top_startkey, domain.top_leaf, dni, nf, ni, suns, numnodes,
        max_nodes)
    if failed >= 0:
        raise EndRun(1, "task %d: maximum number %d of tree-nodes reached.\nfor particle %d\n"
                     % (rank, max_nodes, failed), collective=False)
    status = insert_pseudo_particles(npart, max_nodes, nf, suns, dni, domain.my_start,
                                     domain.my_last)
    if status:
        raise EndRun(status, "", collective=False)
    if hsml is None or n_gas == 0:
        hsml = np.zeros(0, fdt)
    update_node_data(npart, max_nodes, nf, ni, suns, vs, hmax, maxsoft, P.pos, P.mass, P.vel,
                     P.type, hsml, n_gas, fsoft, bool(unequal), bool(adaptive), nextnode_p, father_p)
    flag_localnodes(npart, ni, dni, domain.my_start, domain.my_last)
    return Tree(npart=npart, max_nodes=max_nodes, numnodes=int(numnodes), nf=nf, ni=ni, vs=vs,
                nb=nb, nbi=nbi,
                hmax=hmax, maxsoft=maxsoft, nextnode_p=nextnode_p, father_p=father_p,
                domain_node_index=dni, my_start=domain.my_start, my_last=domain.my_last)


def rnd_table_of(run):
    """`run.extra["rnd_table"]` (GADGET's RndTable, filled by rng.py) or zeros with a warning."""
    table = run.extra.get("rnd_table")
    if table is None:
        if not run.extra.get("_warned_rnd_table"):
            warnings.warn("forcetree: run.extra['rnd_table'] is not set; using zeros for the "
                          "tiny-node re-routing", stacklevel=2)
            run.extra["_warned_rnd_table"] = True
        return np.zeros(RNDTABLE)
    return np.asarray(table, np.float64)


# --------------------------------------------------------------------------------------------
# walk
# --------------------------------------------------------------------------------------------

@numba.njit(cache=True, nogil=True, inline="always")
def _nearest(d, periodic, boxsize, boxhalf):
    if periodic:
        if d > boxhalf:
            return d - boxsize
        if d < -boxhalf:
            return d + boxsize
    return d


# The walk reads its own copy of the particles and of the tree, made at the start of each walk
# (:func:`walk_arrays`): one array of rows of doubles indexed by the tree index `no` itself
# (particles 0..npart-1, then the nodes), holding the exact double values of GADGET's FLOAT
# data (and the few products the opening tests form from them, computed as the tests compute
# them), with the links as int32 in the same row.  A particle row has x, y, z, m in the
# columns of a node's s, mass, so the distance is formed before the particle/node branch.
WS0, WS1, WS2, WMASS, WOPEN_REL, WLIM, WC0, WC1, WC2, WOPEN_BH = range(10)
WROW = 12  # doubles per row; int32 columns of the int view:
WBITFLAGS, WSIBLING, WNEXTNODE, WPTYPE = 20, 21, 22, 23  # a particle's next item is in WSIBLING


@numba.njit(cache=True, parallel=True)
def _fill_walk_arrays(npart, numnodes, nf, ni, pos, mass, ptype, nextnode_p, w, wi):
    for t in numba.prange(numnodes):
        ln = nf[t, LEN]
        m = np.float64(nf[t, MASS])
        r = npart + t
        w[r, WS0] = nf[t, S0]
        w[r, WS1] = nf[t, S1]
        w[r, WS2] = nf[t, S2]
        w[r, WMASS] = m
        w[r, WOPEN_REL] = m * ln * ln
        w[r, WLIM] = 0.60 * ln
        w[r, WC0] = nf[t, C0]
        w[r, WC1] = nf[t, C1]
        w[r, WC2] = nf[t, C2]
        w[r, WOPEN_BH] = ln * ln
        wi[r, WBITFLAGS] = ni[t, BITFLAGS]
        wi[r, WSIBLING] = ni[t, SIBLING]
        wi[r, WNEXTNODE] = ni[t, NEXTNODE]
    for i in numba.prange(npart):
        w[i, 0] = pos[i, 0]
        w[i, 1] = pos[i, 1]
        w[i, 2] = pos[i, 2]
        w[i, 3] = mass[i]
        wi[i, WSIBLING] = nextnode_p[i]
        wi[i, WPTYPE] = ptype[i]


def walk_arrays(tree, P):
    """(w, wi): the rows the walk reads (see above) and their int32 view, from the current
    tree and particle positions (the tree may have been drifted since it was built)."""
    if tree.npart + tree.max_nodes + tree.domain_node_index.shape[0] >= 2 ** 31:
        raise EndRun(1, "pygadget2: more than 2^31 tree items (particles + nodes) are not "
                        "supported by the tree walk\n", collective=False)
    w = aligned_zeros((tree.npart + max(tree.numnodes, 1), WROW), np.float64)
    wi = w.view(np.int32)
    _fill_walk_arrays(tree.npart, tree.numnodes, tree.nf, tree.ni, P.pos, P.mass, P.type,
                      tree.nextnode_p, w, wi)
    return w, wi


def _make_walk_kernel(unequal, adaptive, periodic, want_pot, relative, mode, pseudo=True):
    """The parallel walk over a list of targets, compiled for one option set: the flags are
    compile-time constants of the closure, so their branches vanish (numba caches each option
    set separately; the closure must capture nothing but these plain flags, or its cache key
    would change from one process to the next).  `pseudo`: the tree may hold pseudo-particles
    (top-level leaves of other ranks)."""

    @numba.njit(cache=True, parallel=True, error_model="numpy")
    def walk_kernel(tpos, ttype, tsoft, toldacc, errtolforceacc, theta, boxsize, npart,
                    max_nodes, w, wi, maxsoft, nextnode_pseudo, hsml, n_gas, fsoft,
                    export_flags, domain_task, block, acc, pot, cost):
        """For each target q (position `tpos[q]`, type, gas softening `tsoft[q]`
        (ADAPTIVE_GRAVSOFT_FORGAS), OldAcc): one tree walk, GADGET's `force_treeevaluate`
        (or `force_treeevaluate_potential` if `want_pot`) with `aold = ErrTolForceAcc·OldAcc`
        and `theta` = ErrTolTheta (BH criterion unless `relative`).  `mode` 0 = local
        targets (pseudo-particles set `export_flags[q, task] = 1`), 1 = imported targets.
        Results go to acc / pot / cost (the number of interactions, -1 signals the
        endrun(986/988) of a massive node without softening type)."""
        m = tpos.shape[0]
        nblocks = (m + block - 1) // block
        hpair_t, hraise_t, hinv_t, h3inv_t = _softening_tables(fsoft)
        # blocks of `block` consecutive targets, handed out one at a time (the caller sets the
        # parallel chunk size to 1): the cost per target varies a lot, and consecutive targets
        # share most of their walk in the caches
        for b in numba.prange(nblocks):
            for q in range(b * block, min(m, (b + 1) * block)):
                ptype = ttype[q]
                px = np.float64(tpos[q, 0])
                py = np.float64(tpos[q, 1])
                pz = np.float64(tpos[q, 2])
                soft = np.float64(tsoft[q])
                aold = errtolforceacc * np.float64(toldacc[q])
                # per partner type: max(h_target, fsoft[k]), raised?, 1/h, 1/h^3
                hpair = hpair_t[ptype]
                hraise = hraise_t[ptype]
                hinv = hinv_t[ptype]
                h3inv = h3inv_t[ptype]
                export_row = export_flags[q]
                boxhalf = 0.5 * boxsize
                ax = 0.0
                ay = 0.0
                az = 0.0
                pot_ = 0.0
                nint = 0
                h = fsoft[ptype]
                if adaptive and ptype == 0:
                    h = soft
                h_inv = 1.0 / h if h > 0 else 0.0
                h3_inv = h_inv * h_inv * h_inv
                no = npart
                while no >= 0:
                    if pseudo:
                        if no >= npart + max_nodes:  # pseudo particle
                            if mode == 0:
                                export_row[domain_task[no - (npart + max_nodes)]] = 1
                            no = nextnode_pseudo[no - (npart + max_nodes)]
                            continue
                    t = np.uint64(no)  # particles and nodes are rows of one array
                    dx = w[t, WS0] - px
                    dy = w[t, WS1] - py
                    dz = w[t, WS2] - pz
                    mass = w[t, WMASS]
                    if periodic:
                        dx = _nearest(dx, periodic, boxsize, boxhalf)
                        dy = _nearest(dy, periodic, boxsize, boxhalf)
                        dz = _nearest(dz, periodic, boxsize, boxhalf)
                    r2 = dx * dx + dy * dy + dz * dz
                    if no < npart:
                        if unequal:
                            pt = wi[t, WPTYPE]
                            if adaptive:
                                h = soft if ptype == 0 else fsoft[ptype]
                                if pt == 0 and no < n_gas:
                                    if h < hsml[t]:
                                        h = hsml[t]
                                elif h < fsoft[pt]:
                                    h = fsoft[pt]
                            else:
                                h = hpair[pt]
                                h_inv = hinv[pt]
                                h3_inv = h3inv[pt]
                        no = wi[t, WSIBLING]
                    else:
                        bf = wi[t, WBITFLAGS]
                        if mode == 1:
                            if (bf & 3) == 1:
                                no = wi[t, WSIBLING]
                                continue
                        if not relative:
                            if w[t, WOPEN_BH] > r2 * theta * theta:
                                no = wi[t, WNEXTNODE]
                                continue
                        else:
                            if w[t, WOPEN_REL] > r2 * r2 * aold:
                                no = wi[t, WNEXTNODE]
                                continue
                            lim = w[t, WLIM]
                            if abs(w[t, WC0] - px) < lim:
                                if abs(w[t, WC1] - py) < lim:
                                    if abs(w[t, WC2] - pz) < lim:
                                        no = wi[t, WNEXTNODE]
                                        continue
                        if unequal:
                            if adaptive:
                                h = soft if ptype == 0 else fsoft[ptype]
                                if h < maxsoft[np.uint64(no - npart)]:
                                    h = np.float64(maxsoft[np.uint64(no - npart)])
                                    if r2 < h * h:
                                        no = wi[t, WNEXTNODE]
                                        continue
                            else:
                                mst = (bf >> 2) & 7
                                if mst == 7:
                                    if mass > 0:
                                        nint = -1
                                        break
                                    no = wi[t, WNEXTNODE]
                                    continue
                                h = hpair[mst]
                                h_inv = hinv[mst]
                                h3_inv = h3inv[mst]
                                if hraise[mst]:
                                    if r2 < h * h:
                                        if (bf >> 5) & 1:
                                            no = wi[t, WNEXTNODE]
                                            continue
                        no = wi[t, WSIBLING]
                        if mode == 1:
                            if bf & 1:
                                continue
                    r = np.sqrt(r2)
                    if want_pot:
                        if r >= h:
                            pot_ -= mass / r
                        else:
                            if unequal and adaptive:
                                h_inv = 1.0 / h
                            u = r * h_inv
                            if u < 0.5:
                                wp_ = -2.8 + u * u * (5.333333333333 + u * u * (6.4 * u - 9.6))
                            else:
                                wp_ = (-3.2 + 0.066666666667 / u
                                       + u * u * (10.666666666667 + u * (-16.0 + u * (9.6 - 2.133333333333 * u))))
                            pot_ += mass * h_inv * wp_
                    else:
                        if r >= h:
                            fac = mass / (r2 * r)
                        else:
                            if unequal and adaptive:
                                h_inv = 1.0 / h
                                h3_inv = h_inv * h_inv * h_inv
                            u = r * h_inv
                            if u < 0.5:
                                fac = mass * h3_inv * (10.666666666667 + u * u * (32.0 * u - 38.4))
                            else:
                                fac = mass * h3_inv * (21.333333333333 - 48.0 * u + 38.4 * u * u
                                                       - 10.666666666667 * u * u * u
                                                       - 0.066666666667 / (u * u * u))
                        ax += dx * fac
                        ay += dy * fac
                        az += dz * fac
                    nint += 1
                if want_pot:
                    pot[q] = pot_
                else:
                    acc[q, 0] = ax
                    acc[q, 1] = ay
                    acc[q, 2] = az
                cost[q] = nint

    return walk_kernel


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
WALK_BLOCK = 16  # targets per work item of the parallel walk


def walk_kernel(unequal, adaptive, periodic, want_pot, relative, mode, pseudo=True):
    """The compiled walk for this option set (made on first use, cached on disk by numba)."""
    key = (bool(unequal), bool(adaptive), bool(periodic), bool(want_pot), bool(relative),
           int(mode), bool(pseudo))
    kernel = _WALK_KERNELS.get(key)
    if kernel is None:
        kernel = _WALK_KERNELS[key] = _make_walk_kernel(*key)
    return kernel


def has_pseudo_particles(tree):
    """Whether the tree holds top-level leaves of other ranks (only then must the walk test
    for pseudo-particle indices)."""
    return tree.domain_node_index.shape[0] > tree.my_last - tree.my_start + 1


def walk(tree, P, hsml, n_gas, targets, fsoft, theta, errtolforceacc, want_pot, unequal, adaptive,
         periodic=False, boxsize=0.0, mode=0, target_data=None, ntask=1, domain_task=None,
         acc_dtype=np.float64):
    """Walk the tree for the local particles `targets` (index array), or for imported targets
    `target_data = (pos (m,3), type (m,), soft (m,), oldacc (m,))` with `mode` 1.
    Returns (acc (m,3), pot (m,) double, cost (m,) int64, export_flags (m, ntask)); the sums
    are formed in double and stored as `acc_dtype` (FLOAT for the caller that only keeps the
    rounded value: the same rounding as a later astype, half the memory)."""
    if target_data is None:
        n = P.n
        if len(targets) == n and (n == 0 or (targets[0] == 0 and targets[-1] == n - 1)):
            # every particle, in order (targets are sorted unique indices): no copies needed
            tpos, ttype, toldacc = P.pos, P.type, P.old_acc
        else:
            tpos = P.pos[targets]
            ttype = P.type[targets]
            toldacc = P.old_acc[targets]
        tsoft = np.zeros(len(targets), np.float64)
        if adaptive and hsml is not None and n_gas > 0:
            gas = targets < n_gas
            tsoft[gas] = hsml[targets[gas]]
    else:
        tpos, ttype, tsoft, toldacc = target_data
    if hsml is None or n_gas == 0:
        hsml = np.zeros(0, P.pos.dtype)
    if domain_task is None:
        domain_task = np.zeros(max(1, tree.domain_node_index.shape[0]), np.int64)
    m = tpos.shape[0]
    export_flags = np.zeros((m, max(1, ntask)), np.uint8)
    acc = np.zeros((m, 3), acc_dtype)
    pot = np.zeros(m, np.float64)
    cost = np.zeros(m, np.int64)
    w, wi = walk_arrays(tree, P)
    theta = float(theta)
    kernel = walk_kernel(unequal, adaptive, periodic, want_pot, theta == 0.0, mode,
                         has_pseudo_particles(tree))
    old_chunk = numba.set_parallel_chunksize(1)
    try:
        kernel(tpos, np.asarray(ttype, np.int32), np.asarray(tsoft, np.float64), toldacc,
               float(errtolforceacc), theta, float(boxsize), tree.npart, tree.max_nodes, w, wi,
               tree.maxsoft, tree.nextnode_p[tree.npart:], hsml, int(n_gas),
               np.asarray(fsoft, np.float64), export_flags, np.asarray(domain_task, np.int64),
               WALK_BLOCK, acc, pot, cost)
    finally:
        numba.set_parallel_chunksize(old_chunk)
    return acc, pot, cost, export_flags


# --------------------------------------------------------------------------------------------
# dynamic updates (§3.5)
# --------------------------------------------------------------------------------------------

@numba.njit(cache=True, error_model="numpy")  # C semantics: x/0 gives inf/NaN, as GADGET-2
def kick_nodes_kernel(npart, nf, ni, vs, father_p, idx, dv, mass):
    """For each kicked particle `idx[q]`, every ancestor node gets `vs += dv·m/M_node`."""
    for q in range(idx.shape[0]):
        no = father_p[idx[q]]
        while no >= 0:
            t = no - npart
            for j in range(3):
                vs[t, j] = vs[t, j] + np.float64(dv[q, j]) * np.float64(mass[q]) / np.float64(nf[t, MASS])
            no = ni[t, FATHER]


def kick_nodes(tree, idx, dv, mass):
    """`Extnodes[no].vs += dv·m/M_node` for all ancestors of the particles `idx` (dv (k,3),
    mass (k,) or the full mass array indexed by idx)."""
    idx = np.asarray(idx, np.int64)
    dv = np.asarray(dv, np.float64).reshape(-1, 3)
    mass = np.asarray(mass)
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
    for i in range(pos.shape[0]):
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
    for i in range(hsml.shape[0]):
        no = father_p[i]
        if no < 0:
            continue
        t = no - npart
        if hsml[i] > hmax[t]:
            hmax[t] = hsml[i]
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
