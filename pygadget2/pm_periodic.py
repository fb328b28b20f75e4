"""The periodic PM long-range force and potential: GADGET-2's `pm_periodic.c`
(`pm_init_periodic`, `pmforce_periodic`, `pmpotential_periodic`) (spec: algorithms.md §5,
logs.md §7.1/§7.2 for the messages).

`Asmth[0] = ASMTH·BoxSize/PMGRID`, `Rcut[0] = RCUT·Asmth[0]`, `to_slab_fac = PMGRID/BoxSize`
stored as FLOAT.  A force computation: the cells and CIC fractions of the local particles (in
FLOAT, as GADGET-2's `to_slab_fac·Pos`), CIC onto the local patch, the patches added onto the
FFT slabs of their owners (hypercube order), the forward FFT, the Green's function
`−exp(−k²·(2π·Asmth/L)²)/k²` times the CIC deconvolution `1/(sinc·sinc·sinc)⁴` (the k = 0 mode
zeroed), the inverse FFT, the potential fetched back onto the patch with two border cells,
four-point differences with `fac = G/(π·L)·PMGRID/(2·L)`, and the CIC interpolation into
`GravPM` (FLOAT).  The potential uses the Green's function times `G/(π·L)` and adds each of the
eight interpolation terms to the FLOAT `Potential` in turn.  The mesh and FFT machinery, and
why the FFT's own roundings differ from FFTW 2's, are in :mod:`pygadget2.pm_mesh`.

pygadget2 differences: the tree is not freed and reallocated around the FFT (GADGET-2 does so
to save memory; the tree is rebuilt after a PM step in both codes anyway), and the Green's
function is computed once and kept (up to GREEN_CACHE_BYTES per rank; the same double values
per mode as GADGET-2's loop computes at every call).
"""

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from . import pm_mesh
from .logs import c_g, print_root


@dataclass
class PeriodicPM:
    """The periodic mesh of one run (GADGET-2's statics of pm_periodic.c)."""

    n: int  # PMGRID
    dec: pm_mesh.SlabDecomposition
    to_slab_fac: np.floating  # FLOAT
    fft_dtype: np.dtype  # fftw_real
    asmth: float  # Asmth[0]
    green: dict = field(default_factory=dict)  # potential? -> Green's function of this rank


def fft_real_dtype(cfg) -> np.dtype:
    """fftw_real: double with DOUBLEPRECISION_FFTW or NOTYPEPREFIX_FFTW (FFTW 2's unprefixed
    libraries are double precision in its default build), float otherwise."""
    return np.dtype(np.float64 if (cfg.DOUBLEPRECISION_FFTW or cfg.NOTYPEPREFIX_FFTW) else np.float32)


def pm_init_periodic(run) -> PeriodicPM:
    """`pm_init_periodic()`: split scales, slab layout (`Task=%d  FFT-Slabs=%d` lines)."""
    cfg = run.cfg
    n = int(cfg.PMGRID)
    box = float(run.params.BoxSize)
    asmth = float(cfg.ASMTH) * box / n
    run.pm.asmth[0] = asmth
    run.pm.rcut[0] = float(cfg.RCUT) * asmth
    dec = pm_mesh.SlabDecomposition.of(n, run.comm.rank, run.comm.size)
    print_root(run, "".join("Task=%d  FFT-Slabs=%d\n" % (r, dec.slabs_per_task[r]) for r in range(run.comm.size)))
    fdt = np.dtype(cfg.FLOAT_DTYPE)
    return PeriodicPM(n, dec, fdt.type(n / box), fft_real_dtype(cfg), asmth)


