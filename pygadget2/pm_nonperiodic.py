"""The non-periodic PM meshes (vacuum boundaries, and the high-resolution zoom mesh): GADGET-2's
`pm_nonperiodic.c` (`pm_init_regionsize`, `pm_init_nonperiodic`, `pm_setup_nonperiodic_kernel`,
`pmforce_nonperiodic`, `pmpotential_nonperiodic`) (spec: algorithms.md §6).

The FFT mesh has GRID = 2·PMGRID cells per side, particles occupy the lower half (zero padding).
Mesh 0 covers the particles outside the PLACEHIGHRESREGION types (all particles without the
option), mesh 1 those types.  Region of a mesh: the extent of its particles (the largest side,
times ENLARGEREGION), centred; `TotalMeshSize = side·2.001·GRID/(GRID−10)`, the corner two
cells below.  Green's functions in mesh units, `u = r/(2·ASMTH/GRID)`: mesh 0
`−(1 − erfc(u))/r`, mesh 1 `−(erfc(u·Asmth1/Asmth0) − erfc(u))/r`, Fourier transformed once per
region and deconvolved with `(1/(sinc·sinc·sinc))⁴`.  A force: CIC of the particles inside the
mesh box (in double, `to_slab_fac = GRID/TotalMeshSize` is a double here), FFT, FLOAT complex
product with the Green's function, inverse FFT, four-point differences with
`fac = G/L⁴·(L/GRID)³/(2L/GRID)`, CIC interpolation added to `GravPM` (mesh 1: only the
high-resolution types).  Numbers and messages as GADGET-2; the FFT is the one of
:mod:`pygadget2.pm_mesh` (its roundings differ from FFTW 2's, see there).

pygadget2 additions (refused at start-up with a message, where GADGET-2 computes nonsense or
crashes): PMGRID < 6 for a non-periodic mesh (GADGET-2 divides by GRID − 10), a mask of
high-resolution types without particles (or no particles left for mesh 0), and a zoom mesh that
would not be finer than the mesh it refines ("PMGRID too small for the zoom region": with a small
PMGRID the coarse cut-off Rcut[0] is so large that the zoom mesh, padded by 2·Rcut[0], has
cells as large as the coarse mesh's, Asmth[1] ≥ Asmth[0], and GADGET-2's intermediate-range
Green's function changes sign).
"""

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from . import pm_mesh
from .endrun import EndRun
from .logs import c_g, c_int32, print_root
from .pm_periodic import allocation_message, fft_real_dtype


@dataclass
class NonPeriodicPM:
    """GADGET-2's statics of pm_nonperiodic.c (rebuilt at start-up; the regions, fields of
    All, are in `run.pm`)."""

    grid: int
    dec: pm_mesh.SlabDecomposition
    fft_dtype: np.dtype
    grids: tuple  # the meshes of this option set (0: coarse, 1: high-res)
    kernel: dict = field(default_factory=dict)  # grid -> Fourier-space Green's function


def pm_init_nonperiodic(run) -> NonPeriodicPM:
    """`pm_init_nonperiodic()`: slab layout and the kernel memory message."""
    cfg = run.cfg
    grid = 2 * int(cfg.PMGRID)
    if grid - 10 <= 0:
        raise EndRun(1, "pygadget2: PMGRID=%d is too small for a non-periodic mesh: GADGET-2 sizes it "
                        "with GRID - 10 = %d cells in a denominator (PMGRID must be at least 6). "
                        "Nothing was written.\n" % (int(cfg.PMGRID), grid - 10), collective=True)
    dec = pm_mesh.SlabDecomposition.of(grid, run.comm.rank, run.comm.size)
    if not cfg.PERIODIC:
        print_root(run, "".join("Task=%d  FFT-Slabs=%d\n" % (r, dec.slabs_per_task[r])
                                for r in range(run.comm.size)))
    grids = tuple(g for g, on in ((0, not cfg.PERIODIC), (1, bool(cfg.PLACEHIGHRESREGION))) if on)
    fdt = fft_real_dtype(cfg)
    print_root(run, "\nAllocated %s MByte for FFT kernel(s).\n\n"
               % c_g(len(grids) * dec.fftsize * fdt.itemsize / (1024.0 * 1024.0)))
    return NonPeriodicPM(grid, dec, fdt, grids)


