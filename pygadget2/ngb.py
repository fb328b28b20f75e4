"""Neighbour search on the gravity tree: GADGET-2's `ngb.c` (`ngb_treefind_variable`,
`ngb_treefind_pairs`) (spec: algorithms.md SPH section; options.md PERIODIC, LONG_X/Y/Z).

GADGET-2 finds SPH neighbours with a range search on the gravity tree itself: nodes are skipped
when their cube does not overlap the search cube (the pairwise search widens the cube of a node
by the node's largest smoothing length `hmax` beyond the target's, and that of a particle by its
own Hsml), particles of type > 0 are passed over, and a pseudo-particle (a top-level leaf of
another rank) marks that rank for export.  The walk follows the tree's `nextnode` / `sibling`
links, so the neighbours come in the same order as in GADGET-2.

GADGET-2 copies the candidates into a buffer of MAX_NGB entries and aborts (or walks again) when
it is full.  Here the walk is an iterator: :func:`next_in_box` / :func:`next_pair` return the
next candidate and the place to continue from, and the density and hydro kernels accumulate
while they walk, so there is no buffer and no limit on the number of neighbours.  (Only a
search whose cube holds more than MAX_NGB = 20000 gas particles would have its candidates
reordered by GADGET-2's `ngb_clear_buf`; nothing of that is reproduced.)

Arithmetic as in GADGET-2: the search cube `center ± hsml` (and `hsml + hdiff`) is formed in
FLOAT, the node extent `center ± 0.5·len` in double; periodic distances are mapped to the
nearest image in double.
"""

from typing import NamedTuple

import numba
import numpy as np

from .forcetree import C0, C1, C2, LEN, NEXTNODE, SIBLING


class NgbTree(NamedTuple):
    """What the neighbour search reads of a tree and of the local particles (no copies)."""

    nf: np.ndarray  # FLOAT (max_nodes, 8): node centre C0..C2 and LEN (forcetree layout)
    ni: np.ndarray  # int32 (max_nodes, 4): SIBLING, NEXTNODE
    hmax: np.ndarray  # FLOAT (max_nodes,): largest Hsml below each node
    nextnode: np.ndarray  # int32: Nextnode of the particles, then of the pseudo-particles
    domain_task: np.ndarray  # int64: rank of each top-level leaf
    pos: np.ndarray  # FLOAT (npart, 3)
    ptype: np.ndarray  # int32 (npart,)
    hsml: np.ndarray  # FLOAT (n_gas,): Hsml of the local gas
    box: np.ndarray  # double (3,): periodic box per dimension (LONG_X/Y/Z applied)
    boxhalf: np.ndarray  # double (3,)
    npart: int
    max_nodes: int
    periodic: bool


def ngb_tree(tree, P, hsml, domain_task, periodic=False, box=(0.0, 0.0, 0.0)) -> NgbTree:
    """The NgbTree of `tree` (a forcetree.Tree on the particles `P`), Hsml `hsml`."""
    if domain_task is None:
        domain_task = np.zeros(max(1, tree.domain_node_index.shape[0]), np.int64)
    box = np.asarray(box, np.float64)
    npart = tree.npart
    return NgbTree(tree.nf, tree.ni, tree.hmax, tree.nextnode_p, np.asarray(domain_task, np.int64),
                   P.pos[:npart], P.type[:npart], hsml, box, 0.5 * box, npart, tree.max_nodes,
                   bool(periodic))


def periodic_box(cfg, boxsize):
    """GADGET's boxSize_X/Y/Z: BoxSize, times LONG_X/Y/Z where set."""
    factors = (cfg.LONG_X, cfg.LONG_Y, cfg.LONG_Z)
    return tuple(float(boxsize) * float(f) if f else float(boxsize) for f in factors)


@numba.njit(cache=True, inline="always")
def nearest(d, box, half):
    """NGB_PERIODIC_X: the nearest periodic image of a (double) coordinate difference."""
    if d > half:
        return d - box
    if d < -half:
        return d + box
    return d


