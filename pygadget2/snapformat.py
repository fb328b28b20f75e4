"""GADGET-2 snapshot / IC files described as data, with one generic reader and writer
(GADGET-2 files: `io.c`, `read_ic.c`, `allvars.h` struct io_header; spec: formats.md §1–§6, §9).

Everything that defines the file format is a table here: the 256-byte header layout
(:data:`HEADER_DTYPE`), its HDF5 attribute names and types (:data:`HDF5_HEADER_ATTRS`), and the
block table (:data:`BLOCKS`: label, HDF5 dataset name, components, element kind, which particle
types, presence rule).  On top of it:

* :func:`scan_file` – parse one file's structure (header, block offsets, markers checked) without
  reading the particle data; :func:`read_block` then reads any slice of a block;
* :func:`read_snapshot` – all files of a (multi-file) snapshot into a :class:`Snapshot`
  (header fields, raw header bytes, blocks by name and particle type, format / byte order / ID
  width / float width detected);
* :func:`write_snapshot` – a :class:`Snapshot` to format 1, 2 or 3, one file or several,
  either byte order, each file written under a hidden temporary name and renamed when complete
  (:mod:`pygadget2.atomicwrite`; an OS error is a `WriteError` naming the file and the reason).

Extensions over GADGET-2 (which reads native byte order only, fixed float/ID widths): the byte
order is detected from the first record marker, 8-byte IDs and 8-byte float blocks are detected
from the block sizes.  Bad input raises :class:`SnapshotFormatError` naming the file, the block
and the byte offset, and carrying GADGET-2's own message and endrun code where it has one.
"""

import os
import re
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .atomicwrite import AtomicFile

NTYPES = 6
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"

# --- the header (formats.md §1) ----------------------------------------------------------
HEADER_FIELDS = [
    ("npart", "i4", 6),
    ("mass", "f8", 6),
    ("time", "f8", 1),
    ("redshift", "f8", 1),
    ("flag_sfr", "i4", 1),
    ("flag_feedback", "i4", 1),
    ("npartTotal", "u4", 6),
    ("flag_cooling", "i4", 1),
    ("num_files", "i4", 1),
    ("BoxSize", "f8", 1),
    ("Omega0", "f8", 1),
    ("OmegaLambda", "f8", 1),
    ("HubbleParam", "f8", 1),
    ("flag_stellarage", "i4", 1),
    ("flag_metals", "i4", 1),
    ("npartTotalHighWord", "u4", 6),
    ("flag_entropy_instead_u", "i4", 1),
    ("fill", "V60", 1),
]
HEADER_SIZE = 256
CARRY_OFFSET = 192  # bytes 192..255: flag_entropy_instead_u + fill, carried over by GADGET-2


def header_dtype(byteorder: str = "<") -> np.dtype:
    """The `struct io_header` as a numpy record type in the given byte order."""
    fields = []
    for name, code, count in HEADER_FIELDS:
        dt = code if code.startswith("V") else byteorder + code
        fields.append((name, dt, (count,)) if count > 1 else (name, dt))
    dtype = np.dtype(fields)
    assert dtype.itemsize == HEADER_SIZE
    return dtype


HEADER_DTYPE = header_dtype("<")

# HDF5 attributes of /Header, in GADGET-2's creation order (formats.md §9):
# (attribute, header field, numpy dtype, shape)
HDF5_HEADER_ATTRS = [
    ("NumPart_ThisFile", "npart", "<i4", (6,)),
    ("NumPart_Total", "npartTotal", "<u4", (6,)),
    ("NumPart_Total_HighWord", "npartTotalHighWord", "<u4", (6,)),
    ("MassTable", "mass", "<f8", (6,)),
    ("Time", "time", "<f8", ()),
    ("Redshift", "redshift", "<f8", ()),
    ("BoxSize", "BoxSize", "<f8", ()),
    ("NumFilesPerSnapshot", "num_files", "<i4", ()),
    ("Omega0", "Omega0", "<f8", ()),
    ("OmegaLambda", "OmegaLambda", "<f8", ()),
    ("HubbleParam", "HubbleParam", "<f8", ()),
    ("Flag_Sfr", "flag_sfr", "<i4", ()),
    ("Flag_Cooling", "flag_cooling", "<i4", ()),
    ("Flag_StellarAge", "flag_stellarage", "<i4", ()),
    ("Flag_Metals", "flag_metals", "<i4", ()),
    ("Flag_Feedback", "flag_feedback", "<i4", ()),
    ("Flag_Entropy_ICs", "flag_entropy_instead_u", "<u4", (6,)),  # + first 20 fill bytes
]


