"""Test helpers of the gravity modules (peano, domain, forcetree, gravtree, potential).

* :func:`make_cfg` – a stand-in for the generated `pygadget2.config` (all switches off unless
  given); the gravity modules read options from `run.cfg`, so no module has to be installed;
* :func:`read_gadget_format1` – a small numpy reader of a GADGET format-1 snapshot/IC file
  (POS, VEL, ID; masses from the header mass table or the MASS block);
* :func:`read_param_file` – a minimal reader of a GADGET parameter file (tag value pairs);
* :func:`make_run` – an `allvars.Run` for the given particles, parameters and options.
"""

import os
import types

import numpy as np

from configs import full_config
from pygadget2.allvars import Allocation, Particles, Run, TimeState, Units, GRAVITY
from pygadget2.comm import SerialComm
from pygadget2.rng import RandomTable

def make_cfg(**flags):
    """A complete option set (every flag of the generated config module; those not given are
    off), without activating it: `NAME=True` for a switch, `NAME=value` for a valued flag."""
    return full_config(**flags)


def shared_dir():
    return os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "..", "shared")


def read_gadget_format1(path):
    """(pos, vel, id, mass, type, header dict) of a single-file format-1 GADGET file."""
    with open(path, "rb") as f:
        data = f.read()
    off = 0

    def block(nbytes_expected=None):
        nonlocal off
        size = int(np.frombuffer(data, np.int32, 1, off)[0])
        payload = data[off + 4: off + 4 + size]
        end = int(np.frombuffer(data, np.int32, 1, off + 4 + size)[0])
        assert end == size, "block markers differ"
        off += size + 8
        return payload

    head = block()
    npart = np.frombuffer(head, np.int32, 6, 0)
    massarr = np.frombuffer(head, np.float64, 6, 24)
    time = np.frombuffer(head, np.float64, 1, 72)[0]
    n = int(npart.sum())
    pos = np.frombuffer(block(), np.float32).reshape(n, 3).copy()
    vel = np.frombuffer(block(), np.float32).reshape(n, 3).copy()
    ids = np.frombuffer(block(), np.uint32).copy()
    ptype = np.repeat(np.arange(6, dtype=np.int32), npart)
    mass = np.zeros(n, np.float32)
    need = [t for t in range(6) if npart[t] > 0 and massarr[t] == 0]
    if need:
        mblock = np.frombuffer(block(), np.float32)
        k = 0
        for t in range(6):
            sel = ptype == t
            if t in need:
                mass[sel] = mblock[k:k + npart[t]]
                k += npart[t]
    for t in range(6):
        if massarr[t] != 0:
            mass[ptype == t] = np.float32(massarr[t])
    return pos, vel, ids, mass, ptype, {"npart": npart, "massarr": massarr, "time": time}


def read_param_file(path):
    params = {}
    with open(path) as f:
        for line in f:
            tok = line.split()
            if len(tok) < 2 or tok[0].startswith("%"):
                continue
            value = tok[1]
            try:
                number = float(value)
                value = int(number) if number.is_integer() and "." not in value and "e" not in value.lower() else number
            except ValueError:
                pass
            params[tok[0]] = value
    return types.SimpleNamespace(**params)


def make_units(params):
    length = float(params.UnitLength_in_cm)
    mass = float(params.UnitMass_in_g)
    vel = float(params.UnitVelocity_in_cm_per_s)
    t = length / vel
    g = GRAVITY / length ** 3 * mass * t ** 2 if float(params.GravityConstantInternal) == 0 else float(params.GravityConstantInternal)
    return Units(UnitLength_in_cm=length, UnitMass_in_g=mass, UnitVelocity_in_cm_per_s=vel,
                 UnitTime_in_s=t, UnitTime_in_Megayears=t / 3.155e13, G=g,
                 UnitDensity_in_cgs=mass / length ** 3, UnitPressure_in_cgs=mass / length / t ** 2,
                 UnitCoolingRate_in_cgs=mass / length / t ** 3, UnitEnergy_in_cgs=mass * length ** 2 / t ** 2,
                 Hubble=3.2407789e-18 * t, MinEgySpec=0.0)


