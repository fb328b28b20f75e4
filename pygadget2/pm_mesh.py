"""The mesh machinery shared by the periodic and the non-periodic PM force: GADGET-2's
`pm_periodic.c` / `pm_nonperiodic.c` around their FFTs (spec: algorithms.md §5, §6).

* :class:`SlabDecomposition` – FFTW 2's MPI slab layout (`rfftwnd_mpi_local_sizes`): rank r
  holds the x-slabs `[slabstart_x, slabstart_x + nslab_x)` of the real mesh and, after the
  forward transform in FFTW_TRANSPOSED_ORDER, the y-slabs `[slabstart_y, ...)` of the complex
  one; `ceil(N/NTask)` slabs per rank, the last ranks take what is left.
* :func:`fft_forward` / :func:`fft_inverse` – the 3-D real FFT of the slab-distributed mesh
  (unnormalised both ways, as FFTW's): `scipy.fft` transforms along z (real) and y on the local
  x-slabs, a slab transpose through the communication layer (`comm.alltoallv_array`), the
  transform along x on the local y-slabs; the inverse in reverse.  The same 1-D transforms in
  the same order at every number of ranks, so 1 and N ranks give the same bits from the same
  mesh.  Single precision unless DOUBLEPRECISION_FFTW (or NOTYPEPREFIX_FFTW, whose unprefixed
  FFTW 2 libraries are double precision in FFTW's default build).

  Why not GADGET-2's bits here: FFTW 2 computes each transform with codelets and a plan chosen
  at run time (FFTW_ESTIMATE), i.e. its own sequence of single-precision operations that no
  other library repeats.  pygadget2 therefore transforms a single-precision mesh in double
  precision (pocketFFT, scipy.fft) and rounds the result to float once: what remains between
  the two is FFTW 2's own rounding, not the sum of two libraries' roundings (measured on
  lcdm_forcetest's twin: max tree + PM force difference 2.3e-5 against 4.2e-5 with a
  single-precision pocketFFT; on lcdm_gas_np1 the snapshots' distance to GADGET-2's shrank
  from 1.26x to 1.16x GADGET-2's own np-1 vs np-2 spread; README).  Everything before and
  after the transforms (cell indices, CIC weights, the sums onto the mesh in GADGET's order,
  the Green's function, the four-point differences, the interpolation, every FLOAT rounding)
  is GADGET-2's arithmetic.

* kernels (numba, pure functions of arrays): cell indices and CIC fractions of the particles,
  CIC assignment onto a local patch (sequential, in particle order: float sums), the four-point
  differences, CIC interpolation of forces and potentials;
* patch transfers (through `comm.sendrecv_array`, in GADGET-2's hypercube order, level 0 first):
  a rank's density patch added onto the slabs of their owners, the potential of the slabs
  fetched back into the patch (with a border of two cells for the differencing).
* :class:`MeshBuffers` – the meshes' memory kept from one PM step to the next (pygadget2's
  addition; GADGET-2 allocates and frees its FFT workspace at every PM step).
"""

import math
from dataclasses import dataclass

import numba
import numpy as np


# --------------------------------------------------------------------------------------------
# slab decomposition
# --------------------------------------------------------------------------------------------

def fftw_local_sizes(n: int, ntask: int):
    """FFTW 2's `transpose_mpi_get_local_size` for every rank: (counts, starts)."""
    per = (n + ntask - 1) // ntask
    starts = [min(per * r, n) for r in range(ntask)]
    counts = [max(0, min(per, n - s)) for s in starts]
    return counts, starts


@dataclass
class SlabDecomposition:
    """The slab layout of an N³ real FFT over the ranks (GADGET-2's slab_to_task etc.)."""

    n: int
    rank: int
    ntask: int
    slabs_per_task: list
    first_slab_of_task: list
    ny_per_task: list
    first_y_of_task: list
    slab_to_task: np.ndarray
    fftsize: int  # real numbers of the local FFT array (FFTW's total_local_size)
    maxfftsize: int

    @classmethod
    def of(cls, n: int, rank: int, ntask: int) -> "SlabDecomposition":
        counts, starts = fftw_local_sizes(n, ntask)
        slab_to_task = np.zeros(n, np.int64)
        for r in range(ntask):
            slab_to_task[starts[r]:starts[r] + counts[r]] = r
        nzc = n // 2 + 1
        sizes = [2 * nzc * max(counts[r] * n, counts[r] * n) for r in range(ntask)]
        return cls(n, rank, ntask, counts, starts, counts, starts, slab_to_task, sizes[rank], max(sizes))

    @property
    def nslab_x(self):
        return self.slabs_per_task[self.rank]

    @property
    def slabstart_x(self):
        return self.first_slab_of_task[self.rank]

    @property
    def nslab_y(self):
        return self.ny_per_task[self.rank]

    @property
    def slabstart_y(self):
        return self.first_y_of_task[self.rank]