# --- the blocks (formats.md §4, §5) -------------------------------------------------------
@dataclass(frozen=True)
class BlockSpec:
    """One entry of GADGET-2's `enum iofields`.

    `types`: "all" (every type with particles), "gas" (type 0 only) or "mass" (types whose
    header mass is 0).  `flag`: the compile-time option that makes GADGET-2 write the block
    (None: always written when it has particles).  `required`: needed to define a particle set.
    """

    name: str
    label: bytes
    hdf5: str
    ncomp: int
    kind: str  # "float" or "id"
    types: str
    flag: Optional[str] = None
    required: bool = False

    def type_mask(self, npart, mass) -> list:
        """Which of the 6 types this block holds in a file with counts `npart`, mass table `mass`."""
        if self.types == "gas":
            return [t == 0 and npart[0] > 0 for t in range(NTYPES)]
        if self.types == "mass":
            return [npart[t] > 0 and mass[t] == 0 for t in range(NTYPES)]
        return [npart[t] > 0 for t in range(NTYPES)]

    def count(self, npart, mass) -> int:
        mask = self.type_mask(npart, mass)
        return int(sum(int(npart[t]) for t in range(NTYPES) if mask[t]))


BLOCKS = [
    BlockSpec("POS", b"POS ", "Coordinates", 3, "float", "all", required=True),
    BlockSpec("VEL", b"VEL ", "Velocities", 3, "float", "all", required=True),
    BlockSpec("ID", b"ID  ", "ParticleIDs", 1, "id", "all", required=True),
    BlockSpec("MASS", b"MASS", "Masses", 1, "float", "mass", required=True),
    BlockSpec("U", b"U   ", "InternalEnergy", 1, "float", "gas", required=True),
    BlockSpec("RHO", b"RHO ", "Density", 1, "float", "gas"),
    BlockSpec("HSML", b"HSML", "SmoothingLength", 1, "float", "gas"),
    BlockSpec("POT", b"POT ", "Potential", 1, "float", "all", flag="OUTPUTPOTENTIAL"),
    BlockSpec("ACCE", b"ACCE", "Acceleration", 3, "float", "all", flag="OUTPUTACCELERATION"),
    BlockSpec("ENDT", b"ENDT", "RateOfChangeOfEntropy", 1, "float", "gas", flag="OUTPUTCHANGEOFENTROPY"),
    BlockSpec("TSTP", b"TSTP", "TimeStep", 1, "float", "all", flag="OUTPUTTIMESTEP"),
]
BLOCK_BY_NAME = {b.name: b for b in BLOCKS}
BLOCK_BY_LABEL = {b.label: b for b in BLOCKS}
BLOCK_BY_HDF5 = {b.hdf5: b for b in BLOCKS}
BLOCK_INDEX = {b.name: i for i, b in enumerate(BLOCKS)}


# --- errors ------------------------------------------------------------------------------
class SnapshotFormatError(ValueError):
    """A file that is not a valid GADGET snapshot/IC file.

    `path`, `block` (name or None for the header), `offset` (byte offset or None) locate the
    problem; `gadget_message` / `gadget_code` are what GADGET-2 prints and its endrun code for
    the same input (None where GADGET-2 has no message of its own).
    """

    def __init__(self, path, detail, block=None, offset=None, gadget_message=None, gadget_code=None):
        self.path = str(path)
        self.detail = detail
        self.block = block
        self.offset = offset
        self.gadget_message = gadget_message
        self.gadget_code = gadget_code
        where = "file '%s'" % self.path
        if block is not None:
            where += ", block %s" % block
        if offset is not None:
            where += ", byte offset %d" % offset
        super().__init__("%s: %s" % (where, detail))


def _fread_error(path, block, offset, detail):
    return SnapshotFormatError(
        path, detail, block, offset,
        gadget_message="I/O error (fread) on task=0 has occured: Success\n", gadget_code=778,
    )


# --- one file's structure ----------------------------------------------------------------
@dataclass
class BlockInfo:
    """Where one block of one file lives and what it holds.

    `kind`: "block" (one of :data:`BLOCKS`), "unknown" (a well-formed record that is none of
    them: a format-2 block with another label, or a format-1 record after the standard ones
    that fits no block) or "trailing" (bytes after the last record that are not a record;
    `offset` is where they start, `nbytes` how many, `note` why they are not a record).
    GADGET-2 ignores both kinds after the blocks it reads.
    """

    name: str  # block name (POS, ...), the label of an unknown format-2 block, "?" or "TRAILING"
    label: bytes
    offset: int  # byte offset of the payload (binary) ; -1 for HDF5
    nbytes: int
    dtype: np.dtype  # element dtype in the file (incl. byte order)
    ncomp: int
    counts: list  # particles of each type in this block (0 for types not in it)
    kind: str = "block"
    nextblock: int = 0  # format 2: the size stored in the label record
    note: str = ""

    @property
    def known(self):
        return self.kind == "block"

    def describe(self, path) -> str:
        """One sentence naming an unknown block or trailing bytes (file, byte offset, size)."""
        if self.kind == "trailing":
            return ("file '%s': %d bytes at byte offset %d after the last block are not a block (%s)"
                    % (path, self.nbytes, self.offset, self.note))
        what = "unknown block" + (" '%s'" % _label_text(self.label) if self.label else "")
        return "file '%s': %s at byte offset %d (%d bytes)" % (path, what, self.offset, self.nbytes)