class ListLogs:
    """A stand-in for `logs.LogFiles` that keeps what is written."""

    def __init__(self):
        self.text = {"energy": "", "info": "", "timings": "", "cpu": ""}

    def write(self, name, text):
        self.text[name] += text


def make_run(pos, vel, ids, mass, ptype, params, cfg):
    n = pos.shape[0]
    P = Particles.empty(n, cfg.FLOAT_DTYPE, cfg.ID_DTYPE, cfg)
    P.pos[:] = pos
    P.vel[:] = vel
    P.id[:] = ids
    P.mass[:] = mass
    P.type[:] = ptype
    state = TimeState()
    state.tot_num_part = n
    state.tot_n_gas = int(np.sum(ptype == 0))
    state.err_tol_theta = float(params.ErrTolTheta)
    run = Run(params=params, cfg=cfg, comm=SerialComm(), units=make_units(params), P=P, SphP=None,
              state=state, logs=ListLogs(), rnd_table=RandomTable.of(np.zeros(3000)),
              alloc=Allocation.of(float(getattr(params, "PartAllocFactor", 1.5)),
                                  float(getattr(params, "TreeAllocFactor", 0.8)), n, state.tot_n_gas, 1))
    return run


def read_format2_blocks(path):
    """{label: payload bytes} of a single-file format-2 GADGET snapshot."""
    with open(path, "rb") as f:
        data = f.read()
    blocks = {}
    off = 0
    while off < len(data):
        label = data[off + 4: off + 8].decode("ascii")
        off += 16
        size = int(np.frombuffer(data, np.int32, 1, off)[0])
        blocks[label] = data[off + 4: off + 4 + size]
        off += size + 8
    return blocks


def galaxy_run(shared, case="galaxy_np1", **flags):
    """A Run on the galaxy ICs with the param file of reference case `case` and the galaxy
    options (UNEQUALSOFTENINGS PEANOHILBERT) unless `flags` say otherwise."""
    ref = os.path.join(shared, "reference")
    pos, vel, ids, mass, ptype, _h = read_gadget_format1(os.path.join(ref, "ICs", "galaxy_littleendian.dat"))
    params = read_param_file(os.path.join(ref, "runs", case, case + ".param"))
    opts = dict(UNEQUALSOFTENINGS=True, PEANOHILBERT=True)
    opts.update(flags)
    run = make_run(pos, vel, ids, mass, ptype, params, make_cfg(**opts))
    from pygadget2 import gravtree

    gravtree.set_softenings(run)  # as init does
    return run


def reference_timings_blocks(path):
    """The blocks of a GADGET-2 timings.txt, each a list of its lines."""
    with open(path) as f:
        text = f.read()
    return [block.splitlines() for block in text.split("\n\n") if block.strip()]


def tree_walk(run, targets, theta, want_pot=False, errtol=0.005, adaptive=False, periodic=False,
              boxsize=0.0, mode=0, imported=None):
    """One `forcetree.walk` of `run.tree` (UNEQUALSOFTENINGS) for the local `targets`, or for
    `imported` WalkTargets with `mode` 1; returns (acc (m,3) double, pot, cost)."""
    from pygadget2 import forcetree

    P = run.P
    view = forcetree.walk_tree(run.tree, P, run.state.force_softening)
    targets_bundle = imported if imported is not None else forcetree.local_targets(P, targets)
    params = forcetree.WalkParams(errtol, float(theta), float(boxsize))
    flags = forcetree.WalkFlags(unequal=True, adaptive=adaptive, periodic=periodic, want_pot=want_pot,
                                relative=float(theta) == 0.0, mode=mode,
                                pseudo=forcetree.has_pseudo_particles(run.tree))
    res = forcetree.walk(view, targets_bundle, params, flags)
    return res.acc, res.pot, res.cost
