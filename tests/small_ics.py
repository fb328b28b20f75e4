"""Small collisionless IC files written with the project's own writer (for bad-input tests)."""

import numpy as np

from pygadget2 import snapformat as sf


def small_snapshot(n=32, ptype=1, mass=0.01, seed=1, mass_block=None):
    """A Snapshot of `n` particles of type `ptype` (random positions, IDs 1..n); `mass` goes to
    the mass table unless `mass_block` (per-particle masses) is given."""
    rng = np.random.default_rng(seed)
    npart = [0] * sf.NTYPES
    npart[ptype] = n
    header = np.zeros((), sf.HEADER_DTYPE)
    header["npart"] = header["npartTotal"] = npart
    header["num_files"] = 1
    table = [0.0] * sf.NTYPES
    if mass_block is None:
        table[ptype] = mass
    header["mass"] = table
    data = {"POS": {ptype: rng.normal(size=(n, 3)).astype("<f4")},
            "VEL": {ptype: rng.normal(size=(n, 3)).astype("<f4")},
            "ID": {ptype: np.arange(1, n + 1, dtype="<u4")}}
    if mass_block is not None:
        data["MASS"] = {ptype: np.asarray(mass_block, "<f4")}
    raw = header.tobytes()
    return sf.Snapshot(header=header, header_raw=raw, data=data, file_npart=[list(npart)], file_headers=[raw])


def write_small_ic(path, fmt=1, nfiles=None, **kwargs):
    """Write :func:`small_snapshot` to `path` (GADGET-2 names); returns the names written."""
    return sf.write_snapshot(small_snapshot(**kwargs), path, fmt=fmt, nfiles=nfiles)


def record(payload: bytes, order="<") -> bytes:
    """One Fortran record: size marker, payload, size marker."""
    marker = np.array([len(payload)], order + "i4").tobytes()
    return marker + payload + marker