@dataclass
class FileLayout:
    """The structure of one snapshot file (formats 1/2: offsets; format 3: dataset names)."""

    path: str
    format: int
    byteorder: str  # "<" or ">" ("<" for HDF5)
    header: np.void  # header record (fields of HEADER_FIELDS, in `byteorder`)
    header_raw: bytes  # the 256 header bytes as in the file (synthesised for HDF5)
    blocks: list  # of BlockInfo, in file order
    size: int = 0
    head_label: bytes = b"HEAD"
    head_nextblock: int = HEADER_SIZE + 8

    @property
    def npart(self):
        return [int(x) for x in self.header["npart"]]

    def block(self, name) -> Optional[BlockInfo]:
        for info in self.blocks:
            if info.name == name and info.known:
                return info
        return None

    def extras(self) -> list:
        """The unknown blocks and trailing bytes of the file (BlockInfo, in file order)."""
        return [info for info in self.blocks if not info.known]


def _read_int(fh, byteorder):
    data = fh.read(4)
    if len(data) < 4:
        return None
    return int(np.frombuffer(data, byteorder + "i4")[0])


def detect_format(path) -> tuple:
    """(format, byteorder) of a file from its first bytes; SnapshotFormatError if not GADGET."""
    with open(path, "rb") as fh:
        head = fh.read(8)
    if head.startswith(HDF5_SIGNATURE):
        return 3, "<"
    if len(head) < 4:
        raise SnapshotFormatError(
            path, "file too short (%d bytes) to be a GADGET snapshot" % len(head), None, 0,
            gadget_message="incorrect header format\n", gadget_code=890,
        )
    for order in ("<", ">"):
        marker = int(np.frombuffer(head[:4], order + "i4")[0])
        if marker == HEADER_SIZE:
            return 1, order
        if marker == 8:
            return 2, order
    raise SnapshotFormatError(
        path,
        "not a GADGET snapshot: the first record marker is %d (little endian) / %d (big endian), "
        "expected 256 (format 1) or 8 (format 2), and it is not an HDF5 file"
        % (int(np.frombuffer(head[:4], "<i4")[0]), int(np.frombuffer(head[:4], ">i4")[0])),
        None, 0, gadget_message="incorrect header format\n", gadget_code=890,
    )


def parse_header(raw: bytes, byteorder: str = "<") -> np.void:
    return np.frombuffer(raw, header_dtype(byteorder), count=1)[0]


def _float_width(path, spec, marker, n, offset):
    """Element byte width (4 or 8) of a float block from its marker and particle count."""
    for width in (4, 8):
        if marker == n * spec.ncomp * width:
            return width
    return None


def scan_file(path, block_names=None) -> FileLayout:
    """Parse the structure of one file (header, blocks, markers) without reading particle data.

    Format 1 has no labels: after the required blocks (POS VEL ID [MASS] [U]) the remaining
    records are assigned, in GADGET-2's block order, to the first block whose size fits
    (RHO, HSML, POT, ACCE, ENDT, TSTP); `block_names` (a list of names in file order) overrides
    that guess for ambiguous files.
    """
    path = str(path)
    fmt, order = detect_format(path)
    if fmt == 3:
        return _scan_hdf5(path)
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        head_label, head_nextblock = b"HEAD", HEADER_SIZE + 8
        if fmt == 2:
            head_label, head_nextblock, _ = _read_label_record(fh, path, order, size, "HEAD")
        start = fh.tell()
        m1 = _read_int(fh, order)
        raw = fh.read(HEADER_SIZE)
        m2 = _read_int(fh, order)
        if m1 is None or len(raw) < HEADER_SIZE or m2 is None:
            raise _fread_error(path, "HEAD", start, "file ends inside the header record "
                               "(%d bytes, at least %d needed)" % (size, start + HEADER_SIZE + 8))
        if m1 != HEADER_SIZE or m2 != HEADER_SIZE:
            raise SnapshotFormatError(
                path, "header record markers are %s / %s, expected 256 / 256" % (m1, m2),
                "HEAD", start, gadget_message="incorrect header format\n", gadget_code=890,
            )
        header = parse_header(raw, order)
        layout = FileLayout(path, fmt, order, header, raw, [], size, head_label, head_nextblock)
        _scan_blocks(fh, layout, block_names)
    return layout


def _read_label_record(fh, path, order, size, expected):
    offset = fh.tell()
    data = fh.read(16)
    if len(data) < 16:
        raise _fread_error(path, expected, offset, "file ends inside the format-2 label record "
                           "(%d bytes left, 16 needed)" % len(data))
    m1 = int(np.frombuffer(data[:4], order + "i4")[0])
    m2 = int(np.frombuffer(data[12:], order + "i4")[0])
    if m1 != 8 or m2 != 8:
        raise SnapshotFormatError(
            path, "format-2 label record markers are %d / %d, expected 8 / 8" % (m1, m2),
            expected, offset,
        )
    nextblock = int(np.frombuffer(data[8:12], order + "i4")[0])
    return data[4:8], nextblock, offset


def _label_text(label: bytes) -> str:
    return label.decode("latin-1")