def hypercube_levels(rank: int, size: int):
    """GADGET-2's `for(level = 0; level < (1 << PTask); level++) recvTask = ThisTask ^ level`
    (partners < NTask; level 0 is the rank itself)."""
    ptask = 0
    while (1 << ptask) < size:
        ptask += 1
    return [(level, rank ^ level) for level in range(1 << ptask) if (rank ^ level) < size]


# --------------------------------------------------------------------------------------------
# the meshes' memory
# --------------------------------------------------------------------------------------------

class MeshBuffers:
    """The large arrays of a PM step, in buffers kept from one PM step to the next.

    Freed meshes go back to the system (glibc's mmap threshold is pinned low for the peak
    memory, `system.pin_malloc_mmap_threshold`), so every fresh mesh faulted its pages in
    again: about 150 MB a PM step at PMGRID=128, 8.9 of lcdm_gas's 11.4 s of PM time to
    a = 0.25 on a 2-core AMD EPYC guest (README, ninth session).  Each buffer serves arrays whose lives do not
    overlap (a buffer grows to the largest of them; views of it are handed out):

    * "patch": the CIC patch, then (after its transfer onto the slabs) the potential patch;
    * "slab": the FLOAT slabs (density), the FLOAT complex result of the forward transform
      (after the double copy of the density), the FLOAT potential slabs (after the double
      copy of the complex mesh);
    * "real": the double real mesh of both transforms;
    * "complex": the double complex mesh of both transforms, then the force mesh;
    * at several ranks, for the slab transposes: "send" and "recv" (the blocks to and from the
      other ranks), "gather" (the received blocks in x order; the result of the transpose back
      to x-slabs) and "transposed" (the y-slab mesh).  Fresh, they faulted in about 42 MB per
      transpose, two transposes a PM step (lcdm_gas_np2: 6.6 million page faults, 26 s of
      system time in a 68 s run).  "send" and "recv" also carry the patch transfers of
      `scatter_density` and `gather_potential` (fresh, about 13 MB a PM step: lcdm_gas_np2 had
      1.44 million page faults and 12.4 s of system time with them, 0.74 million and 8.5 s
      without, twenty-fourth session).
    """

    def __init__(self):
        self._memory = {}

    def empty(self, name, shape, dtype) -> np.ndarray:
        dtype = np.dtype(dtype)
        shape = tuple(int(d) for d in shape)
        nbytes = math.prod(shape) * dtype.itemsize
        memory = self._memory.get(name)
        if memory is None or memory.nbytes < nbytes:
            memory = self._memory[name] = np.empty(max(nbytes, 1), np.uint8)
        return memory[:nbytes].view(dtype).reshape(shape)

    def zeros(self, name, shape, dtype) -> np.ndarray:
        array = self.empty(name, shape, dtype)
        array.fill(0)
        return array


def take(buffers, name, shape, dtype, zero=False) -> np.ndarray:
    """An array from `buffers` (a MeshBuffers, or None for a fresh array)."""
    if buffers is None:
        return np.zeros(shape, dtype) if zero else np.empty(shape, dtype)
    return buffers.zeros(name, shape, dtype) if zero else buffers.empty(name, shape, dtype)


# --------------------------------------------------------------------------------------------
# the distributed FFT
# --------------------------------------------------------------------------------------------

try:  # scipy.fft's own pocketFFT calls, which take an output array (scipy.fft's functions do not)
    from scipy.fft._pocketfft import pypocketfft as _pocketfft
except ImportError:  # pragma: no cover (another scipy layout: the public functions, fresh outputs)
    _pocketfft = None


def _rfft_z(real, out, workers):
    """`scipy.fft.rfft(real, axis=2, workers=workers)`, into `out` where possible."""
    if _pocketfft is None:
        import scipy.fft

        return scipy.fft.rfft(real, axis=2, workers=workers)
    return _pocketfft.r2c(real, (2,), True, 0, out, workers)


