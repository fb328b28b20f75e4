"""The restart-file format of pygadget2, version 2 (GADGET-2's `restart.c` writes the same
content as raw memory images; spec: formats.md §7.  The layout is documented in
docs/RESTART_FORMAT.md).

One HDF5 file per rank, written through h5py, with a 1024-byte user block in front:

* the user block holds a line `pygadget2 restart file`, then one JSON object: the format
  version, the byte length of the file and the checksum of every byte after the user block, and
  a summary (run id, checkpoint number, rank, rank count, time, step) that lets the reader pick
  a consistent set of files without opening them with HDF5.  A flipped byte anywhere or a
  truncated file is therefore detected before anything is read;
* `/meta` (who wrote the file when and why, the options, the parameters, the log lengths) and
  `/state` are JSON documents (uint8 datasets, their checksum in the attribute `checksum`);
* the run state is saved by introspection, one entry per field of the run object: a numpy
  array's bytes go into the dataset `/data` (at an offset), a dataclass (or another pygadget2
  object) becomes a group of the tree that `/state` describes: for every group path its kind
  and class, its numbers, strings, bytes and small lists/dicts, and for each array its dtype,
  shape, stored rows, checksum and offset (small arrays are held there as hex).  Version 1
  files (a dataset `/run/<field>[/<subfield>...]` per array) are still read.  So a field
  added to `Particles`, `TimeState`, ... later is saved without a change here; a file that
  lacks a field the running code's dataclass has is refused by name.

Checksums are Fletcher-64 sums (two 64-bit sums over the 64-bit words: any flipped bit changes
them) computed at memory speed.  Arrays that are views of another saved array (the tree's node
buffer and its float/int views) are stored once and restored as the same views; large arrays
are stored without their trailing all-zero rows (tree buffers allocated for MaxNodes); arrays
without elements store no bytes.  Nothing is pickled: classes are named, looked up in the
pygadget2 package and filled field by field.
"""

import dataclasses
import errno
import importlib
import io
import json
import os
from typing import Optional

import numba
import numpy as np

from .kernelcache import warming_up

FORMAT = "pygadget2 restart file"
VERSION = 2  # 2: the arrays' bytes in one dataset /data (1: a dataset per array; still read)
USERBLOCK_SIZE = 1024
MAGIC = (FORMAT + "\n").encode()
ALIGN = 64  # restored arrays start on a cache line, as the tree's node buffer does
TRIM_MIN_BYTES = 1 if warming_up() else 1 << 16  # arrays this large are stored without trailing zero rows
INLINE_BYTES = 4096  # smaller arrays go into their group's JSON document (hex), not a dataset
ALIGN_MIN_BYTES = 1024  # HDF5 places objects this large at whole 64-bit words of the file, so
# that the file's running checksum takes an array's sums from its own checksum (same words)


class FileProblem(Exception):
    """A restart file cannot be used; `reason` says why, for the user."""

    def __init__(self, path, reason):
        super().__init__("%s: %s" % (path, reason))
        self.path = str(path)
        self.reason = reason


class StateError(TypeError):
    """A part of the run state has no representation in the restart format (a programming
    error: a new run field of an unsupported type)."""


# --------------------------------------------------------------------------------------------
# JSON values (numbers, strings, bytes, numpy scalars, lists/dicts of them), exact round trip
# --------------------------------------------------------------------------------------------

def is_plain(value) -> bool:
    """Whether `value` goes into a JSON document (no arrays or objects inside)."""
    if value is None or isinstance(value, (bool, int, float, str, bytes, np.generic)):
        return not (isinstance(value, np.generic) and value.dtype.hasobject)
    if isinstance(value, (list, tuple)) and not hasattr(value, "_fields"):
        return all(is_plain(v) for v in value)
    if isinstance(value, dict):
        return all(isinstance(k, str) and is_plain(v) for k, v in value.items())
    return False


def to_json(value):
    """`value` (see :func:`is_plain`) as a JSON-able structure that :func:`from_json` inverts
    exactly (floats are written as their repr, so every double survives)."""
    if isinstance(value, np.generic):
        return {"__numpy__": value.dtype.str, "hex": value.tobytes().hex()}
    if isinstance(value, bytes):
        return {"__bytes__": value.hex()}
    if isinstance(value, tuple):
        return {"__tuple__": [to_json(v) for v in value]}
    if isinstance(value, list):
        return [to_json(v) for v in value]
    if isinstance(value, dict):  # pairs: the key order survives (cpu.txt's column order)
        return {"__dict__": [[k, to_json(v)] for k, v in value.items()]}
    return value


def from_json(value):
    if isinstance(value, list):
        return [from_json(v) for v in value]
    if not isinstance(value, dict):
        return value
    if "__numpy__" in value:
        return np.frombuffer(bytes.fromhex(value["hex"]), np.dtype(value["__numpy__"]))[0]
    if "__bytes__" in value:
        return bytes.fromhex(value["__bytes__"])
    if "__tuple__" in value:
        return tuple(from_json(v) for v in value["__tuple__"])
    if "__dict__" in value:
        return {k: from_json(v) for k, v in value["__dict__"]}
    raise ValueError("unknown JSON value %r" % (value,))


def json_bytes(document) -> bytes:
    return json.dumps(document, sort_keys=True, allow_nan=True).encode()


# --------------------------------------------------------------------------------------------
# the state tree: values -> nodes
# --------------------------------------------------------------------------------------------

@dataclasses.dataclass
class Group:
    """A container of the state tree: `kind` object / namedtuple / list / tuple / dict."""

    kind: str
    cls: str = ""
    fields: dict = dataclasses.field(default_factory=dict)  # name -> JSON value
    arrays: dict = dataclasses.field(default_factory=dict)  # name -> ndarray
    groups: dict = dataclasses.field(default_factory=dict)  # name -> Group


def class_name(cls) -> str:
    return "%s.%s" % (cls.__module__, cls.__qualname__)