def _scan_blocks(fh, layout: FileLayout, block_names):
    """Append the blocks of the file to `layout.blocks`.

    A problem before all required blocks are found is an error; after them it is not (GADGET-2
    stops reading there): the rest of the file is recorded as one "trailing" entry.
    """
    npart = layout.npart
    mass = [float(x) for x in layout.header["mass"]]
    scan = _BlockScan(
        expected=[b for b in BLOCKS if b.required and b.count(npart, mass) > 0],
        optional=[b for b in BLOCKS if not b.required and b.count(npart, mass) > 0],
        forced=list(block_names) if block_names is not None else None,
    )
    while fh.tell() < layout.size:
        start = fh.tell()
        try:
            layout.blocks.append(_scan_record(fh, layout, scan))
        except SnapshotFormatError as err:
            if scan.expected:
                raise
            layout.blocks.append(BlockInfo("TRAILING", b"", start, layout.size - start, np.dtype("V1"), 1,
                                           [0] * NTYPES, kind="trailing", note=err.detail))
            break
        scan.blocknr += 1
    if scan.expected:
        missing = scan.expected[0]
        raise SnapshotFormatError(
            layout.path, "required block %s is missing (the header announces %d particles for it)"
            % (missing.name, missing.count(npart, mass)), missing.name, layout.size,
            gadget_message="I/O error (fread) on task=0 has occured: Success\n", gadget_code=778,
        )


@dataclass
class _BlockScan:
    """What `_scan_blocks` still expects: required blocks, optional ones, forced names."""

    expected: list
    optional: list
    forced: Optional[list]
    blocknr: int = 0


def _scan_record(fh, layout: FileLayout, scan: _BlockScan) -> BlockInfo:
    """The next record of the file (its label record first in format 2); the file position
    ends after it.  SnapshotFormatError if it is not a well-formed record."""
    path, order, size = layout.path, layout.byteorder, layout.size
    label, nextblock, label_offset = None, 0, fh.tell()
    if layout.format == 2:
        label, nextblock, label_offset = _read_label_record(fh, path, order, size, "?")
    offset = fh.tell()
    where = _label_text(label) if label else "#%d" % scan.blocknr
    m1 = _read_int(fh, order)
    if m1 is None:
        raise _fread_error(path, where, offset, "file ends inside a block-size marker")
    if m1 < 0:
        raise _fread_error(path, where, offset, "negative block size %d in the leading marker" % m1)
    spec = _identify(layout, label, m1, scan.expected, scan.optional, scan.forced, scan.blocknr,
                     label_offset, offset)
    name = spec.name if spec else (_label_text(label) if label else "?")
    payload = offset + 4
    if payload + m1 + 4 > size:
        raise _fread_error(path, spec.name if spec else where, payload, "block of %d bytes (marker) runs "
                           "past the end of the file (%d bytes)%s"
                           % (m1, size, ": the file is truncated" if scan.expected else ""))
    if spec is None:
        dtype, ncomp, counts = np.dtype("V1"), 1, [0] * NTYPES
    else:
        dtype, ncomp, counts = _block_dtype(layout, spec, m1, offset)
        if spec in scan.expected:
            scan.expected.remove(spec)
        if spec in scan.optional:
            scan.optional = scan.optional[scan.optional.index(spec) + 1:]
    fh.seek(payload + m1)
    m2 = _read_int(fh, order)
    if m2 != m1:
        raise SnapshotFormatError(
            path, "block markers disagree: leading %d, trailing %d (at byte %d)" % (m1, m2, payload + m1),
            name, offset,
            gadget_message="incorrect block-sizes detected!\nTask=0   blocknr=%d  blksize1=%d  blksize2=%d\n"
            % (BLOCK_INDEX.get(name, scan.blocknr), m1, m2),
            gadget_code=1889,
        )
    return BlockInfo(name, label or (spec.label if spec else b""), payload, m1, dtype, ncomp, counts,
                     kind="block" if spec else "unknown", nextblock=nextblock)


def _identify(layout, label, marker, expected, optional, forced, blocknr, label_offset, offset):
    """The BlockSpec of the next record (None for an unknown extra block)."""
    path = layout.path
    npart = layout.npart
    mass = [float(x) for x in layout.header["mass"]]
    if forced is not None and blocknr < len(forced):
        return BLOCK_BY_NAME.get(forced[blocknr])
    if label is not None:
        spec = BLOCK_BY_LABEL.get(label)
        if expected and spec is not expected[0]:
            want = expected[0].label
            raise SnapshotFormatError(
                path, "format-2 label '%s' where block '%s' was expected"
                % (_label_text(label), _label_text(want)), expected[0].name, label_offset,
                gadget_message="incorrect block-structure!\nexpected '%s' but found '%s'\n"
                % (_label_text(label), _label_text(want)),  # GADGET-2 swaps the two (formats.md §6.4)
                gadget_code=1890,
            )
        return spec
    if expected:
        spec = expected[0]
        if not _size_fits(spec, marker, npart, mass):
            raise _count_error(layout, spec, marker, offset)
        return spec
    for spec in optional:
        if _size_fits(spec, marker, npart, mass):
            return spec
    return None


def _size_fits(spec, marker, npart, mass):
    n = spec.count(npart, mass)
    widths = (4, 8) if spec.kind == "id" else (4, 8)
    return any(marker == n * spec.ncomp * w for w in widths)