def _irfft_z(cplx, n, out, workers):
    """`scipy.fft.irfft(cplx, n=n, axis=2, workers=workers, norm="forward")` (unnormalised),
    into `out` where possible."""
    if _pocketfft is None:
        import scipy.fft

        return scipy.fft.irfft(cplx, n=n, axis=2, workers=workers, norm="forward")
    return _pocketfft.c2r(cplx, (2,), n, False, 0, out, workers)


def fft_workers() -> int:
    return max(1, int(numba.get_num_threads()))


def _exchange_blocks(comm, cplx, counts, starts, their_rows, my_count, buffers):
    """Send `cplx[:, starts[r]:starts[r]+counts[r], :]` to rank r (through the comm layer, as
    FLOAT parts); returns the block received from each rank r, shaped (their_rows[r], my_count,
    Nc).  The blocks are packed into and received in MeshBuffers' "send" and "recv"."""
    nx, _, nzc = cplx.shape
    real = cplx.real.dtype
    sizes = [nx * c * nzc * 2 for c in counts]
    send = take(buffers, "send", (sum(sizes),), real)
    offset = 0
    for c, s, size in zip(counts, starts, sizes):
        send[offset:offset + size].view(cplx.dtype).reshape(nx, c, nzc)[...] = cplx[:, s:s + c, :]
        offset += size
    recv_sizes = [rows * my_count * nzc * 2 for rows in their_rows]
    got = comm.alltoallv_array(send, sizes, out=take(buffers, "recv", (sum(recv_sizes),), real))
    out = []
    offset = 0
    for rows, size in zip(their_rows, recv_sizes):
        out.append(got[offset:offset + size].view(cplx.dtype).reshape(rows, my_count, nzc))
        offset += size
    return out


def _transpose_to_y(comm, dec, cplx, buffers=None):
    """(nslab_x, N_y, Nc) on each rank -> (nslab_y, N_x, Nc): the FFTW_TRANSPOSED_ORDER layout
    (in MeshBuffers' "transposed"; "gather" holds the blocks in x order on the way)."""
    blocks = _exchange_blocks(comm, cplx, dec.ny_per_task, dec.first_y_of_task, dec.slabs_per_task, dec.nslab_y,
                              buffers)
    gathered = take(buffers, "gather", (dec.n, dec.nslab_y, cplx.shape[2]), cplx.dtype)
    for block, x0 in zip(blocks, dec.first_slab_of_task):
        gathered[x0:x0 + block.shape[0]] = block
    out = take(buffers, "transposed", (dec.nslab_y, dec.n, cplx.shape[2]), cplx.dtype)
    np.copyto(out, gathered.transpose(1, 0, 2))
    return out


def _transpose_to_x(comm, dec, cplx, buffers=None):
    """(nslab_y, N_x, Nc) -> (nslab_x, N_y, Nc): the inverse of :func:`_transpose_to_y` (in
    MeshBuffers' "gather")."""
    blocks = _exchange_blocks(comm, cplx, dec.slabs_per_task, dec.first_slab_of_task, dec.ny_per_task, dec.nslab_x,
                              buffers)
    out = take(buffers, "gather", (dec.nslab_x, dec.n, cplx.shape[2]), cplx.dtype)
    for block, y0 in zip(blocks, dec.first_y_of_task):
        out[:, y0:y0 + block.shape[0]] = block.transpose(1, 0, 2)
    return out