def saved_fields(cls) -> list:
    """The fields of dataclass `cls` that restart files hold: all but those declared
    `field(..., metadata={"restart": "rebuilt"})` (recomputed before they are used again)."""
    return [f for f in dataclasses.fields(cls) if f.metadata.get("restart") != "rebuilt"]


def _default(f):
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None if f.default is dataclasses.MISSING else f.default


def _children(value):
    """(kind, class name, {name: child}) of a container value."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return "object", class_name(type(value)), {f.name: getattr(value, f.name)
                                                   for f in saved_fields(type(value))}
    if isinstance(value, tuple) and hasattr(value, "_fields"):
        return "namedtuple", class_name(type(value)), dict(zip(value._fields, value))
    if isinstance(value, (list, tuple)):
        return type(value).__name__, "", {str(k): v for k, v in enumerate(value)}
    if isinstance(value, dict):
        return "dict", "", {"k%d" % k: v for k, v in enumerate(value.values())}
    if type(value).__module__.split(".")[0] == "pygadget2" and hasattr(value, "__dict__"):
        return "object", class_name(type(value)), dict(vars(value))
    return None, "", {}


def build_tree(values: dict, path: str = "run") -> Group:
    """The state tree of `values` (name -> value); raises StateError naming the first value
    that the format cannot hold."""
    group = Group("fields")
    for name, value in values.items():
        _add(group, name, value, "%s.%s" % (path, name))
    return group


def _add(group: Group, name: str, value, path: str) -> None:
    if isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            raise StateError("%s: a numpy array of Python objects cannot be saved" % path)
        group.arrays[name] = value
        return
    if is_plain(value):
        group.fields[name] = to_json(value)
        return
    kind, cls, children = _children(value)
    if kind is None:
        raise StateError("%s: a %s cannot be saved in a restart file (add it to the restart "
                         "format or mark the run field as rebuilt at start-up)"
                         % (path, class_name(type(value))))
    child = Group(kind, cls)
    if kind == "dict":
        child.fields["__keys__"] = to_json(list(value.keys()))
        if not all(isinstance(k, (str, int)) for k in value):
            raise StateError("%s: dict keys must be strings or integers" % path)
    for key, item in children.items():
        _add(child, key, item, "%s.%s" % (path, key))
    group.groups[name] = child


def walk_arrays(group: Group, prefix: str = "run"):
    """(HDF5 path, array) of every array of the tree, in a fixed order."""
    for name, array in group.arrays.items():
        yield "%s/%s" % (prefix, name), array
    for name, child in group.groups.items():
        yield from walk_arrays(child, "%s/%s" % (prefix, name))


# --------------------------------------------------------------------------------------------
# arrays that share memory: one owner is stored, the others are views of it
# --------------------------------------------------------------------------------------------

def _extent(array):
    lo = hi = array.__array_interface__["data"][0]
    for n, stride in zip(array.shape, array.strides):
        if stride > 0:
            hi += (n - 1) * stride
        else:
            lo += (n - 1) * stride
    return lo, hi + array.itemsize


def find_views(arrays):
    """{path: (owner path, byte offset)} for the arrays lying inside another, C-contiguous one
    (the largest such, the first of equal ones); StateError for memory shared otherwise."""
    items = [(path, a, _extent(a)) for path, a in arrays if a.size > 0]
    owners = sorted((item for item in items if item[1].flags.c_contiguous),
                    key=lambda item: item[2][0] - item[2][1])
    views = {}
    for path, array, (lo, hi) in items:
        for owner_path, owner, (olo, ohi) in owners:
            if olo <= lo and hi <= ohi:
                if owner_path != path:
                    views[path] = (owner_path, array.__array_interface__["data"][0] - olo)
                break
    stored = [(path, a, e) for path, a, e in items if path not in views]
    stored.sort(key=lambda item: item[2][0])
    for (p1, _, (_, hi1)), (p2, _, (lo2, _)) in zip(stored, stored[1:]):
        if lo2 < hi1:
            raise StateError("%s and %s share memory in a way the restart format cannot express"
                             % (p1.replace("/", "."), p2.replace("/", ".")))
    return views


def view_spec(array, owner_path, offset) -> dict:
    return {"__view__": owner_path, "offset": int(offset), "dtype": array.dtype.str,
            "descr": _descr(array.dtype), "shape": list(array.shape), "strides": list(array.strides)}


def _descr(dtype):
    return json.dumps(dtype.descr) if dtype.fields else ""


def _dtype_of(text, descr):
    return np.dtype(_descr_items(json.loads(descr))) if descr else np.dtype(text)


def _descr_items(items):
    """A dtype description from its JSON form (lists back to tuples, nested records too)."""
    out = []
    for item in items:
        kind = _descr_items(item[1]) if isinstance(item[1], list) else item[1]
        out.append((item[0], kind) if len(item) == 2 else (item[0], kind, tuple(item[2])))
    return out


# --------------------------------------------------------------------------------------------
# checksums (Fletcher-64 over 64-bit words: every flipped bit changes it, and it runs at memory
# speed, unlike zlib's CRC-32 at ~1 GB/s)
# --------------------------------------------------------------------------------------------

# Both checksums below come from two sums over the 64-bit words w_k of a stream: S = sum w_k and
# T = sum k·w_k (mod 2^64).  Fletcher-64 of n words continuing from (a0, b0) is
# (a0 + S, b0 + n·a0 + n·S - T), and S and T of a piece follow from its bytes and its place
# alone, whatever was written before or after it (RunningChecksum).

_MASK64 = (1 << 64) - 1
PARALLEL_WORDS = 64 if warming_up() else 1 << 16  # from this many words on, the threads share the sums
# (in the warm-up small enough that its tiny files take both ways)


@numba.njit(cache=True, nogil=True)
def _word_sums_serial(words, first):
    """(S, T) of `words`, the first of them word number `first` of the stream."""
    s = np.uint64(0)
    t = np.uint64(0)
    k = np.uint64(first)
    for i in range(words.shape[0]):
        s += words[i]
        t += k * words[i]
        k += np.uint64(1)
    return s, t


@numba.njit(cache=True, nogil=True)
def _tail_sums(data, n8, s, t):
    """(S, T) of a stream from word 0 whose whole words `data[:n8]` have the sums `s`, `t`,
    with the bytes after them (fewer than 8) added as one more, zero-padded word."""
    k = np.uint64(n8 // 8)
    for i in range(n8, data.shape[0]):
        v = np.uint64(data[i]) << np.uint64(8 * (i - n8))
        s += v
        t += k * v
    return s, t


@numba.njit(cache=True, nogil=True)
def _stream_sums_serial(data):
    """(S, T) of the bytes `data` (uint8, C-contiguous) as a stream from word 0, in one call."""
    n8 = data.shape[0] // 8 * 8
    s, t = _word_sums_serial(data[:n8].view(np.uint64), 0)
    return _tail_sums(data, n8, s, t)


@numba.njit(cache=True, nogil=True, parallel=True)
def _stream_sums_parallel(data, pieces):
    """:func:`_stream_sums_serial` with the threads summing `pieces` parts of the words."""
    n8 = data.shape[0] // 8 * 8
    words = data[:n8].view(np.uint64)
    n = words.shape[0]
    s_part = np.zeros(pieces, np.uint64)
    t_part = np.zeros(pieces, np.uint64)
    for c in numba.prange(pieces):
        piece = np.int64(c)  # (the parallel loop's index is unsigned: one type for the callee)
        lo = n * piece // pieces
        s_part[c], t_part[c] = _word_sums_serial(words[lo:n * (piece + 1) // pieces], lo)
    return _tail_sums(data, n8, s_part.sum(), t_part.sum())


def stream_sums(data):
    """(S, T) of the bytes `data` (uint8, C-contiguous) as a stream from word 0, as ints."""
    if data.shape[0] >= 8 * PARALLEL_WORDS:
        s, t = _stream_sums_parallel(data, 2 * numba.get_num_threads())
    else:
        s, t = _stream_sums_serial(data)
    return int(s), int(t)


def _fletcher_of_sums(s, t, nwords, a=0, b=0):
    """Fletcher-64 (a, b) of `nwords` words with sums S = `s`, T = `t`, continuing from the
    sums `a`, `b` of the words before them."""
    a, b = int(a), int(b)
    return (a + s) & _MASK64, (b + nwords * a + nwords * s - t) & _MASK64


def _fletcher64_of(data, a=0, b=0):
    """Fletcher-64 (a, b) of the bytes `data` (uint8; a last partial word counts as one word,
    zero-padded), continuing from the sums `a`, `b` of the words before them."""
    s, t = stream_sums(np.ascontiguousarray(data))
    return _fletcher_of_sums(s, t, -(-data.shape[0] // 8), a, b)


@numba.njit(cache=True, nogil=True)
def _byte_sums(data, start):
    """(sum of words, sum of word index times word) of the few bytes `data` (not whole words)
    placed at byte `start` of a stream of little-endian 64-bit words: each byte adds its value
    shifted to its place in its word."""
    a = np.uint64(0)
    t = np.uint64(0)
    for i in range(data.shape[0]):
        v = np.uint64(data[i]) << np.uint64(8 * ((start + i) & 7))
        a += v
        t += np.uint64((start + i) >> 3) * v
    return a, t


def _placed_sums(data, start):
    """(sum of words, sum of word index times word) of the bytes `data` (uint8) placed at byte
    `start` of the stream.  Both are linear in the bytes, so the Fletcher sums of a stream
    written piece by piece, in any order and over itself, follow from them (RunningChecksum)."""
    head = min((-start) % 8, data.shape[0])
    a, t = _byte_sums(data[:head], start)
    s, u = stream_sums(np.ascontiguousarray(data[head:]))  # from the next whole word k0 on:
    k0 = (start + head) // 8  # its T gains k0·S
    return (int(a) + s) & _MASK64, (int(t) + u + k0 * s) & _MASK64


class RunningChecksum:
    """The checksum of everything after the user block of a file, kept up to date while the
    file is written piece by piece (HDF5 writes its metadata more than once), so that the
    file need not be read back for it.  Invariant: the sums count the current content of every
    byte written so far exactly once; a write over earlier bytes first takes their content
    (read back, a few metadata bytes) out again.  Fletcher-64 over N words w_k is
    (a, b) = (sum w_k, sum (N - k) w_k) = (A, N·A - T) with T = sum k·w_k."""

    def __init__(self, skip: int):
        self._skip = skip  # the user block: not part of the checksum
        self._a = 0  # (Python ints, kept modulo 2^64)
        self._t = 0
        self._written = []  # sorted disjoint (start, end) ranges of written bytes

    def _add(self, data, start, sign, sums=None):
        if start + len(data) <= self._skip:
            return
        if sums is not None and start >= self._skip and (start - self._skip) % 8 == 0:
            self._add_placed(start, sums, sign)
            return
        if start < self._skip:
            data, start = data[self._skip - start:], self._skip
        self._count(*_placed_sums(data, start - self._skip), sign)

    def _add_placed(self, start, sums, sign):
        """Add the sums (S, T) of bytes at the whole word `start` (their words numbered from 0):
        moved to their place, T gains k0·S."""
        self._count(sums[0], sums[1] + (start - self._skip) // 8 * sums[0], sign)

    def _count(self, a, t, sign):
        self._a = (self._a + sign * a) & _MASK64
        self._t = (self._t + sign * t) & _MASK64

    @property
    def written(self) -> list:
        """The sorted, disjoint (start, end) ranges of the bytes written so far."""
        return self._written

    def overlaps(self, start, end):
        """The parts of [start, end) written before."""
        return [(max(s, start), min(e, end)) for s, e in self._written if s < end and e > start]

    def replace(self, start, data, old_bytes, sums=None) -> None:
        """Count `data` written at `start`; `old_bytes(lo, hi)` gives the current content of
        earlier-written bytes it covers.  `sums`: the (S, T) of `data` alone, if known (the
        checksum of an array already summed them), so that its bytes are not summed again."""
        self._take_out(start, start + len(data), old_bytes)
        self._add(data, start, +1, sums)
        self._mark(start, start + len(data))

    def replace_summed(self, start, length, sums, old_bytes) -> None:
        """:meth:`replace` for `length` bytes known by their sums alone, at a whole word of
        the summed part."""
        if start < self._skip or (start - self._skip) % 8:
            raise ValueError("summed bytes must start at a whole word after the user block")
        self._take_out(start, start + length, old_bytes)
        self._add_placed(start, sums, +1)
        self._mark(start, start + length)

    def _take_out(self, start, end, old_bytes):
        for lo, hi in self.overlaps(start, end):
            self._add(np.frombuffer(old_bytes(lo, hi), np.uint8), lo, -1)

    def cut(self, size, old_bytes) -> None:
        """The file is cut to `size` bytes: the written bytes beyond it go out."""
        for lo, hi in self.overlaps(size, 1 << 62):
            self._add(np.frombuffer(old_bytes(lo, hi), np.uint8), lo, -1)
        self._written = [(s, min(e, size)) for s, e in self._written if s < size]

    def _mark(self, start, end):
        kept = []
        for s, e in self._written:
            if e < start or s > end:
                kept.append((s, e))
            else:
                start, end = min(s, start), max(e, end)
        kept.append((start, end))
        kept.sort()
        self._written = kept

    def hex(self, size) -> str:
        """The checksum of a file of `size` bytes (the bytes never written are zeros)."""
        return _hex(*_fletcher_of_sums(self._a, self._t, -(-max(0, size - self._skip) // 8)))


def _hex(a, b) -> str:
    return "%016x%016x" % (int(a), int(b))


def checksum_bytes(data) -> str:
    """The checksum of a 1-D uint8 array (contiguous), as 32 hex digits."""
    return _hex(*_fletcher64_of(data))


def summed_checksum(data):
    """(checksum_bytes(data), the sums (S, T) it came from), for a file that will count the
    same bytes (OverwrittenFile.expect)."""
    sums = stream_sums(data)
    return _hex(*_fletcher_of_sums(*sums, -(-data.shape[0] // 8))), sums


def _bytes_of(data) -> np.ndarray:
    """The bytes of the C-contiguous array `data` as a 1-D uint8 view."""
    return data.reshape(-1).view(np.uint8) if data.size else np.zeros(0, np.uint8)


def checksum(array) -> str:
    """The checksum of the bytes of `array` (C order)."""
    return checksum_bytes(_bytes_of(np.ascontiguousarray(array)))


@numba.njit(cache=True)
def _last_nonzero(words):
    """Index of the last non-zero element of `words`, -1 if all are zero: blocks from the end,
    each first or-ed together in order (which the compiler vectorises; twice the speed of a
    backward scan over a zero tail)."""
    hi = words.shape[0]
    while hi > 0:
        lo = max(0, hi - 256)
        any_bits = np.uint64(0)
        for k in range(lo, hi):
            any_bits |= words[k]
        if any_bits != 0:
            for k in range(hi - 1, lo - 1, -1):
                if words[k] != 0:
                    return k
        hi = lo
    return -1


# --------------------------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------------------------

def stored_rows(array) -> int:
    """The rows to store: all but the trailing rows whose bytes are all zero (large arrays)."""
    if array.nbytes < TRIM_MIN_BYTES or not array.flags.c_contiguous:
        return array.shape[0]
    flat = array.reshape(-1).view(np.uint8)
    row_bytes = flat.shape[0] // array.shape[0]
    n8 = flat.shape[0] // 8 * 8
    last = n8 + _last_nonzero(flat[n8:])  # the bytes after the last whole word, then the words
    if last < n8:
        word = _last_nonzero(flat[:n8].view(np.uint64))
        last = 8 * word + int(np.flatnonzero(flat[8 * word:8 * word + 8])[-1]) if word >= 0 else -1
    return min(array.shape[0], -(-(last + 1) // row_bytes)) if last >= 0 else 0


def new_dataset(group, name, data, sink=None, sums=None):
    """A contiguous dataset `name` of `group` holding `data`, written once: h5py's low-level
    calls (its high-level create_dataset spends more in Python than HDF5 spends writing a
    small array; the file is the same), as h5py's low-level object.  `sink` (the
    OverwrittenFile under the HDF5 file) is told the data's checksum sums `sums`, so that it
    need not sum the bytes again."""
    import h5py

    dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    dcpl.set_fill_time(h5py.h5d.FILL_TIME_NEVER)  # every byte is written right after
    dataset = h5py.h5d.create(group.id, name.encode(), h5py.h5t.py_create(data.dtype),
                              h5py.h5s.create_simple(data.shape), dcpl=dcpl)
    if data.size:
        if sink is not None and sums is not None:
            sink.expect(data, sums)
        try:
            dataset.write(h5py.h5s.ALL, h5py.h5s.ALL, data)
        finally:
            if sink is not None:
                sink.expect(None, None)
    return dataset


def write_json(h5, name, document, sink=None) -> None:
    data = np.frombuffer(json_bytes(document), np.uint8)
    hex_digits, sums = summed_checksum(data)
    dataset = new_dataset(h5, name, data, sink, sums)
    _set_text_attribute(dataset, "checksum", hex_digits)


def _set_text_attribute(dataset, name, text) -> None:
    """The attribute `name` = `text` (an ASCII string of fixed length), through h5py's low-level
    calls (its `attrs[name] = text` costs a fifth of a millisecond)."""
    import h5py

    value = np.array(text.encode("ascii"))
    attribute = h5py.h5a.create(dataset, name.encode(), h5py.h5t.py_create(value.dtype),
                                h5py.h5s.create(h5py.h5s.SCALAR))
    attribute.write(value)


def write_array(store, path, array, rows, data) -> dict:
    """Store the bytes `data` (the first `rows` rows of `array`, C-contiguous) at their place
    in /data, or in the returned entry for the group's JSON document if they are few; the
    entry has dtype, shape, stored rows, checksum and the offset in /data."""
    hex_digits, sums = summed_checksum(_bytes_of(data))
    entry = {"dtype": array.dtype.str, "descr": _descr(array.dtype), "shape": list(array.shape),
             "rows": rows, "checksum": hex_digits}
    if data.nbytes <= INLINE_BYTES:
        entry["hex"] = data.reshape(-1).view(np.uint8).tobytes().hex()
    else:
        entry["offset"] = store.offsets[path]
        store.write(entry["offset"], _bytes_of(data), sums)
    return entry


STATE = "state"  # the JSON document describing every group of the state tree
DATA = "data"  # the dataset holding the bytes of every array too large for the JSON document
DATA_ALIGN = 64  # each array's bytes start at a multiple of this in /data


def _stored_part(array):
    """(rows, the C-contiguous data to store) of `array` (a 0-d array as one element)."""
    rows = stored_rows(array) if array.ndim else 1
    return rows, np.ascontiguousarray(array[:rows] if array.ndim else array.reshape(1))


class DataStore:
    """The dataset /data (uint8, contiguous), created at its full length; each large array's
    bytes go to its offset in it.  HDF5 allocates the dataset when it creates it and never
    writes into it (no fill), so the bytes are written straight through the file object under
    HDF5 at the dataset's address: one HDF5 object for all arrays, where a dataset per array
    cost HDF5 more than writing its bytes."""

    def __init__(self, h5, sizes: dict, sink):
        import h5py

        self.offsets = {}
        end = 0
        for path, nbytes in sizes.items():
            self.offsets[path] = -(-end // DATA_ALIGN) * DATA_ALIGN
            end = self.offsets[path] + nbytes
        dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
        dcpl.set_fill_time(h5py.h5d.FILL_TIME_NEVER)
        dcpl.set_alloc_time(h5py.h5d.ALLOC_TIME_EARLY)
        self._dataset = h5py.h5d.create(h5.id, DATA.encode(), h5py.h5t.NATIVE_UINT8,
                                        h5py.h5s.create_simple((end,)), dcpl=dcpl)
        self._sink = sink
        self._pieces = []  # (offset, bytes, sums), written together by flush()

    def write(self, offset, data, sums) -> None:
        self._pieces.append((offset, data, sums))

    def flush(self) -> None:
        """Write the arrays given to write() (one system call for all of them)."""
        if self._pieces:
            self._sink.write_pieces(self._dataset.get_offset(), self._pieces)
        self._pieces = []


def write_tree(h5, tree: Group, sink) -> None:
    """Write the state tree: the arrays' bytes into /data, and one JSON document `/state`
    with, for every group path, its kind, class, JSON fields and array entries.
    `sink`: the OverwrittenFile under `h5` (see DataStore)."""
    views = find_views(list(walk_arrays(tree)))
    stored = {path: _stored_part(array) for path, array in walk_arrays(tree) if path not in views}
    store = DataStore(h5, {path: data.nbytes for path, (_, data) in stored.items()
                           if data.nbytes > INLINE_BYTES}, sink)
    documents = {}
    _write_group(store, tree, "run", views, stored, documents)
    store.flush()
    write_json(h5, STATE, documents, sink)


def _write_group(store, group: Group, prefix, views, stored, documents) -> None:
    fields = dict(group.fields)
    arrays = {}
    for name, array in group.arrays.items():
        path = "%s/%s" % (prefix, name)
        if path in views:
            owner, offset = views[path]
            fields[name] = view_spec(array, owner, offset)
        else:
            arrays[name] = write_array(store, path, array, *stored[path])
    documents[prefix] = {"kind": group.kind, "class": group.cls, "fields": fields,
                         "arrays": arrays, "groups": list(group.groups)}
    for name, child in group.groups.items():
        _write_group(store, child, "%s/%s" % (prefix, name), views, stored, documents)


CHECKSUM_CHUNK = 1 << 22  # bytes read at a time (a multiple of 8): the file is never held whole


def _file_checksum(handle) -> str:
    """The checksum of everything after the user block of the open file, read in chunks
    (the same sums as over the whole bytes: every chunk but the last is whole words)."""
    size = os.fstat(handle.fileno()).st_size
    handle.seek(USERBLOCK_SIZE)
    left = max(0, size - USERBLOCK_SIZE)
    buf = np.empty(min(CHECKSUM_CHUNK, left), np.uint8)
    a = b = 0
    while left > 0:
        n = min(CHECKSUM_CHUNK, left)
        if handle.readinto(memoryview(buf)[:n]) != n:
            raise StateError("restart file shorter than its size while computing its checksum")
        a, b = _fletcher64_of(buf[:n], a, b)
        left -= n
    return _hex(a, b)


def user_block(summary: dict, nbytes: int, checksum_hex: str) -> bytes:
    """The user block of a file of `nbytes` bytes whose HDF5 part has the checksum
    `checksum_hex`: the magic line and a JSON object with `summary` and the format version."""
    block = dict(summary, format=FORMAT, version=VERSION, bytes=nbytes, checksum=checksum_hex)
    text = MAGIC + json_bytes(block) + b"\n"
    if len(text) > USERBLOCK_SIZE:
        raise StateError("restart file summary longer than the user block (%d bytes)" % len(text))
    return text.ljust(USERBLOCK_SIZE, b" ")


def seal(path, summary: dict, checksum_hex: Optional[str] = None) -> None:
    """Write the user block of the closed HDF5 file `path`, with the checksum of its HDF5 part
    (computed while it was written, or else read back now)."""
    with open(path, "r+b") as handle:
        if checksum_hex is None:
            checksum_hex = _file_checksum(handle)
        handle.seek(0)
        handle.write(user_block(summary, os.fstat(handle.fileno()).st_size, checksum_hex))


def check_values(values: dict) -> None:
    """StateError if `values` (name -> value) could not be written."""
    find_views(list(walk_arrays(build_tree(values))))


def write_file(path, documents: dict, values: dict, summary: dict) -> None:
    """Write a restart file: the JSON `documents` (name -> document), the state `values`
    (/state and /data), and the user block with `summary`.  An existing file `path` is written over
    in place, not truncated first (see OverwrittenFile)."""
    tree = build_tree(values)
    target = OverwrittenFile(path)
    try:
        file_id = _create_hdf5(target)
        try:
            root = _root_group(file_id)
            for name, document in documents.items():
                write_json(root, name, document, target)
            write_tree(root, tree, target)
        finally:
            file_id.close()  # (closing strongly: with every object still open in it)
        target.finish()
        checksum_hex = target.checksum.hex(target.size)
    finally:
        target.close()
    seal(path, summary, checksum_hex)


def _create_hdf5(target):
    """A new HDF5 file written through the file object `target`, as h5py.File(target, "w",
    userblock_size=..., alignment_...) makes it, through h5py's low-level calls (h5py.File's
    opening and closing cost half a millisecond more)."""
    import h5py

    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    fapl.set_alignment(ALIGN_MIN_BYTES, 8)
    fapl.set_fclose_degree(h5py.h5f.CLOSE_STRONG)
    fapl.set_fileobj_driver(h5py.h5fd.fileobj_driver, target)
    fcpl = h5py.h5p.create(h5py.h5p.FILE_CREATE)
    fcpl.set_userblock(USERBLOCK_SIZE)
    return h5py.h5f.create(b"restart", h5py.h5f.ACC_TRUNC, fcpl=fcpl, fapl=fapl)


def _root_group(file_id):
    import h5py

    return h5py.Group(h5py.h5g.open(file_id, b"/"))


class OverwrittenFile(io.RawIOBase):
    """The file object HDF5 writes a new file through (h5py's file-object driver): it starts
    empty as far as HDF5 can tell, but its bytes go over the blocks of the file already at
    `path` (restart.recycle_oldest puts the oldest checkpoint there).  Freeing a file's blocks
    (truncating or replacing it) and allocating new ones cost more than writing a small
    checkpoint.  `finish` zero-fills the gaps HDF5 left (a new file would have zeros there)
    and cuts the file to the length HDF5 wrote.  `checksum` follows the writes (the user
    block's checksum without reading the file back)."""

    def __init__(self, path):
        super().__init__()
        self._fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        self._pos = 0
        self._size = 0
        self.checksum = RunningChecksum(USERBLOCK_SIZE)  # also the record of the written ranges
        self._expected = None  # (address, bytes, sums) of an array HDF5 is about to write

    @property
    def size(self) -> int:
        return self._size

    def _current(self, lo, hi) -> bytes:
        return os.pread(self._fd, hi - lo, lo)

    def readable(self):
        return True

    def writable(self):
        return True

    def seekable(self):
        return True

    def seek(self, offset, whence=io.SEEK_SET):
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self._pos, io.SEEK_END: self._size}[whence]
        self._pos = base + offset
        return self._pos

    def tell(self):
        return self._pos

    def readinto(self, buffer):
        n = max(0, min(len(buffer), self._size - self._pos))
        data = os.pread(self._fd, n, self._pos) if n else b""
        memoryview(buffer)[:len(data)] = data
        self._pos += len(data)
        return len(data)

    def expect(self, data, sums) -> None:
        """The next write of exactly the bytes of the array `data` (HDF5 hands a dataset's
        memory over as it is) has the checksum sums `sums`; None: no such write."""
        self._expected = None if data is None else (data.ctypes.data, data.nbytes, sums)

    def write(self, data):
        view = np.frombuffer(data, np.uint8)
        expected = self._expected
        known = (expected is not None and expected[1] == view.shape[0] and view.shape[0]
                 and view.ctypes.data == expected[0])
        self.write_at(self._pos, view, expected[2] if known else None)
        self._pos += view.shape[0]
        return view.shape[0]

    def write_at(self, position, view, sums=None) -> None:
        """Write the bytes `view` (uint8) at `position`; `sums`: their checksum sums, if known."""
        self.checksum.replace(position, view, self._current, sums)
        self._pwrite_all(view, position)
        self._size = max(self._size, position + view.shape[0])

    def write_pieces(self, position, pieces) -> None:
        """Write `pieces` ((offset from `position`, uint8 view, its sums), offsets increasing
        and whole words) with zeros in the gaps between them, in one system call: their sums
        added up are the checksum's share of the whole range (zeros add nothing)."""
        buffers, s, t, end = [], 0, 0, 0
        for offset, view, sums in pieces:
            if offset % 8 or offset < end:
                raise ValueError("pieces must be at increasing whole words")
            if offset > end:
                buffers.append(bytes(offset - end))
            buffers.append(view)
            s, t = s + sums[0], t + sums[1] + offset // 8 * sums[0]
            end = offset + view.shape[0]
        self.checksum.replace_summed(position, end, (s & _MASK64, t & _MASK64), self._current)
        wrote = os.pwritev(self._fd, buffers, position) if buffers else 0
        if wrote < end:  # (a short write: the rest piece by piece)
            whole = np.concatenate([np.frombuffer(b, np.uint8) for b in buffers])
            self._pwrite_all(whole[wrote:], position + wrote)
        self._size = max(self._size, position + end)

    def _pwrite_all(self, view, position) -> None:
        done = 0
        while done < view.shape[0]:  # (a short write is continued, as a buffered file would)
            wrote = os.pwrite(self._fd, view[done:], position + done)
            if wrote <= 0:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            done += wrote

    def truncate(self, size=None):
        self._size = self._pos if size is None else size
        return self._size

    def flush(self):
        pass

    def finish(self) -> None:
        self.checksum.cut(self._size, self._current)
        end = 0
        for start, stop in self.checksum.written:
            if start > end:
                self._pwrite_all(np.zeros(start - end, np.uint8), end)
            end = stop
        if end < self._size:
            self._pwrite_all(np.zeros(self._size - end, np.uint8), end)
        os.ftruncate(self._fd, self._size)

    def close(self):
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1
        super().close()


# --------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------

def _open(path):
    import h5py

    try:
        return h5py.File(path, "r")
    except OSError as err:
        raise FileProblem(path, "HDF5 cannot read it: %s" % str(err).split("\n")[0])


def read_documents(path, names) -> list:
    """The JSON documents `names` of restart file `path` (checksums checked)."""
    with _open(path) as h5:
        reader = Reader(h5, path)
        return [reader.json(name) for name in names]


def read_values(path, names, templates: dict) -> dict:
    """The state values `names` of restart file `path`; `templates` holds the running code's
    current values (for classes that are not dataclasses)."""
    with _open(path) as h5:
        reader = Reader(h5, path)
        return reader.values("run", names, templates)


def array_address(path, array_path) -> int:
    """The byte position in restart file `path` of the stored bytes of the state array
    `array_path` (e.g. "run/P/vel"), for inspecting a file."""
    with _open(path) as h5:
        group, _, name = array_path.rpartition("/")
        entry = Reader(h5, path).group_document(group)["arrays"][name]
        if "offset" in entry:
            return h5[DATA].id.get_offset() + entry["offset"]
        return h5[array_path].id.get_offset()  # (format version 1)


def saved_groups(path, group="run") -> list:
    """The names of the groups (dataclasses and other objects) saved in `group` of restart
    file `path`; a field saved as None (the tree when it is left out) is not one."""
    with _open(path) as h5:
        return list(Reader(h5, path).group_document(group)["groups"])


def read_summary(path, verify=True) -> dict:
    """The user-block summary of restart file `path`, after checking the magic line, the
    format version, the length and (verify) the checksum of the whole HDF5 part; FileProblem
    with the reason otherwise."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(USERBLOCK_SIZE)
            if not head.startswith(MAGIC):
                raise FileProblem(path, _foreign_reason(head))
            try:
                summary = json.loads(head[len(MAGIC):].split(b"\n", 1)[0])
            except ValueError:
                raise FileProblem(path, "damaged: its header (the first %d bytes) is not readable"
                                  % USERBLOCK_SIZE)
            _check_version(path, summary)
            size = os.fstat(handle.fileno()).st_size
            if size != summary.get("bytes"):
                raise FileProblem(path, "%s: the file has %d bytes, its writer wrote %d"
                                  % ("truncated" if size < summary.get("bytes", 0) else "damaged",
                                     size, summary.get("bytes")))
            if verify and _file_checksum(handle) != summary.get("checksum"):
                raise FileProblem(path, "damaged: its checksum does not match (%s)" % _damage_location(path))
    except OSError as err:
        raise FileProblem(path, "cannot be read: %s" % (err.strerror or err))
    return summary


def _foreign_reason(head: bytes) -> str:
    if not head:
        return "is empty"
    if head.startswith(b"\x89HDF"):
        return "is an HDF5 file but not a pygadget2 restart file"
    return ("is not a pygadget2 restart file (GADGET-2's own restart files are raw memory "
            "images that pygadget2 cannot read; continue from a snapshot with RestartFlag 2)")


def _check_version(path, summary) -> None:
    if summary.get("format") != FORMAT:
        raise FileProblem(path, "is not a pygadget2 restart file")
    version = summary.get("version")
    if not isinstance(version, int) or version > VERSION:
        raise FileProblem(path, "was written in restart format version %s by a newer pygadget2; "
                                "this one reads version %d" % (version, VERSION))


def _damage_location(path) -> str:
    """Which dataset is damaged, if HDF5 can still tell (for the message)."""
    try:
        with _open(path) as h5:
            bad = Reader(h5, path).damaged()
    except (FileProblem, OSError, KeyError, ValueError) as exc:
        return "HDF5 cannot read it: %s" % str(exc).split("\n")[0]
    return ", ".join(bad) if bad else "outside the datasets and arrays"


def aligned_zeros(shape, dtype):
    dtype = np.dtype(dtype)
    nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    raw = np.zeros(nbytes + ALIGN, np.uint8)
    start = (-raw.ctypes.data) % ALIGN
    return raw[start:start + nbytes].view(dtype).reshape(shape)


class Reader:
    """Restores values from an open restart file (h5py.File), checking every dataset's checksum."""

    def __init__(self, h5, path):
        self.h5 = h5
        self.path = path
        self._arrays = {}
        self._groups = None

    def problem(self, reason):
        return FileProblem(self.path, reason)

    def json(self, name):
        if name not in self.h5:
            raise self.problem("lacks /%s" % name)
        dataset = self.h5[name]
        data = dataset[()]
        expected = dataset.attrs.get("checksum")
        if isinstance(expected, bytes):  # (version 2: a fixed-length string; 1: variable-length)
            expected = expected.decode("ascii", "replace")
        if checksum_bytes(data) != expected:
            raise self.problem("damaged: dataset /%s does not match its checksum" % name)
        return json.loads(data.tobytes())

    def group_document(self, path):
        if self._groups is None:
            self._groups = self.json(STATE)
        if path not in self._groups:
            raise self.problem("damaged: /%s has no entry for %s" % (STATE, path))
        return self._groups[path]

    def damaged(self) -> list:
        """The datasets whose bytes do not match their checksums (for a damage message)."""
        bad = []
        for name in (n for n in ("meta", STATE) if n in self.h5):
            try:
                self.json(name)
            except FileProblem:
                bad.append("dataset /" + name)
        self._damaged_in("run", bad)
        return bad

    def _damaged_in(self, path, bad):
        try:
            document = self.group_document(path)
        except FileProblem:
            return
        for name in document["arrays"]:
            try:
                self.array("%s/%s" % (path, name))
            except FileProblem:
                bad.append(self.place("%s/%s" % (path, name)))
        for name in document["groups"]:
            self._damaged_in("%s/%s" % (path, name), bad)

    def array(self, path):
        if path not in self._arrays:
            group, _, name = path.rpartition("/")
            entry = self.group_document(group)["arrays"][name]
            shape = tuple(entry["shape"])
            out = aligned_zeros(shape, _dtype_of(entry["dtype"], entry["descr"]))
            flat = out.reshape(-1) if out.ndim else out.reshape(1)
            rows = entry["rows"]
            stored = out[:rows] if out.ndim else flat  # the rows after them stay zero
            if "hex" in entry:
                stored.reshape(-1).view(np.uint8)[:] = np.frombuffer(bytes.fromhex(entry["hex"]), np.uint8)
            elif stored.size and "offset" in entry:
                self._read_data(path, entry["offset"], _bytes_of(stored))
            elif stored.size:  # format version 1: a dataset per array
                if path not in self.h5 or self.h5[path].shape != stored.shape:
                    raise self.problem("damaged: dataset /%s is missing or has another shape" % path)
                self.h5[path].read_direct(stored)
            if checksum(stored) != entry["checksum"]:
                raise self.problem("damaged: %s does not match its checksum" % self.place(path))
            self._arrays[path] = out
        return self._arrays[path]

    def _read_data(self, path, offset, out) -> None:
        data = self.h5.get(DATA)
        if data is None or data.ndim != 1 or not 0 <= offset <= data.shape[0] - out.shape[0]:
            raise self.problem("damaged: %s lies outside dataset /%s" % (self.place(path), DATA))
        data.read_direct(out, source_sel=np.s_[offset:offset + out.shape[0]])

    def place(self, path) -> str:
        """Where the array `path` of the state tree is stored (for messages)."""
        group, _, name = path.rpartition("/")
        entry = self.group_document(group)["arrays"].get(name, {})
        if "hex" in entry:
            return "array %s in /%s" % (path, STATE)
        if "offset" in entry:
            return "array %s in dataset /%s" % (path, DATA)
        return "dataset /%s" % path  # (format version 1)

    def view(self, spec):
        owner = self.array(spec["__view__"])
        return np.ndarray(tuple(spec["shape"]), _dtype_of(spec["dtype"], spec["descr"]),
                          buffer=owner, offset=spec["offset"], strides=tuple(spec["strides"]))

    def values(self, path, names, templates) -> dict:
        return {name: self.value(path, name, templates.get(name), "run." + name) for name in names}

    def value(self, path, name, template=None, label=""):
        """The value `name` of the group at `path`; `template` is the running code's current
        value there (None if unknown)."""
        document = self.group_document(path)
        label = label or ("%s/%s" % (path, name)).replace("/", ".")
        if name in document["fields"]:
            value = document["fields"][name]
            return self.view(value) if isinstance(value, dict) and "__view__" in value else from_json(value)
        if name in document["arrays"]:
            return self.array("%s/%s" % (path, name))
        if name in document["groups"]:
            return self.group("%s/%s" % (path, name), template, label)
        raise self.problem("lacks %s, which this pygadget2 needs (the file was written by a "
                           "version without it)" % label)

    def group(self, path, template=None, label=""):
        document = self.group_document(path)
        kind, cls_name = document["kind"], document["class"]
        if kind == "dict":
            keys = from_json(document["fields"]["__keys__"])
            return {key: self.value(path, "k%d" % k, None, "%s[%r]" % (label, key))
                    for k, key in enumerate(keys)}
        if kind in ("list", "tuple"):
            count = len(document["fields"]) + len(document["arrays"]) + len(document["groups"])
            items = [self.value(path, str(k), None, "%s[%d]" % (label, k)) for k in range(count)]
            return items if kind == "list" else tuple(items)
        cls = self._resolve(cls_name, label)
        names = list(document["fields"]) + list(document["arrays"]) + list(document["groups"])
        values = {}
        for name in self._required(cls, template, names):
            sub = getattr(template, name, None) if template is not None else None
            values[name] = self.value(path, name, sub, "%s.%s" % (label, name))
        if kind == "namedtuple":
            return cls(**values)
        if dataclasses.is_dataclass(cls):
            saved = {f.name for f in saved_fields(cls)}
            values.update({f.name: _default(f) for f in dataclasses.fields(cls) if f.name not in saved})
        obj = cls.__new__(cls)
        for name, value in values.items():
            object.__setattr__(obj, name, value)
        return obj

    @staticmethod
    def _required(cls, template, names):
        if dataclasses.is_dataclass(cls):
            return [f.name for f in saved_fields(cls)]
        if hasattr(cls, "_fields"):
            return list(cls._fields)
        if template is not None and hasattr(template, "__dict__"):
            return list(vars(template))
        return names

    def _resolve(self, name, label):
        module_name, _, qualname = name.rpartition(".")
        while module_name and module_name.split(".")[0] == "pygadget2":
            try:
                obj = importlib.import_module(module_name)
                for part in qualname.split("."):
                    obj = getattr(obj, part)
                if isinstance(obj, type):
                    return obj
                break
            except ImportError:
                module_name, _, head = module_name.rpartition(".")
                qualname = head + "." + qualname
            except AttributeError:
                break
        raise self.problem("%s is a %s, which this pygadget2 does not have" % (label, name))