def _count_error(layout, spec, marker, layout_offset):
    npart = layout.npart
    mass = [float(x) for x in layout.header["mass"]]
    n = spec.count(npart, mass)
    return SnapshotFormatError(
        layout.path,
        "block size %d bytes does not match the header's particle count %d for this block "
        "(expected %d or %d bytes)" % (marker, n, n * spec.ncomp * 4, n * spec.ncomp * 8),
        spec.name, layout_offset,
        gadget_message="incorrect block-sizes detected!\n", gadget_code=1889,
    )


def _block_dtype(layout, spec, marker, offset):
    npart = layout.npart
    mass = [float(x) for x in layout.header["mass"]]
    mask = spec.type_mask(npart, mass)
    counts = [int(npart[t]) if mask[t] else 0 for t in range(NTYPES)]
    n = sum(counts)
    width = _float_width(layout.path, spec, marker, n, offset)
    if width is None:
        raise _count_error(layout, spec, marker, offset)
    if spec.kind == "id":
        code = "u%d" % width
    else:
        code = "f%d" % width
    return np.dtype(layout.byteorder + code), spec.ncomp, counts


@contextmanager
def open_hdf5(path):
    """`h5py.File(path, "r")`; a file HDF5 cannot open or read (truncated, damaged) raises
    SnapshotFormatError naming it, with HDF5's own reason."""
    import h5py

    try:
        h5 = h5py.File(path, "r")
    except OSError as err:
        raise SnapshotFormatError(path, "HDF5 cannot open the file: %s" % err, None, None) from None
    with h5:
        try:
            yield h5
        except SnapshotFormatError:
            raise
        except (OSError, KeyError, ValueError, TypeError) as err:
            raise SnapshotFormatError(path, "damaged HDF5 file: %s" % err, None, None) from None


def _scan_hdf5(path) -> FileLayout:
    with open_hdf5(path) as h5:
        if "Header" not in h5:
            raise SnapshotFormatError(path, "HDF5 file without the group /Header", "HEAD", None)
        attrs = h5["Header"].attrs
        header = np.zeros((), HEADER_DTYPE)
        fill = bytearray(60)
        for attr, fieldname, _dtype, _shape in HDF5_HEADER_ATTRS:
            if attr not in attrs:
                if attr in ("NumPart_ThisFile", "MassTable"):
                    raise SnapshotFormatError(path, "/Header has no attribute %s" % attr, "HEAD", None)
                continue
            value = np.asarray(attrs[attr])
            if attr == "Flag_Entropy_ICs":
                flat = value.reshape(-1).astype("<u4")
                header[fieldname] = int(flat[0]) if flat.size else 0
                fill[: 4 * (min(flat.size, 6) - 1)] = flat[1:6].tobytes() if flat.size > 1 else b""
            else:
                header[fieldname] = value
        header["fill"] = bytes(fill)
        if "NumPart_Total" not in attrs:
            header["npartTotal"] = header["npart"]
        npart = [int(x) for x in header["npart"]]
        mass = [float(x) for x in header["mass"]]
        blocks = []
        for spec in BLOCKS:
            mask = spec.type_mask(npart, mass)
            counts = [0] * NTYPES
            dtype = None
            for t in range(NTYPES):
                if not mask[t]:
                    continue
                group = "PartType%d" % t
                if group not in h5 or spec.hdf5 not in h5[group]:
                    if spec.required:
                        raise SnapshotFormatError(path, "dataset /%s/%s is missing (NumPart_ThisFile[%d] = %d)"
                                                  % (group, spec.hdf5, t, npart[t]), spec.name, None)
                    continue
                ds = h5[group][spec.hdf5]
                if ds.shape[0] != npart[t]:
                    raise SnapshotFormatError(path, "dataset /%s/%s has %d rows, NumPart_ThisFile[%d] = %d"
                                              % (group, spec.hdf5, ds.shape[0], t, npart[t]), spec.name, None)
                counts[t] = npart[t]
                dtype = ds.dtype
            if dtype is not None:
                blocks.append(BlockInfo(spec.name, spec.label, -1, 0, dtype, spec.ncomp, counts))
    raw = header.tobytes()
    return FileLayout(path, 3, "<", np.frombuffer(raw, HEADER_DTYPE, 1)[0], raw, blocks, os.path.getsize(path))


def read_block(layout: FileLayout, name: str, ptype: int, start: int = 0, count: Optional[int] = None):
    """Particles `start .. start+count` of type `ptype` of block `name` (file dtype, (n,) or (n,3))."""
    info = layout.block(name)
    if info is None or info.counts[ptype] == 0:
        return None
    n_t = info.counts[ptype]
    count = n_t - start if count is None else count
    if layout.format == 3:
        with open_hdf5(layout.path) as h5:
            return h5["PartType%d" % ptype][BLOCK_BY_NAME[name].hdf5][start:start + count]
    before = sum(info.counts[:ptype])
    elem = info.dtype.itemsize * info.ncomp
    with open(layout.path, "rb") as fh:
        fh.seek(info.offset + (before + start) * elem)
        data = np.fromfile(fh, info.dtype, count * info.ncomp)
    if data.size != count * info.ncomp:
        raise _fread_error(layout.path, name, info.offset, "short read")
    return data.reshape(-1, 3) if info.ncomp == 3 else data


