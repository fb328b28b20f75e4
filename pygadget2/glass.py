"""Glass making (MAKEGLASS): GADGET-2's `seed_glass()` of `init.c` and the MAKEGLASS block of
`advance_and_find_timesteps()` in `timestep.c` (spec: options.md MAKEGLASS).

* MAKEGLASS > 1 with ICFormat 1: instead of reading ICs, MAKEGLASS particles of type 1 are put
  at random positions (drand48 seeded with the rank, z-slabs of the box per rank), mass
  `Omega0·ρ_crit·BoxSize³/N`, at rest;
* every step, after the forces: gravity is reversed (`GravAccel = −GravAccel − GravPM`, GravPM
  cleared) and every particle is moved by `fac·GravAccel·2/(3H²)`, with `fac` limiting the largest
  move to the mean separation; velocities and accelerations are then zero.  The glass is written
  in the ordinary snapshots, to be used as initial conditions.

drand48 is the C library's 48-bit linear congruential generator, reproduced exactly
(:func:`drand48_sequence`), so the seeded positions are GADGET-2's.
"""

import math

import numba
import numpy as np

from .allvars import Allocation, Particles, SphParticles
from .logs import c_g, d09, print_root

_A = 0x5DEECE66D
_C = 0xB
_MASK48 = (1 << 48) - 1


@numba.njit(cache=True)
def drand48_sequence(seed, count):
    """`srand48(seed)` then `count` calls of `drand48()` (glibc: X = (seed << 16) + 0x330E,
    X ← a·X + c mod 2⁴⁸, value X/2⁴⁸)."""
    out = np.empty(count)
    x = ((np.int64(seed) & 0xFFFFFFFF) << 16) + 0x330E
    for k in range(count):
        x = (x * _A + _C) & _MASK48
        out[k] = x / 281474976710656.0
    return out


def seed_glass(run) -> None:
    """GADGET-2's `seed_glass()` (MAKEGLASS > 1, ICFormat 1): the Poisson particle set."""
    cfg = run.cfg
    p = run.params
    st = run.state
    comm = run.comm
    units = run.units
    total = int(cfg.MAKEGLASS)
    box = float(p.BoxSize)
    partmass = (float(p.Omega0) * (3 * units.Hubble * units.Hubble / (8 * math.pi * units.G))
                * (box * box * box) / total)
    st.tot_num_part = total
    st.tot_n_gas = 0
    st.mass_table = np.zeros(6)
    run.alloc = Allocation.of(float(p.PartAllocFactor), float(p.TreeAllocFactor), total, 0, comm.size)
    if comm.rank == 0:
        from . import structs

        size = structs.sizeof("particle_data", cfg)
        print("\nAllocated %s MByte for particle storage. %d\n" % (c_g(run.alloc.max_part * size / 1048576.0), size),
              flush=True)
    print_root(run, "\nGlass initialising\nPartMass= %s\nTotNumPart= %s\n\n" % (c_g(partmass), d09(total)))
    n = total // comm.size
    if comm.rank == comm.size - 1:
        n = total - (comm.size - 1) * n
    fdt, idt = np.dtype(cfg.FLOAT_DTYPE), np.dtype(cfg.ID_DTYPE)
    P = Particles.empty(n, fdt, idt, cfg)
    rnd = drand48_sequence(comm.rank, 3 * n).reshape(n, 3)
    ranges = np.array([box, box, box / comm.size])
    lower = np.array([0.0, 0.0, comm.rank * ranges[2]])
    P.pos[:] = (lower + ranges * rnd).astype(fdt)
    P.mass[:] = fdt.type(partmass)
    P.type[:] = 1
    P.id[:] = (1 + (total // comm.size) * comm.rank + np.arange(n)).astype(idt)
    run.P = P
    run.SphP = SphParticles.empty(0, fdt)


def glass_displacement(run) -> None:
    """The MAKEGLASS block of `advance_and_find_timesteps()`: reversed gravity moves the
    particles (FLOAT arithmetic as in C), velocities and accelerations become zero."""
    P = run.P
    st = run.state
    units = run.units
    fdt = P.grav_accel.dtype
    P.grav_pm[:] = -P.grav_pm
    P.grav_accel[:] = -P.grav_accel
    P.grav_accel[:] = P.grav_accel + P.grav_pm  # FLOAT sums
    P.grav_pm[:] = 0
    ga = P.grav_accel
    disp = np.sqrt((ga[:, 0] * ga[:, 0] + ga[:, 1] * ga[:, 1] + ga[:, 2] * ga[:, 2]).astype(np.float64))
    disp *= 2.0 / (3 * units.Hubble * units.Hubble)
    from .timestep import _c_order_sum

    dispmax = float(disp.max()) if disp.size else 0.0
    globmax = float(run.comm.allreduce_max(dispmax))
    globdisp2sum = float(run.comm.allreduce_sum(_c_order_sum(disp * disp)))
    p = run.params
    dmean = math.pow(float(P.mass[0]) / (float(p.Omega0) * 3 * units.Hubble * units.Hubble
                                         / (8 * math.pi * units.G)), 1.0 / 3)
    fac = dmean / globmax if globmax > dmean else 1.0
    print_root(run, "\nglass-making:  dmean= %s  global disp-maximum= %s  rms= %s\n\n"
               % (c_g(dmean), c_g(globmax), c_g(math.sqrt(globdisp2sum / st.tot_num_part))))
    P.vel[:] = 0
    P.pos[:] = (P.pos.astype(np.float64)
                + fac * ga.astype(np.float64) * 2.0 / (3 * units.Hubble * units.Hubble)).astype(fdt)
    P.grav_accel[:] = 0