def _is_highres(ptype, mask):
    return ((1 << ptype) & mask) != 0


def pm_init_regionsize(run) -> None:
    """`pm_init_regionsize()`: the regions of both meshes, Asmth/Rcut, the region messages."""
    cfg = run.cfg
    npm = run.pm_mesh.nonperiodic
    grid = npm.grid
    mask = int(cfg.PLACEHIGHRESREGION)
    P = run.P
    pos = P.pos.astype(np.float64)
    highres = _is_highres(P.type, mask) if mask else np.zeros(P.n, bool)
    xmin = np.full((2, 3), 1.0e36)
    xmax = np.full((2, 3), -1.0e36)
    for t, sel in ((0, ~highres), (1, highres)):
        if np.any(sel):
            xmin[t] = np.minimum(xmin[t], pos[sel].min(axis=0))
            xmax[t] = np.maximum(xmax[t], pos[sel].max(axis=0))
    xmin = run.comm.allreduce_min(xmin)
    xmax = run.comm.allreduce_max(xmax)
    _check_sets(run, xmin, xmax, mask)
    tms = np.zeros(2)
    for j in range(2):
        tms[j] = xmax[j][0] - xmin[j][0]
        tms[j] = max(tms[j], xmax[j][1] - xmin[j][1])
        tms[j] = max(tms[j], xmax[j][2] - xmin[j][2])
        if float(cfg.ENLARGEREGION):
            tms[j] *= float(cfg.ENLARGEREGION)
        for i in range(3):
            xmin[j][i] = (xmin[j][i] + xmax[j][i]) / 2 - tms[j] / 2
            xmax[j][i] = xmin[j][i] + tms[j]
    inner = tms.copy()
    for j in range(2):
        tms[j] *= 2.001 * grid / float(grid - 2 - 8)
    corner = np.zeros((2, 3))
    upper = np.zeros((2, 3))
    for j in range(2):
        for i in range(3):
            corner[j][i] = xmin[j][i] - 2.0005 * tms[j] / grid
            upper[j][i] = corner[j][i] + (grid // 2 - 1) * (tms[j] / grid)
    pm = run.pm
    asmth_f, rcut_f = float(cfg.ASMTH), float(cfg.RCUT)
    if not cfg.PERIODIC:
        pm.asmth[0] = asmth_f * tms[0] / grid
        pm.rcut[0] = rcut_f * pm.asmth[0]
    if mask:
        pm.asmth[1] = asmth_f * tms[1] / grid
        pm.rcut[1] = rcut_f * pm.asmth[1]
        if 2 * tms[1] / grid < pm.rcut[0]:
            tms[1] = 2 * (inner[1] + 2 * pm.rcut[0]) * grid / float(grid - 2)
            for i in range(3):
                corner[1][i] = xmin[1][i] - 1.0001 * pm.rcut[0]
                upper[1][i] = corner[1][i] + (grid // 2 - 1) * (tms[1] / grid)
            if 2 * tms[1] / grid > pm.rcut[0]:
                tms[1] = 2 * (inner[1] + 2 * pm.rcut[0]) * grid / float(grid - 10)
                for i in range(3):
                    corner[1][i] = xmin[1][i] - 1.0001 * (pm.rcut[0] + 2 * tms[1] / grid)
                    upper[1][i] = corner[1][i] + (grid // 2 - 1) * (tms[1] / grid)
            pm.asmth[1] = asmth_f * tms[1] / grid
            pm.rcut[1] = rcut_f * pm.asmth[1]
    pm.xmintot, pm.xmaxtot, pm.corner, pm.uppercorner, pm.total_mesh_size = xmin, xmax, corner, upper, tms
    text = ""
    if not cfg.PERIODIC:
        text += _region_text("coarse", xmin[0], xmax[0], inner[0], tms[0], grid)
    if mask:
        text += _region_text("high-res", xmin[1], xmax[1], inner[1], tms[1], grid)
    print_root(run, text)
    if mask:
        _check_zoom_mesh(run, tms, inner)


def _region_text(name, xmin, xmax, inner, tms, grid):
    return ("\nAllowed region for isolated PM mesh (%s):\n" % name
            + "(%s|%s|%s)  -> (%s|%s|%s)   ext=%s  totmeshsize=%s  meshsize=%s\n\n"
            % (c_g(xmin[0]), c_g(xmin[1]), c_g(xmin[2]), c_g(xmax[0]), c_g(xmax[1]), c_g(xmax[2]),
               c_g(inner), c_g(tms), c_g(tms / grid)))


def _check_sets(run, xmin, xmax, mask):
    """Both particle sets a mesh is placed on must exist (GADGET-2 would size a mesh from
    ±1e36)."""
    cfg = run.cfg
    if mask and not np.all(xmax[1] >= xmin[1]):
        raise EndRun(1, "pygadget2: PLACEHIGHRESREGION=%d, but there are no particles of those types "
                        "for the high-resolution mesh. Nothing was written.\n" % mask, collective=True)
    if not cfg.PERIODIC and not np.all(xmax[0] >= xmin[0]):
        raise EndRun(1, "pygadget2: every particle is of a PLACEHIGHRESREGION type (%d): none is left for "
                        "the base mesh of the non-periodic TreePM. Nothing was written.\n" % mask, collective=True)


def _check_zoom_mesh(run, tms, inner):
    """The zoom mesh must be finer than the mesh it refines: Asmth[1] < Asmth[0] (its cell
    TotalMeshSize[1]/GRID below the coarse cell), or the intermediate-range Green's function
    `erfc(u·Asmth1/Asmth0) − erfc(u)` changes sign."""
    cfg = run.cfg
    asmth = run.pm.asmth
    if asmth[1] >= asmth[0]:
        raise EndRun(1, "pygadget2: PMGRID=%d is too small for the high-resolution region (extent %g): "
                        "padded by twice the base mesh's cut-off Rcut[0]=%g, the zoom mesh would be %g "
                        "across, its cells (%g) not finer than those of the %s mesh (split scale %g >= "
                        "%g). Use a larger PMGRID (or a smaller RCUT/ASMTH). Nothing was written.\n"
                     % (int(cfg.PMGRID), inner[1], run.pm.rcut[0], tms[1], tms[1] / run.pm_mesh.nonperiodic.grid,
                        "periodic" if cfg.PERIODIC else "base", asmth[1], asmth[0]), collective=True)


@numba.njit(cache=True, parallel=True)
def real_space_kernel(out, x0, grid, asmth, ratio, highres):
    """The Green's function of mesh 0 (`highres` False) or 1 on the local x-slabs, in mesh
    units (`ratio` = Asmth[1]/Asmth[0])."""
    for il in numba.prange(out.shape[0]):
        x = np.float64(x0 + il) / grid
        if x >= 0.5:
            x -= 1.0
        for j in range(grid):
            y = np.float64(j) / grid
            if y >= 0.5:
                y -= 1.0
            for k in range(grid):
                z = np.float64(k) / grid
                if z >= 0.5:
                    z -= 1.0
                r = math.sqrt(x * x + y * y + z * z)
                u = 0.5 * r / (asmth / grid)
                if highres:
                    fac = math.erfc(u * ratio) - math.erfc(u)
                else:
                    fac = 1 - math.erfc(u)
                if r > 0:
                    out[il, j, k] = -fac / r
                elif highres:
                    out[il, j, k] = -(1 - ratio) / (math.sqrt(math.pi) * (asmth / grid))
                else:
                    out[il, j, k] = -1 / (math.sqrt(math.pi) * (asmth / grid))


@numba.njit(cache=True, parallel=True)
def deconvolve(parts, y0, n, sinc):
    """`re *= ff; im *= ff` with `ff = (1/(fx·fy·fz))⁴` for the modes with k² > 0."""
    for yl in numba.prange(parts.shape[0]):
        ky = pm_mesh.wavenumber(y0 + yl, n)
        fy = sinc[y0 + yl]
        for x in range(parts.shape[1]):
            kx = pm_mesh.wavenumber(x, n)
            for z in range(parts.shape[2] // 2):
                kz = pm_mesh.wavenumber(z, n)
                if kx * kx + ky * ky + kz * kz > 0:
                    ff = 1 / (sinc[x] * fy * sinc[z])
                    ff = ff * ff * ff * ff
                    parts[yl, x, 2 * z] = np.float64(parts[yl, x, 2 * z]) * ff
                    parts[yl, x, 2 * z + 1] = np.float64(parts[yl, x, 2 * z + 1]) * ff


def pm_setup_nonperiodic_kernel(run) -> None:
    """`pm_setup_nonperiodic_kernel()`: the Fourier-space Green's functions of the meshes."""
    npm = run.pm_mesh.nonperiodic
    dec = npm.dec
    comm = run.comm
    allocation_message(run, dec.fftsize, dec.maxfftsize, 0, npm.fft_dtype.itemsize,
                       "\nUsing %s MByte for non-periodic FFT computation.\n\n")
    asmth = run.pm.asmth
    sinc = pm_mesh.deconvolution_sinc(npm.grid)
    for grnr in npm.grids:
        real = np.zeros((dec.nslab_x, npm.grid, npm.grid), npm.fft_dtype)
        ratio = asmth[1] / asmth[0] if grnr == 1 else 0.0
        real_space_kernel(real, dec.slabstart_x, npm.grid, float(run.cfg.ASMTH), ratio, grnr == 1)
        cplx = pm_mesh.fft_forward(comm, dec, real)
        deconvolve(pm_mesh.real_view(cplx), dec.slabstart_y if comm.size > 1 else 0, npm.grid, sinc)
        npm.kernel[grnr] = cplx


@numba.njit(cache=True, parallel=True)
def _scale_modes(parts, fac):
    """`fft_of_rhogrid[ip].re = fac·re` (the potential): FLOAT part times double, rounded."""
    for y in numba.prange(parts.shape[0]):
        for x in range(parts.shape[1]):
            for z in range(parts.shape[2]):
                parts[y, x, z] = fac * np.float64(parts[y, x, z])


class RegionPatch:
    """The local particles on mesh `grnr`: cells, fractions, who is inside, the patch extents."""

    def __init__(self, run, grnr):
        npm = run.pm_mesh.nonperiodic
        P = run.P
        mask = int(run.cfg.PLACEHIGHRESREGION)
        self.to_slab_fac = npm.grid / run.pm.total_mesh_size[grnr]
        self.slab = np.empty((P.n, 3), np.int64)
        self.frac = np.empty((P.n, 3), np.float64)
        pm_mesh.region_cells(P.pos, run.pm.corner[grnr], self.to_slab_fac, self.slab, self.frac)
        pos = P.pos
        self.inside = np.all((pos >= run.pm.corner[grnr]) & (pos < run.pm.uppercorner[grnr]), axis=1)
        self.highres = _is_highres(P.type, mask) if mask else np.zeros(P.n, bool)
        self.checked = np.ones(P.n, bool) if grnr == 0 else self.highres

    def outside_particles(self, run, grnr):
        """The checked particles outside [Xmintot, Xmaxtot] (indices)."""
        npm = run.pm_mesh.nonperiodic
        pos = run.P.pos
        return np.flatnonzero(self.checked & np.any((pos < run.pm.xmintot[grnr]) | (pos > run.pm.xmaxtot[grnr]), axis=1))


def _region_check(run, grnr, patch) -> bool:
    """GADGET-2's test that the mesh region holds its particles (each rank prints its first
    one outside; the total is counted); True if the caller must set the region up again."""
    P = run.P
    outside = patch.outside_particles(run, grnr)
    if outside.size:
        first = int(outside[0])
        print("Particle Id=%d on task=%d with coordinates (%s|%s|%s) lies outside PM mesh.\nStopping"
              % (c_int32(int(P.id[first])), run.comm.rank, *[c_g(x) for x in P.pos[first]]), flush=True)
    flagsum = int(run.comm.allreduce_sum(int(outside.size)))
    if flagsum > 0:
        print_root(run, "In total %d particles were outside allowed range.\n" % flagsum)
        return True
    return False


def _mesh_potential(run, grnr, patch, potential):
    """CIC onto the mesh, FFT, product with the Green's function, inverse FFT; returns the
    potential on the local patch (two border cells) and the patch extent used for the read-out."""
    npm = run.pm_mesh.nonperiodic
    comm = run.comm
    dec = npm.dec
    grid = npm.grid
    P = run.P
    meshmin, meshmax = pm_mesh.mesh_extent(patch.slab, patch.inside, grid)
    lists = comm.allgather((meshmin, meshmax))
    dims = tuple(int(d) for d in np.maximum(meshmax - meshmin + 2, 0))
    run.tree = None  # force_treefree
    allocation_message(run, dec.fftsize, dec.maxfftsize, int(np.prod([d + 4 for d in dims])),
                       npm.fft_dtype.itemsize, "\nUsing %s MByte for non-periodic FFT computation.\n\n")
    buffers = run.pm_mesh.buffers
    work = pm_mesh.take(buffers, "patch", dims, npm.fft_dtype, zero=True)
    index = np.flatnonzero(patch.inside).astype(np.int64)
    if index.size:
        pm_mesh.cic_assign(patch.slab, patch.frac, P.mass, index, meshmin, work)
    rho = pm_mesh.scatter_density(comm, dec, work, meshmin, lists, False, npm.fft_dtype, buffers)
    cplx = pm_mesh.fft_forward(comm, dec, rho, buffers)
    parts = pm_mesh.real_view(cplx)
    pm_mesh.multiply_modes(parts, pm_mesh.real_view(npm.kernel[grnr]))
    if potential:
        tms = run.pm.total_mesh_size[grnr]
        _scale_modes(parts, float(run.units.G) / math.pow(tms, 4) * math.pow(tms / grid, 3))
    phi = pm_mesh.fft_inverse(comm, dec, cplx, buffers)
    if grnr == 1:  # the read-out patch of the high-resolution particles
        meshmin, meshmax = pm_mesh.mesh_extent(patch.slab, patch.inside & patch.highres, grid)
        lists = comm.allgather((meshmin, meshmax))
    if np.any(meshmin < 2):
        raise EndRun(131231, "", collective=False)
    if np.any(meshmax > grid // 2 - 3):
        raise EndRun(131288, "", collective=False)
    return pm_mesh.gather_potential(comm, dec, phi, meshmin, meshmax, lists, False, buffers), meshmin, meshmax


def _readout_index(run, grnr, patch):
    return np.flatnonzero(patch.highres if grnr == 1 else np.ones(run.P.n, bool)).astype(np.int64)


def pmforce_nonperiodic(run, grnr) -> int:
    """`pmforce_nonperiodic(grnr)`: adds mesh `grnr`'s force to GravPM; 1 if a particle lies
    outside the mesh region (nothing computed then)."""
    print_root(run, "Starting non-periodic PM calculation (grid=%d).\n" % grnr)
    npm = run.pm_mesh.nonperiodic
    patch = RegionPatch(run, grnr)
    if _region_check(run, grnr, patch):
        return 1
    phi, meshmin, meshmax = _mesh_potential(run, grnr, patch, potential=False)
    tms = run.pm.total_mesh_size[grnr]
    fac = float(run.units.G) / math.pow(tms, 4) * math.pow(tms / npm.grid, 3)
    fac *= 1 / (2 * tms / npm.grid)
    dims = tuple(int(d) for d in meshmax - meshmin + 2)
    force = pm_mesh.take(run.pm_mesh.buffers, "complex", (3,) + dims, npm.fft_dtype)
    pm_mesh.four_point_forces(phi, fac, force)
    index = _readout_index(run, grnr, patch)
    if index.size:
        pm_mesh.readout_forces(patch.slab, patch.frac, index, meshmin, force, run.P.grav_pm, True)
    _finish(run)
    print_root(run, "done PM.\n")
    return 0


def pmpotential_nonperiodic(run, grnr) -> int:
    """`pmpotential_nonperiodic(grnr)`: adds mesh `grnr`'s potential; 1 if a particle lies
    outside the mesh region."""
    print_root(run, "Starting non-periodic PM-potential calculation.\n")
    patch = RegionPatch(run, grnr)
    if _region_check(run, grnr, patch):
        return 1
    phi, meshmin, meshmax = _mesh_potential(run, grnr, patch, potential=True)
    inner = np.ascontiguousarray(phi[2:-2, 2:-2, 2:-2])
    index = _readout_index(run, grnr, patch)
    if index.size:
        pm_mesh.readout_potential_sum(patch.slab, patch.frac, index, meshmin, inner, run.P.potential)
    _finish(run)
    print_root(run, "done PM-potential.\n")
    return 0


def _finish(run):
    st = run.state
    st.num_forces_since_last_domain_decomp = int(1 + st.tot_num_part * float(run.params.TreeDomainUpdateFrequency))