# --- whole snapshots ---------------------------------------------------------------------
@dataclass
class Snapshot:
    """A snapshot (all its files) in memory.

    `header` is the first file's header record (field names of :data:`HEADER_FIELDS`);
    `header_raw` its 256 bytes; `data[name][t]` the array of block `name` for type t
    (concatenated over the files in file order; dtype as in the file, maybe big-endian);
    `file_npart` the per-file counts (so a multi-file set can be written back as it was);
    `extra` the unknown blocks and trailing bytes of every file (:class:`ExtraData`, in file
    order).
    """

    header: np.void
    header_raw: bytes
    data: dict
    format: int = 1
    byteorder: str = "<"
    paths: list = field(default_factory=list)
    file_npart: list = field(default_factory=list)
    file_headers: list = field(default_factory=list)
    extra: list = field(default_factory=list)
    block_order: list = field(default_factory=list)

    @property
    def npart(self):
        """Particles of each type over all files."""
        return [int(sum(f[t] for f in self.file_npart)) for t in range(NTYPES)]

    @property
    def mass_table(self):
        return [float(x) for x in self.header["mass"]]

    @property
    def id_dtype(self):
        ids = self.data.get("ID", {})
        return next(iter(ids.values())).dtype if ids else np.dtype(self.byteorder + "u4")

    @property
    def time(self):
        return float(self.header["time"])

    def blocks(self):
        """Names of the blocks present, in GADGET-2's block order."""
        return [b.name for b in BLOCKS if self.data.get(b.name)]

    def get(self, name, ptype):
        return self.data.get(name, {}).get(ptype)

    def field_all(self, name):
        """Block `name` for all particles that have it, types in order (native dtype)."""
        parts = [self.data[name][t] for t in range(NTYPES) if t in self.data.get(name, {})]
        if not parts:
            return None
        return np.concatenate(parts).astype(parts[0].dtype.newbyteorder("="), copy=False)

    def masses(self, ptype):
        """Per-particle masses of type t: the MASS block or the header mass table."""
        m = self.get("MASS", ptype)
        if m is not None:
            return m.astype(np.float64)
        return np.full(self.npart[ptype], self.mass_table[ptype])


def snapshot_files(path, fmt_hint=None):
    """The files of the snapshot named `path` (GADGET-2's find_files plus direct names).

    `path` may be a file (single or one member `base.N` / `base.N.hdf5` of a set, then the whole
    set is returned when its header says num_files > 1), or a base name for which `base.0`,
    `base.0.hdf5`, `base`, `base.hdf5` are tried in that order.
    """
    path = str(path)
    if os.path.isfile(path):
        m = re.match(r"^(.*)\.(\d+)(\.hdf5)?$", path)
        if m:
            layout_nf = _num_files(path)
            if layout_nf > 1:
                base, suffix = m.group(1), m.group(3) or ""
                return [f"{base}.{i}{suffix}" for i in range(layout_nf)]
        return [path]
    for suffix in ("", ".hdf5"):
        first = f"{path}.0{suffix}"
        if os.path.isfile(first):
            nf = max(_num_files(first), 1)
            return [f"{path}.{i}{suffix}" for i in range(nf)]
    if os.path.isfile(path + ".hdf5"):
        return [path + ".hdf5"]
    raise FileNotFoundError("no snapshot file found: neither '%s' nor '%s.0' nor their .hdf5 variants" % (path, path))


def _num_files(path):
    fmt, order = detect_format(path)
    if fmt == 3:
        with open_hdf5(path) as h5:
            if "Header" not in h5:
                raise SnapshotFormatError(path, "HDF5 file without the group /Header", "HEAD", None)
            return int(np.asarray(h5["Header"].attrs.get("NumFilesPerSnapshot", 1)))
    with open(path, "rb") as fh:
        fh.seek(16 if fmt == 2 else 0)
        fh.read(4)
        raw = fh.read(HEADER_SIZE)
    if len(raw) < HEADER_SIZE:
        raise SnapshotFormatError(path, "file ends inside the header", "HEAD", 0,
                                  gadget_message="incorrect header format\n", gadget_code=890)
    return int(parse_header(raw, order)["num_files"])


def read_snapshot(path, block_names=None) -> Snapshot:
    """Read all files of a snapshot (see :func:`snapshot_files`) into a :class:`Snapshot`."""
    paths = snapshot_files(path)
    layouts = [scan_file(p, block_names) for p in paths]
    first = layouts[0]
    data = {}
    extra = []
    for filenr, layout in enumerate(layouts):
        _check_same_kind(first, layout)
        for info in layout.blocks:
            if not info.known:
                raw = _read_raw(layout, info) if info.kind == "unknown" else None
                extra.append(ExtraData(filenr, layout.path, info, raw))
                continue
            for t in range(NTYPES):
                if info.counts[t]:
                    data.setdefault(info.name, {}).setdefault(t, []).append(read_block(layout, info.name, t))
    for name in data:
        for t in data[name]:
            parts = data[name][t]
            data[name][t] = parts[0] if len(parts) == 1 else np.concatenate(parts)
    return Snapshot(
        header=first.header, header_raw=first.header_raw, data=data, format=first.format,
        byteorder=first.byteorder, paths=paths, file_npart=[l.npart for l in layouts],
        file_headers=[l.header_raw for l in layouts], extra=extra,
        block_order=[i.name for i in first.blocks],
    )