def _make_iterators(periodic):
    """The two range searches for one setting of PERIODIC (a compile-time constant of the
    closures: a run-time branch on it slows the walk down several times)."""

    @numba.njit(cache=True, inline="always")
    def next_in_box(t, no, cx, cy, cz, hsml, export_row):
        """`ngb_treefind_variable` as an iterator: from tree item `no` on, the next gas particle
        inside the cube of half side `hsml` (FLOAT) around (cx, cy, cz) (FLOAT).  Returns
        (particle or -1, where to continue).  Pseudo-particles reached set `export_row[task]`."""
        npart = t.npart
        first_pseudo = npart + t.max_nodes
        smin0 = cx - hsml
        smin1 = cy - hsml
        smin2 = cz - hsml
        smax0 = cx + hsml
        smax1 = cy + hsml
        smax2 = cz + hsml
        while no >= 0:
            if no < npart:
                p = no
                no = t.nextnode[p]
                if t.ptype[p] > 0:
                    continue
                if periodic:
                    if not _inside_periodic(t, p, cx, cy, cz, hsml):
                        continue
                else:
                    if t.pos[p, 0] < smin0 or t.pos[p, 0] > smax0:
                        continue
                    if t.pos[p, 1] < smin1 or t.pos[p, 1] > smax1:
                        continue
                    if t.pos[p, 2] < smin2 or t.pos[p, 2] > smax2:
                        continue
                return p, no
            if no >= first_pseudo:
                export_row[t.domain_task[no - first_pseudo]] = 1
                no = t.nextnode[no - t.max_nodes]
                continue
            k = no - npart
            no = t.ni[k, SIBLING]
            if periodic:
                if not _node_overlaps_periodic(t, k, cx, cy, cz, hsml):
                    continue
            else:
                half = 0.5 * t.nf[k, LEN]
                if t.nf[k, C0] + half < smin0 or t.nf[k, C0] - half > smax0:
                    continue
                if t.nf[k, C1] + half < smin1 or t.nf[k, C1] - half > smax1:
                    continue
                if t.nf[k, C2] + half < smin2 or t.nf[k, C2] - half > smax2:
                    continue
            no = t.ni[k, NEXTNODE]
        return -1, no

    @numba.njit(cache=True, inline="always")
    def next_pair(t, no, cx, cy, cz, hsml, export_row):
        """`ngb_treefind_pairs` as an iterator: the next gas particle p whose cube, widened by
        max(Hsml_p - hsml, 0), reaches the target; nodes are widened by max(hmax - hsml, 0)."""
        npart = t.npart
        first_pseudo = npart + t.max_nodes
        zero = hsml - hsml
        smin0 = cx - hsml
        smin1 = cy - hsml
        smin2 = cz - hsml
        smax0 = cx + hsml
        smax1 = cy + hsml
        smax2 = cz + hsml
        while no >= 0:
            if no < npart:
                p = no
                no = t.nextnode[p]
                if t.ptype[p] > 0:
                    continue
                hdiff = t.hsml[p] - hsml
                if hdiff < 0:
                    hdiff = zero
                if periodic:
                    if not _inside_periodic(t, p, cx, cy, cz, hsml + hdiff):
                        continue
                else:
                    if t.pos[p, 0] < smin0 - hdiff or t.pos[p, 0] > smax0 + hdiff:
                        continue
                    if t.pos[p, 1] < smin1 - hdiff or t.pos[p, 1] > smax1 + hdiff:
                        continue
                    if t.pos[p, 2] < smin2 - hdiff or t.pos[p, 2] > smax2 + hdiff:
                        continue
                return p, no
            if no >= first_pseudo:
                export_row[t.domain_task[no - first_pseudo]] = 1
                no = t.nextnode[no - t.max_nodes]
                continue
            k = no - npart
            hdiff = t.hmax[k] - hsml
            if hdiff < 0:
                hdiff = zero
            no = t.ni[k, SIBLING]
            if periodic:
                if not _node_overlaps_periodic(t, k, cx, cy, cz, hsml + hdiff):
                    continue
            else:
                half = 0.5 * t.nf[k, LEN]
                if t.nf[k, C0] + half < smin0 - hdiff or t.nf[k, C0] - half > smax0 + hdiff:
                    continue
                if t.nf[k, C1] + half < smin1 - hdiff or t.nf[k, C1] - half > smax1 + hdiff:
                    continue
                if t.nf[k, C2] + half < smin2 - hdiff or t.nf[k, C2] - half > smax2 + hdiff:
                    continue
            no = t.ni[k, NEXTNODE]
        return -1, no

    return next_in_box, next_pair


@numba.njit(cache=True, inline="always")
def _inside_periodic(t, p, cx, cy, cz, reach):
    """Particle p within `reach` (FLOAT) of the centre in every dimension, nearest image
    (`-hsml - hdiff` is formed in FLOAT by GADGET-2, as `-reach` is here)."""
    d = nearest(np.float64(t.pos[p, 0] - cx), t.box[0], t.boxhalf[0])
    if d < -reach or d > reach:
        return False
    d = nearest(np.float64(t.pos[p, 1] - cy), t.box[1], t.boxhalf[1])
    if d < -reach or d > reach:
        return False
    d = nearest(np.float64(t.pos[p, 2] - cz), t.box[2], t.boxhalf[2])
    return not (d < -reach or d > reach)


@numba.njit(cache=True, inline="always")
def _node_overlaps_periodic(t, k, cx, cy, cz, reach):
    half = 0.5 * t.nf[k, LEN]
    d = nearest(np.float64(t.nf[k, C0] - cx), t.box[0], t.boxhalf[0])
    if d + half < -reach or d - half > reach:
        return False
    d = nearest(np.float64(t.nf[k, C1] - cy), t.box[1], t.boxhalf[1])
    if d + half < -reach or d - half > reach:
        return False
    d = nearest(np.float64(t.nf[k, C2] - cz), t.box[2], t.boxhalf[2])
    return not (d + half < -reach or d - half > reach)


next_in_box, next_pair = _make_iterators(False)
next_in_box_periodic, next_pair_periodic = _make_iterators(True)