def fft_forward(comm, dec, rho, buffers=None):
    """The unnormalised forward real FFT of the x-slabs `rho` (nslab_x, N, N) of this rank:
    the complex mesh of this rank's y-slabs, indexed [y - slabstart_y, x, z] (z ≤ N/2).  On one
    rank the transpose is left out: the array is indexed [x, y, z], the same numbers (the
    transform along x of the transposed array gives the same bits, and the Green's functions
    are symmetric in x and y).  A single-precision mesh is transformed in double precision and
    the result rounded to float once (see the module docstring).  `buffers`: MeshBuffers for
    the work arrays and the result (None: fresh arrays)."""
    import scipy.fft

    workers = fft_workers()
    single = rho.dtype == np.float32
    real = rho
    if single:
        real = take(buffers, "real", rho.shape, np.float64)
        np.copyto(real, rho)
    cplx = _rfft_z(real, take(buffers, "complex", rho.shape[:2] + (rho.shape[2] // 2 + 1,), np.complex128),
                   workers)
    cplx = scipy.fft.fft(cplx, axis=1, workers=workers, overwrite_x=True)
    if comm.size == 1:
        cplx = scipy.fft.fft(cplx, axis=0, workers=workers, overwrite_x=True)
    else:
        cplx = _transpose_to_y(comm, dec, cplx, buffers)
        cplx = scipy.fft.fft(cplx, axis=1, workers=workers, overwrite_x=True)
    if not single:
        return cplx
    rounded = take(buffers, "slab", cplx.shape, np.complex64)
    np.copyto(rounded, cplx)
    return rounded


def fft_inverse(comm, dec, cplx, buffers=None):
    """The unnormalised inverse of :func:`fft_forward`: the real x-slabs (nslab_x, N, N)
    (in double precision, rounded to float once for a single-precision mesh).  `buffers` as
    for fft_forward (`cplx` may be its result: it is read before its buffer is reused)."""
    import scipy.fft

    workers = fft_workers()
    n = dec.n
    single = cplx.dtype == np.complex64
    if single:
        double = take(buffers, "complex", cplx.shape, np.complex128)
        np.copyto(double, cplx)
        cplx = double
    if comm.size == 1:
        cplx = scipy.fft.ifft(cplx, axis=0, workers=workers, norm="forward", overwrite_x=True)
    else:
        cplx = scipy.fft.ifft(cplx, axis=1, workers=workers, norm="forward", overwrite_x=True)
        cplx = _transpose_to_x(comm, dec, cplx, buffers)
    cplx = scipy.fft.ifft(cplx, axis=1, workers=workers, norm="forward", overwrite_x=True)
    real = _irfft_z(cplx, n, take(buffers, "real", cplx.shape[:2] + (n,), np.float64), workers)
    if not single:
        return real
    rounded = take(buffers, "slab", real.shape, np.float32)
    np.copyto(rounded, real)
    return rounded


def real_view(cplx):
    """The complex mesh (ny, nx, nzc) as its FLOAT parts (ny, nx, 2·nzc): re, im of each mode."""
    return cplx.view(cplx.real.dtype)


@numba.njit(cache=True, parallel=True)
def multiply_modes(parts, kernel):
    """`re = rho.re·k.re − rho.im·k.im; im = rho.re·k.im + rho.im·k.re` with the FLOAT (fftw_real)
    products and sums of pm_nonperiodic.c (`parts`, `kernel`: :func:`real_view` arrays)."""
    for y in numba.prange(parts.shape[0]):
        for x in range(parts.shape[1]):
            for z in range(parts.shape[2] // 2):
                a = parts[y, x, 2 * z]
                b = parts[y, x, 2 * z + 1]
                c = kernel[y, x, 2 * z]
                d = kernel[y, x, 2 * z + 1]
                parts[y, x, 2 * z] = a * c - b * d
                parts[y, x, 2 * z + 1] = a * d + b * c


@numba.njit(cache=True)
def deconvolution_sinc(n):
    """fx of each mesh index: `fx = (π·kx)/N; fx = sin(fx)/fx` (1 for kx = 0), with kx = x, or
    x − N for x > N/2 (C integer division)."""
    out = np.ones(n)
    for x in range(n):
        kx = np.float64(x - n) if x > n // 2 else np.float64(x)
        if kx != 0:
            f = (math.pi * kx) / n
            out[x] = math.sin(f) / f
    return out


@numba.njit(cache=True, inline="always")
def wavenumber(x, n):
    return np.float64(x - n) if x > n // 2 else np.float64(x)


# --------------------------------------------------------------------------------------------
# particles -> cells
# --------------------------------------------------------------------------------------------

@numba.njit(cache=True, parallel=True)
def periodic_cells(pos, to_slab_fac, n, slab, frac):
    """`slab = to_slab_fac·Pos` in FLOAT arithmetic (to_slab_fac is FLOAT), truncated, capped at
    N−1; `d = to_slab_fac·Pos − slab` (exact in double: the float difference has no rounding)."""
    for i in numba.prange(pos.shape[0]):
        for j in range(3):
            t = to_slab_fac * pos[i, j]
            s = np.int64(t)
            if s >= n:
                s = n - 1
            slab[i, j] = s
            frac[i, j] = np.float64(t) - s


@numba.njit(cache=True, parallel=True)
def region_cells(pos, corner, to_slab_fac, slab, frac):
    """The non-periodic meshes' cells: `to_slab_fac·(Pos − Corner)` in double, truncated."""
    for i in numba.prange(pos.shape[0]):
        for j in range(3):
            t = to_slab_fac * (np.float64(pos[i, j]) - corner[j])
            s = np.int64(t)
            slab[i, j] = s
            frac[i, j] = t - s


def mesh_extent(slab, selected, n):
    """GADGET's meshmin/meshmax of the selected particles (a mask; None: all, without a copy of
    their cells), PMGRID/0 when there are none."""
    if slab.shape[0] == 0 or (selected is not None and not np.any(selected)):
        return np.full(3, n, np.int64), np.zeros(3, np.int64)
    chosen = slab if selected is None else slab[selected]
    return chosen.min(axis=0).astype(np.int64), chosen.max(axis=0).astype(np.int64)


@numba.njit(cache=True)
def cic_assign(slab, frac, mass, index, meshmin, patch):
    """CIC of the particles `index` (in this order) onto the local patch, whose cell (0,0,0) is
    `meshmin`: `workspace[...] += Mass·(1−dx)(1−dy)(1−dz)` etc., double products, float sums."""
    for q in range(index.shape[0]):
        i = index[q]
        x = slab[i, 0] - meshmin[0]
        y = slab[i, 1] - meshmin[1]
        z = slab[i, 2] - meshmin[2]
        dx = frac[i, 0]
        dy = frac[i, 1]
        dz = frac[i, 2]
        m = np.float64(mass[i])
        patch[x, y, z] += m * (1.0 - dx) * (1.0 - dy) * (1.0 - dz)
        patch[x, y + 1, z] += m * (1.0 - dx) * dy * (1.0 - dz)
        patch[x, y, z + 1] += m * (1.0 - dx) * (1.0 - dy) * dz
        patch[x, y + 1, z + 1] += m * (1.0 - dx) * dy * dz
        patch[x + 1, y, z] += m * (dx) * (1.0 - dy) * (1.0 - dz)
        patch[x + 1, y + 1, z] += m * (dx) * dy * (1.0 - dz)
        patch[x + 1, y, z + 1] += m * (dx) * (1.0 - dy) * dz
        patch[x + 1, y + 1, z + 1] += m * (dx) * dy * dz


@numba.njit(cache=True)
def add_patch(rho, part, recvmin, recvmax, partner_min, dims, first_slab, nslabs, n, wrap):
    """Add a rank's density patch rows `recvmin..recvmax` (global x; `part` holds those rows,
    each dims[1]×dims[2]) onto this rank's slabs, in GADGET-2's loop order (float sums); with
    `wrap` the indices are taken periodically."""
    for sx in range(recvmin, recvmax + 1):
        xg = sx % n if wrap else sx
        xx = xg - first_slab
        if xx < 0 or xx >= nslabs:
            continue
        for sy in range(dims[1]):
            yy = partner_min[1] + sy
            if wrap and yy >= n:
                yy -= n
            for sz in range(dims[2]):
                zz = partner_min[2] + sz
                if wrap and zz >= n:
                    zz -= n
                rho[xx, yy, zz] += part[sx - recvmin, sy, sz]


@numba.njit(cache=True, parallel=True)
def four_point_forces(pot, fac, out):
    """The three force components on the patch cells from the potential patch `pot` (two
    border cells on each side): `fac·((4/3)(φ_{i−1} − φ_{i+1}) − (1/6)(φ_{i−2} − φ_{i+2}))`
    with FLOAT differences, as GADGET's expression on its fftw_real arrays."""
    nx, ny, nz = out.shape[1], out.shape[2], out.shape[3]
    for x in numba.prange(nx):
        for y in range(ny):
            for z in range(nz):
                a, b, c = x + 2, y + 2, z + 2
                out[0, x, y, z] = fac * ((4.0 / 3) * (pot[a - 1, b, c] - pot[a + 1, b, c])
                                         - (1.0 / 6) * (pot[a - 2, b, c] - pot[a + 2, b, c]))
                out[1, x, y, z] = fac * ((4.0 / 3) * (pot[a, b - 1, c] - pot[a, b + 1, c])
                                         - (1.0 / 6) * (pot[a, b - 2, c] - pot[a, b + 2, c]))
                out[2, x, y, z] = fac * ((4.0 / 3) * (pot[a, b, c - 1] - pot[a, b, c + 1])
                                         - (1.0 / 6) * (pot[a, b, c - 2] - pot[a, b, c + 2]))


@numba.njit(cache=True, inline="always")
def _interpolate(g, x, y, z, dx, dy, dz):
    """`acc_dim = forcegrid[...]·(1−dx)(1−dy)(1−dz); acc_dim += ...`: the eight terms in
    GADGET's order, in double."""
    v = g[x, y, z] * (1.0 - dx) * (1.0 - dy) * (1.0 - dz)
    v += g[x, y + 1, z] * (1.0 - dx) * dy * (1.0 - dz)
    v += g[x, y, z + 1] * (1.0 - dx) * (1.0 - dy) * dz
    v += g[x, y + 1, z + 1] * (1.0 - dx) * dy * dz
    v += g[x + 1, y, z] * (dx) * (1.0 - dy) * (1.0 - dz)
    v += g[x + 1, y + 1, z] * (dx) * dy * (1.0 - dz)
    v += g[x + 1, y, z + 1] * (dx) * (1.0 - dy) * dz
    v += g[x + 1, y + 1, z + 1] * (dx) * dy * dz
    return v


@numba.njit(cache=True, parallel=True)
def readout_forces(slab, frac, index, meshmin, force, out, add):
    """`GravPM[dim] = acc_dim` (or `+=` with `add`, the non-periodic meshes) for the particles
    `index`, FLOAT stores."""
    for q in numba.prange(index.shape[0]):
        i = index[q]
        x = slab[i, 0] - meshmin[0]
        y = slab[i, 1] - meshmin[1]
        z = slab[i, 2] - meshmin[2]
        for dim in range(3):
            v = _interpolate(force[dim], x, y, z, frac[i, 0], frac[i, 1], frac[i, 2])
            if add:
                out[i, dim] = out[i, dim] + v
            else:
                out[i, dim] = v


@numba.njit(cache=True, parallel=True)
def readout_potential_terms(slab, frac, index, meshmin, phi, potential):
    """pmpotential_periodic: `P[i].Potential += forcegrid[...]·w` eight times (a FLOAT sum after
    each term)."""
    for q in numba.prange(index.shape[0]):
        i = index[q]
        x = slab[i, 0] - meshmin[0]
        y = slab[i, 1] - meshmin[1]
        z = slab[i, 2] - meshmin[2]
        dx, dy, dz = frac[i, 0], frac[i, 1], frac[i, 2]
        # each term is added to the FLOAT Potential (a store, so the sum is rounded each time)
        potential[i] = potential[i] + phi[x, y, z] * (1.0 - dx) * (1.0 - dy) * (1.0 - dz)
        potential[i] = potential[i] + phi[x, y + 1, z] * (1.0 - dx) * dy * (1.0 - dz)
        potential[i] = potential[i] + phi[x, y, z + 1] * (1.0 - dx) * (1.0 - dy) * dz
        potential[i] = potential[i] + phi[x, y + 1, z + 1] * (1.0 - dx) * dy * dz
        potential[i] = potential[i] + phi[x + 1, y, z] * (dx) * (1.0 - dy) * (1.0 - dz)
        potential[i] = potential[i] + phi[x + 1, y + 1, z] * (dx) * dy * (1.0 - dz)
        potential[i] = potential[i] + phi[x + 1, y, z + 1] * (dx) * (1.0 - dy) * dz
        potential[i] = potential[i] + phi[x + 1, y + 1, z + 1] * (dx) * dy * dz


@numba.njit(cache=True, parallel=True)
def readout_potential_sum(slab, frac, index, meshmin, phi, potential):
    """pmpotential_nonperiodic: the eight terms summed in double, then `Potential += pot`."""
    for q in numba.prange(index.shape[0]):
        i = index[q]
        x = slab[i, 0] - meshmin[0]
        y = slab[i, 1] - meshmin[1]
        z = slab[i, 2] - meshmin[2]
        potential[i] = potential[i] + _interpolate(phi, x, y, z, frac[i, 0], frac[i, 1], frac[i, 2])


# --------------------------------------------------------------------------------------------
# patches <-> slabs
# --------------------------------------------------------------------------------------------

def _owned_range(xs, owner_of, task):
    """(min, max) of the x values in `xs` whose slab belongs to `task` (max < min if none)."""
    mine = [x for x in xs if owner_of(x) == task]
    if not mine:
        return 0, -1
    return min(mine), max(mine)


def scatter_density(comm, dec, patch, meshmin, lists, wrap, dtype, buffers=None):
    """GADGET-2's transfer of the CIC patches onto the slabs (`rhogrid`), level by level: every
    rank sends the rows of its patch that hit slabs of `recvTask` and adds what `recvTask`
    sends, in hypercube order.  `lists[r]` = (meshmin, meshmax) of rank r.  The slabs are
    a MeshBuffers' "slab" array if `buffers` is given."""
    n = dec.n
    rho = take(buffers, "slab", (dec.nslab_x, n, n), dtype, zero=True)
    owner = (lambda x: dec.slab_to_task[x % n]) if wrap else (lambda x: dec.slab_to_task[x])
    dims_of = {r: np.asarray(lists[r][1]) - np.asarray(lists[r][0]) + 2 for r in range(comm.size)}
    for level, partner in hypercube_levels(comm.rank, comm.size):
        pmin, pmax = lists[partner]
        sendmin, sendmax = _owned_range(range(meshmin[0], meshmin[0] + patch.shape[0]), owner, partner)
        recvmin, recvmax = _owned_range(range(pmin[0], pmax[0] + 2), owner, comm.rank)
        if recvmax - recvmin < 0 and sendmax - sendmin < 0:
            continue
        rows = patch[sendmin - meshmin[0]:sendmax - meshmin[0] + 1] if sendmax >= sendmin else patch[:0]
        if level == 0:
            got = np.ascontiguousarray(rows)
        else:
            got = comm.sendrecv_array(rows, partner, buffers)
        if recvmax < recvmin:
            continue
        dims = dims_of[partner]
        part = got.reshape(recvmax - recvmin + 1, int(dims[1]), int(dims[2]))
        add_patch(rho, part, recvmin, recvmax, np.asarray(pmin, np.int64), dims.astype(np.int64),
                  dec.slabstart_x, dec.nslab_x, n, wrap)
    return rho


@numba.njit(cache=True, parallel=True)
def copy_window(phi, rows, ys, zs, out, out_rows):
    """out[out_rows[k], j, l] = phi[rows[k], ys[j], zs[l]]."""
    for k in numba.prange(rows.shape[0]):
        for j in range(ys.shape[0]):
            for l in range(zs.shape[0]):
                out[out_rows[k], j, l] = phi[rows[k], ys[j], zs[l]]


def gather_potential(comm, dec, phi, meshmin, meshmax, lists, wrap, buffers=None):
    """The potential on this rank's patch with two border cells on each side (x from
    meshmin−2 to meshmax+3, likewise y and z), fetched from the owners of the slabs (periodic
    indices with `wrap`).  Pure copies, so any order gives GADGET-2's values.  The patch is a
    MeshBuffers' "patch" array if `buffers` is given (the CIC patch is no longer needed)."""
    n = dec.n

    def window(lo, hi):
        idx = np.arange(lo - 2, hi + 4)
        return idx % n if wrap else idx

    def owner(x):
        return dec.slab_to_task[x]

    xs = window(meshmin[0], meshmax[0])
    out = take(buffers, "patch", (xs.size, meshmax[1] - meshmin[1] + 6, meshmax[2] - meshmin[2] + 6), phi.dtype)
    for _level, partner in hypercube_levels(comm.rank, comm.size):
        pmin, pmax = lists[partner]
        pxs = window(pmin[0], pmax[0])
        send_rows = np.asarray([x for x in pxs if owner(x) == comm.rank], np.int64) - dec.slabstart_x
        mine = np.asarray([k for k, x in enumerate(xs) if owner(x) == partner], np.int64)
        if partner == comm.rank:
            copy_window(phi, send_rows, window(meshmin[1], meshmax[1]), window(meshmin[2], meshmax[2]), out, mine)
            continue
        ys, zs = window(pmin[1], pmax[1]), window(pmin[2], pmax[2])
        block = take(buffers, "send", (send_rows.size, ys.size, zs.size), phi.dtype)
        copy_window(phi, send_rows, ys, zs, block, np.arange(send_rows.size))
        got = comm.sendrecv_array(block, partner, buffers).reshape(mine.size, out.shape[1], out.shape[2])
        if mine.size:
            out[mine] = got
    return out