@numba.njit(cache=True, parallel=True)
def green_function(ny, y0, n, sinc, asmth2, fac, potential):
    """GADGET-2's smoothed, deconvolved Green's function of the local y-slabs (rows from global
    y = y0): `−exp(−k²·asmth2)/k² [·fac]·(1/(fx·fy·fz))⁴`, in double; 1 where k² = 0 (the mode
    GADGET-2 leaves alone and zeroes afterwards).  Symmetric in x and y, so it serves the
    untransposed one-rank layout as well."""
    out = np.empty((ny, n, n // 2 + 1))
    for yl in numba.prange(ny):
        ky = pm_mesh.wavenumber(y0 + yl, n)
        fy = sinc[y0 + yl]
        for x in range(n):
            kx = pm_mesh.wavenumber(x, n)
            fx = sinc[x]
            for z in range(n // 2 + 1):
                kz = pm_mesh.wavenumber(z, n)
                k2 = kx * kx + ky * ky + kz * kz
                smth = 1.0
                if k2 > 0:
                    if potential:
                        smth = -math.exp(-k2 * asmth2) / k2 * fac
                    else:
                        smth = -math.exp(-k2 * asmth2) / k2
                    ff = 1 / (fx * fy * sinc[z])
                    smth *= ff * ff * ff * ff
                out[yl, x, z] = smth
    return out


@numba.njit(cache=True, parallel=True)
def apply_green(parts, green):
    """`fft_of_rhogrid[ip].re *= smth; .im *= smth` (FLOAT parts times double, rounded)."""
    for yl in numba.prange(parts.shape[0]):
        for x in range(parts.shape[1]):
            for z in range(parts.shape[2] // 2):
                g = green[yl, x, z]
                parts[yl, x, 2 * z] = np.float64(parts[yl, x, 2 * z]) * g
                parts[yl, x, 2 * z + 1] = np.float64(parts[yl, x, 2 * z + 1]) * g


GREEN_CACHE_BYTES = 1 << 27  # Green's functions up to this size (per rank) are kept


def green_of(run, pm, potential: bool):
    """The Green's function of this rank's modes (kept in `pm.green` when small enough)."""
    if potential in pm.green:
        return pm.green[potential]
    dec = pm.dec
    box = float(run.params.BoxSize)
    asmth2 = (2 * math.pi) * pm.asmth / box
    asmth2 *= asmth2
    fac = float(run.units.G) / (math.pi * box)
    rows = dec.nslab_y if run.comm.size > 1 else pm.n
    y0 = dec.slabstart_y if run.comm.size > 1 else 0
    green = green_function(rows, y0, pm.n, pm_mesh.deconvolution_sinc(pm.n), asmth2, fac, potential)
    if green.nbytes <= GREEN_CACHE_BYTES:
        pm.green[potential] = green
    return green


class MeshPatch:
    """The local particles on the periodic mesh: cells, CIC fractions, the patch extent of
    every rank."""

    def __init__(self, run, pm: PeriodicPM):
        P = run.P
        self.index = np.arange(P.n, dtype=np.int64)
        self.slab = np.empty((P.n, 3), np.int32)  # cells below PMGRID: 12 bytes a particle, not 24
        self.frac = np.empty((P.n, 3), np.float64)
        pm_mesh.periodic_cells(P.pos, pm.to_slab_fac, pm.n, self.slab, self.frac)
        self.meshmin, self.meshmax = pm_mesh.mesh_extent(self.slab, None, pm.n)
        self.lists = run.comm.allgather((self.meshmin, self.meshmax))
        self.dims = tuple(int(d) for d in np.maximum(self.meshmax - self.meshmin + 2, 0))


def allocation_message(run, fftsize, maxfftsize, dimprod, real_bytes, text):
    """`pm_init_*_allocate(dimprod)`'s first-call message: the bytes of rhogrid, forcegrid,
    workspace (fftsize, max(fftsize, dimprod), max(maxfftsize, dimprod) fftw_reals)."""
    dimprodmax = int(run.comm.allreduce_max(dimprod))
    if run.pm_mesh.first_alloc.get(text, True):
        run.pm_mesh.first_alloc[text] = False
        total = real_bytes * (fftsize + max(fftsize, dimprodmax) + max(maxfftsize, dimprodmax))
        print_root(run, text % c_g(total / (1024.0 * 1024.0)))


def _mesh_potential(run, pm: PeriodicPM, patch: MeshPatch, potential: bool):
    """CIC, FFT, Green's function, inverse FFT: the mesh potential on the patch (with borders)."""
    comm = run.comm
    dec = pm.dec
    allocation_message(run, dec.fftsize, dec.maxfftsize, int(np.prod([d + 4 for d in patch.dims])),
                       pm.fft_dtype.itemsize, "\nAllocated %s MByte for FFT data.\n\n")
    buffers = run.pm_mesh.buffers
    work = pm_mesh.take(buffers, "patch", patch.dims, pm.fft_dtype, zero=True)
    if patch.index.size:
        pm_mesh.cic_assign(patch.slab, patch.frac, run.P.mass, patch.index, patch.meshmin, work)
    rho = pm_mesh.scatter_density(comm, dec, work, patch.meshmin, patch.lists, True, pm.fft_dtype, buffers)
    cplx = pm_mesh.fft_forward(comm, dec, rho, buffers)
    apply_green(pm_mesh.real_view(cplx), green_of(run, pm, potential))
    if dec.slabstart_y == 0 and dec.nslab_y > 0:
        cplx[0, 0, 0] = 0
    phi = pm_mesh.fft_inverse(comm, dec, cplx, buffers)
    return pm_mesh.gather_potential(comm, dec, phi, patch.meshmin, patch.meshmax, patch.lists, True, buffers)


def _finish(run):
    st = run.state
    st.num_forces_since_last_domain_decomp = int(1 + st.tot_num_part * float(run.params.TreeDomainUpdateFrequency))


def pmforce_periodic(run) -> None:
    """`pmforce_periodic()`: the long-range force of every local particle into `GravPM`."""
    print_root(run, "Starting periodic PM calculation.\n")
    run.tree = None  # force_treefree: the tree is rebuilt after the PM step
    pm = run.pm_mesh.periodic
    patch = MeshPatch(run, pm)
    phi = _mesh_potential(run, pm, patch, potential=False)
    box = float(run.params.BoxSize)
    fac = float(run.units.G) / (math.pi * box)
    fac *= 1 / (2 * box / pm.n)
    force = pm_mesh.take(run.pm_mesh.buffers, "complex", (3,) + patch.dims, pm.fft_dtype)
    pm_mesh.four_point_forces(phi, fac, force)
    if patch.index.size:
        pm_mesh.readout_forces(patch.slab, patch.frac, patch.index, patch.meshmin, force, run.P.grav_pm, False)
    _finish(run)
    print_root(run, "done PM.\n")


def pmpotential_periodic(run) -> None:
    """`pmpotential_periodic()`: adds the long-range potential to `Potential`."""
    print_root(run, "Starting periodic PM calculation.\n")
    run.tree = None
    pm = run.pm_mesh.periodic
    patch = MeshPatch(run, pm)
    phi = _mesh_potential(run, pm, patch, potential=True)
    inner = np.ascontiguousarray(phi[2:-2, 2:-2, 2:-2])
    if patch.index.size:
        pm_mesh.readout_potential_terms(patch.slab, patch.frac, patch.index, patch.meshmin, inner,
                                        run.P.potential)
    _finish(run)
    print_root(run, "done PM-Potential.\n")