@dataclass
class ExtraData:
    """An unknown block (`raw`: its payload) or trailing bytes (`raw` None) of file `filenr`."""

    filenr: int
    path: str
    info: BlockInfo
    raw: Optional[bytes]

    def describe(self) -> str:
        return self.info.describe(self.path)


def _check_same_kind(first, layout):
    if layout.format != first.format or layout.byteorder != first.byteorder:
        raise SnapshotFormatError(layout.path, "file of the same snapshot has format %d/%s, the first "
                                  "file '%s' has %d/%s" % (layout.format, layout.byteorder, first.path,
                                                           first.format, first.byteorder))


def _read_raw(layout, info):
    with open(layout.path, "rb") as fh:
        fh.seek(info.offset)
        return fh.read(info.nbytes)


# --- writing -----------------------------------------------------------------------------
def snapshot_names(base, nfiles, fmt):
    """GADGET-2's file names: `base` or `base.N`, plus `.hdf5` for format 3."""
    base = str(base)
    if base.endswith(".hdf5"):
        base = base[:-5]
    suffix = ".hdf5" if fmt == 3 else ""
    if nfiles > 1:
        return [f"{base}.{i}{suffix}" for i in range(nfiles)]
    return [base + suffix]


def split_counts(npart, nfiles):
    """Per-file counts for spreading `npart` over `nfiles` (type by type, the first files one more)."""
    return [[npart[t] // nfiles + (1 if f < npart[t] % nfiles else 0) for t in range(NTYPES)]
            for f in range(nfiles)]


def make_header(template_raw: bytes, npart_file, npart_total, byteorder="<", num_files=1, **fields):
    """A 256-byte header: `template_raw` (any byte order: little endian assumed) with the counts
    and the given fields replaced, in `byteorder`."""
    header = np.frombuffer(bytes(template_raw), HEADER_DTYPE, 1)[0].copy()
    header["npart"] = npart_file
    total = np.asarray(npart_total, dtype=np.int64)
    header["npartTotal"] = (total & 0xFFFFFFFF).astype(np.uint32)
    header["npartTotalHighWord"] = (total >> 32).astype(np.uint32)
    header["num_files"] = num_files
    for key, value in fields.items():
        header[key] = value
    return np.array(header, dtype=HEADER_DTYPE).astype(header_dtype(byteorder)).tobytes()


def write_snapshot(snap: Snapshot, path, fmt=None, nfiles=None, byteorder=None, file_npart=None, warn=None):
    """Write `snap` as format `fmt` (default: its own) into `nfiles` files named like GADGET-2
    (`path`, `path.N`, `.hdf5` appended for format 3); returns the list of names written.

    Headers keep every field of `snap.header` (including bytes 192–255) except the counts and
    num_files.  Byte order: `byteorder` ("<", ">"), default the snapshot's (HDF5: native).
    Files are written under temporary names and renamed when complete.  Unknown blocks are
    written back (after the known ones) only in the snapshot's own format with the same files
    and counts; they and trailing bytes are otherwise left out, each announced by `warn(text)`.
    """
    fmt = snap.format if fmt is None else int(fmt)
    if fmt not in (1, 2, 3):
        raise ValueError("unsupported snapshot format %r (1, 2 or 3)" % fmt)
    if file_npart is None:
        if nfiles is None or nfiles == len(snap.file_npart):
            file_npart = snap.file_npart
        else:
            file_npart = split_counts(snap.npart, nfiles)
    nfiles = len(file_npart)
    order = snap.byteorder if byteorder is None else byteorder
    names = snapshot_names(path, nfiles, fmt)
    same_layout = [list(c) for c in file_npart] == [list(c) for c in snap.file_npart]
    kept = _extras_kept(snap, fmt, same_layout, warn)
    starts = [0] * NTYPES
    for f, name in enumerate(names):
        counts = file_npart[f]
        raw = snap.file_headers[f] if same_layout and f < len(snap.file_headers) else snap.header_raw
        template = np.frombuffer(raw, header_dtype(snap.byteorder), 1).astype(HEADER_DTYPE)[0]
        if same_layout:  # the file's own header, byte for byte (totals as they were)
            header_le = template.tobytes()
        else:
            header_le = make_header(template.tobytes(), counts, snap.npart, "<", nfiles)
        pieces = _file_pieces(snap, counts, starts)
        extra = [(item.info.label, item.raw) for item in kept if item.filenr == f]
        with AtomicFile(name) as tmp:
            if fmt == 3:
                write_hdf5_file(tmp, header_le, pieces)
            else:
                write_binary_file(tmp, fmt, order, header_le, pieces, extra)
        starts = [starts[t] + counts[t] for t in range(NTYPES)]
    return names


def _extras_kept(snap, fmt, same_layout, warn):
    """The unknown blocks of `snap` that the output keeps; `warn` about the others."""
    kept = []
    for item in snap.extra:
        if item.raw is None:
            reason = "trailing bytes are not data of a block"
        elif fmt != snap.format or not same_layout:
            reason = ("unknown blocks are kept only in their own format with the same files and counts: "
                      "format 3 has no place for them, format 2 needs a label, and in format 1 a reader "
                      "would take the block for whichever block its size fits")
        else:
            kept.append(item)
            continue
        if warn is not None:
            warn("%s: not written to the output (%s)" % (item.describe(), reason))
    return kept


def _file_pieces(snap, counts, starts):
    """{block name: {type: array slice}} for one file with `counts` starting at `starts`."""
    mass = snap.mass_table
    pieces = {}
    for spec in BLOCKS:
        per_type = snap.data.get(spec.name)
        if not per_type:
            continue
        mask = spec.type_mask(counts, mass)
        chosen = {}
        for t in range(NTYPES):
            if mask[t] and t in per_type:
                chosen[t] = per_type[t][starts[t]:starts[t] + counts[t]]
        if chosen:
            pieces[spec.name] = chosen
    return pieces


def _write_record(fh, order, payload_parts, nbytes):
    marker = np.array([nbytes], order + "i4").tobytes()
    fh.write(marker)
    for part in payload_parts:
        if isinstance(part, (bytes, bytearray)):
            fh.write(part)
        else:
            _write_array(fh, _fetched(part), order)
    fh.write(marker)


def _fetched(part):
    """The array of a part: the part itself, or what a deferred part (an object with
    `nbytes` and `fetch()`, e.g. another rank's values) fetches when it is written."""
    return part.fetch() if hasattr(part, "fetch") else part


def _write_array(fh, array, order):
    dtype = array.dtype
    target = dtype.newbyteorder(order) if dtype.byteorder not in ("|",) else dtype
    if dtype != target or not array.flags.c_contiguous:
        step = 1 << 20  # convert in chunks to bound the extra memory
        flat = array.reshape(len(array), -1) if array.ndim > 1 else array
        for i in range(0, len(flat), step):
            fh.write(np.ascontiguousarray(flat[i:i + step], dtype=target).tobytes())
    else:
        fh.write(array.data)  # not tofile: its short-write error has no errno ("No space left")


def _label_record(fh, order, label, nextblock):
    fh.write(np.array([8], order + "i4").tobytes())
    fh.write(label)
    fh.write(np.array([nextblock], order + "i4").tobytes())
    fh.write(np.array([8], order + "i4").tobytes())


def _arrays(value) -> list:
    """A block's values of one type: an array, or a list of arrays written one after another."""
    return list(value) if isinstance(value, (list, tuple)) else [value]


def write_binary_file(path, fmt, order, header_le: bytes, pieces, extra=None):
    """One format-1/2 file: header, the blocks of `pieces` in GADGET-2's order, then the
    `extra` (label, payload) records.  `pieces` maps a block name to {type: array or list of
    arrays}; it is asked for each block once, in order (`get`), so it may make them lazily, and
    a list may hold deferred parts (`_fetched`), fetched one at a time as they are written."""
    header = np.frombuffer(header_le, HEADER_DTYPE, 1).astype(header_dtype(order)).tobytes()
    with open(path, "wb") as fh:
        if fmt == 2:
            _label_record(fh, order, b"HEAD", HEADER_SIZE + 8)
        _write_record(fh, order, [header], HEADER_SIZE)
        for spec in BLOCKS:
            per_type = pieces.get(spec.name)
            if not per_type:
                continue
            parts = [a for t in sorted(per_type) for a in _arrays(per_type[t])]
            nbytes = sum(p.nbytes for p in parts)
            if fmt == 2:
                _label_record(fh, order, spec.label, nbytes + 8)
            _write_record(fh, order, parts, nbytes)
            per_type = parts = None  # gone before the next block is made (`pieces` may be lazy)
        for label, raw in extra or ():
            if fmt == 2:
                _label_record(fh, order, label, len(raw) + 8)
            _write_record(fh, order, [raw], len(raw))


def write_hdf5_file(path, header_le: bytes, pieces):
    """One format-3 file with GADGET-2's groups, datasets and attributes (formats.md §9)."""
    import h5py

    header = np.frombuffer(header_le, HEADER_DTYPE, 1)[0]
    with h5py.File(path, "w") as h5:
        group = h5.create_group("Header")
        groups = {}
        for t in range(NTYPES):
            if header["npart"][t] > 0:
                groups[t] = h5.create_group("PartType%d" % t)
        for attr, fieldname, dtype, shape in HDF5_HEADER_ATTRS:
            if attr == "Flag_Entropy_ICs":
                fill = bytes(header["fill"])[:20]
                flag = np.array([header[fieldname]], "<i4").view("<u4")
                value = np.concatenate([flag, np.frombuffer(fill, "<u4")]).astype(dtype)
            else:
                value = np.asarray(header[fieldname]).astype(dtype).reshape(shape)
            group.attrs.create(attr, value, dtype=np.dtype(dtype))
        for spec in BLOCKS:
            for t, value in sorted(pieces.get(spec.name, {}).items()):
                if t in groups:
                    parts = [_fetched(part) for part in _arrays(value)]
                    array = parts[0] if len(parts) == 1 else np.concatenate(parts)
                    native = array.dtype.newbyteorder("<")
                    groups[t].create_dataset(spec.hdf5, data=np.asarray(array, dtype=native))
            value = parts = array = None
