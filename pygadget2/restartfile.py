"""The restart-file format of pygadget2, version 1 (GADGET-2's `restart.c` writes the same
content as raw memory images; spec: formats.md §7.  The layout is documented in
docs/RESTART_FORMAT.md).

One HDF5 file per rank, written through h5py, with a 1024-byte user block in front:

* the user block holds a line `pygadget2 restart file`, then one JSON object: the format
  version, the byte length of the file and the CRC-32 of every byte after the user block, and a
  summary (run id, checkpoint number, rank, rank count, time, step) that lets the reader pick a
  consistent set of files without opening them with HDF5.  A flipped byte anywhere or a
  truncated file is therefore detected before anything is read;
* `/meta`, `/options`, `/parameters`, `/logs` are JSON documents (uint8 datasets);
* `/run/<field>` is the saved run state, one entry per field of the run object, written by
  introspection: a numpy array becomes a dataset, a dataclass (or another pygadget2 object) a
  group with its class name, numbers, strings, bytes and small lists/dicts go into the group's
  JSON document `__fields__`.  So a field added to `Particles`, `TimeState`, ... later is saved
  without a change here; a file that lacks a field the running code's dataclass has is refused
  by name.

Every dataset carries the CRC-32 of its bytes (attribute `crc32`), checked when it is read.
Arrays that are views of another saved array (the tree's node buffer and its float/int views)
are stored once and restored as the same views; large arrays are stored without their trailing
all-zero rows (tree buffers allocated for MaxNodes), with the full row count in `rows`.
Nothing is pickled: classes are named, looked up in the pygadget2 package and filled field by
field.
"""

import dataclasses
import importlib
import json
import os
import zlib

import numpy as np

FORMAT = "pygadget2 restart file"
VERSION = 1
USERBLOCK_SIZE = 1024
MAGIC = (FORMAT + "\n").encode()
ALIGN = 64  # restored arrays start on a cache line, as the tree's node buffer does
TRIM_MIN_BYTES = 1 << 16  # arrays at least this large are stored without trailing zero rows
_CHUNK = 1 << 22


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


def _children(value):
    """(kind, class name, {name: child}) of a container value."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return "object", class_name(type(value)), {f.name: getattr(value, f.name)
                                                   for f in dataclasses.fields(value)}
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
# writing
# --------------------------------------------------------------------------------------------

def stored_rows(array) -> int:
    """The rows to store: all but the trailing rows whose bytes are all zero (large arrays)."""
    if array.ndim == 0 or array.nbytes < TRIM_MIN_BYTES or not array.flags.c_contiguous:
        return array.shape[0] if array.ndim else 0
    rows = array.reshape(array.shape[0], -1).view(np.uint8)
    end = array.shape[0]
    block = max(1, (1 << 20) // max(rows.shape[1], 1))
    while end > 0:
        start = max(0, end - block)
        nonzero = np.flatnonzero(rows[start:end].any(axis=1))
        if nonzero.size:
            return start + int(nonzero[-1]) + 1
        end = start
    return 0


def crc32(array) -> int:
    data = np.ascontiguousarray(array)
    return zlib.crc32(data.reshape(-1).view(np.uint8)) if data.size else 0


def write_json(h5, name, document) -> None:
    data = np.frombuffer(json_bytes(document), np.uint8)
    dataset = h5.create_dataset(name, data=data)
    dataset.attrs["crc32"] = crc32(data)


def write_array(h5, name, array) -> None:
    data = array[:stored_rows(array)] if array.ndim else np.array(array, order="C")
    dataset = h5.create_dataset(name, data=np.ascontiguousarray(data) if array.ndim else data)
    dataset.attrs["crc32"] = crc32(data)
    dataset.attrs["dtype"] = array.dtype.str
    dataset.attrs["descr"] = _descr(array.dtype)
    dataset.attrs["rows"] = array.shape[0] if array.ndim else -1


def write_tree(h5, tree: Group) -> None:
    """Write the state tree under `/run` (views resolved across the whole tree)."""
    views = find_views(list(walk_arrays(tree)))
    _write_group(h5.create_group("run"), tree, "run", views)


def _write_group(h5group, group: Group, prefix, views) -> None:
    h5group.attrs["kind"] = group.kind
    h5group.attrs["class"] = group.cls
    fields = dict(group.fields)
    for name, array in group.arrays.items():
        path = "%s/%s" % (prefix, name)
        if path in views:
            owner, offset = views[path]
            fields[name] = view_spec(array, owner, offset)
        else:
            write_array(h5group, name, array)
    write_json(h5group, "__fields__", fields)
    for name, child in group.groups.items():
        _write_group(h5group.create_group(name), child, "%s/%s" % (prefix, name), views)


def seal(path, summary: dict) -> None:
    """Write the user block of the closed HDF5 file `path`: the magic line and a JSON object
    with `summary`, the format version, the file length and the CRC-32 of the HDF5 part."""
    size = os.path.getsize(path)
    crc = 0
    with open(path, "r+b") as handle:
        handle.seek(USERBLOCK_SIZE)
        while True:
            chunk = handle.read(_CHUNK)
            if not chunk:
                break
            crc = zlib.crc32(chunk, crc)
        block = dict(summary, format=FORMAT, version=VERSION, bytes=size, crc32=crc)
        text = MAGIC + json_bytes(block) + b"\n"
        if len(text) > USERBLOCK_SIZE:
            raise StateError("restart file summary longer than the user block (%d bytes)" % len(text))
        handle.seek(0)
        handle.write(text.ljust(USERBLOCK_SIZE, b" "))
        handle.flush()
        os.fsync(handle.fileno())


def check_values(values: dict) -> None:
    """StateError if `values` (name -> value) could not be written."""
    find_views(list(walk_arrays(build_tree(values))))


def write_file(path, documents: dict, values: dict, summary: dict) -> None:
    """Write a restart file: the JSON `documents` (name -> document), the state `values`
    under /run, and the user block with `summary`."""
    import h5py

    tree = build_tree(values)
    with h5py.File(path, "w", userblock_size=USERBLOCK_SIZE) as h5:
        for name, document in documents.items():
            write_json(h5, name, document)
        write_tree(h5, tree)
    seal(path, summary)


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
        fields = reader.fields("run")
        return {name: reader.value("run", name, fields, templates.get(name), "run." + name)
                for name in names}


def read_summary(path, verify=True) -> dict:
    """The user-block summary of restart file `path`, after checking the magic line, the
    format version, the length and (verify) the CRC-32 of the whole HDF5 part; FileProblem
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
            if verify:
                crc = 0
                while True:
                    chunk = handle.read(_CHUNK)
                    if not chunk:
                        break
                    crc = zlib.crc32(chunk, crc)
                if crc != summary.get("crc32"):
                    raise FileProblem(path, "damaged: its checksum does not match (%s)"
                                      % _damage_location(path))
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
    import h5py

    try:
        with h5py.File(path, "r") as h5:
            bad = []

            def visit(name, obj):
                if isinstance(obj, h5py.Dataset) and "crc32" in obj.attrs:
                    if crc32(obj[()]) != int(obj.attrs["crc32"]):
                        bad.append(name)

            h5.visititems(visit)
    except Exception as exc:  # noqa: BLE001 -- any HDF5 failure is part of the diagnosis
        return "HDF5 cannot read it: %s" % str(exc).split("\n")[0]
    if bad:
        return "dataset%s %s" % ("s" if len(bad) > 1 else "", ", ".join("/" + b for b in bad))
    return "outside the datasets"


def aligned_empty(shape, dtype):
    dtype = np.dtype(dtype)
    nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    raw = np.zeros(nbytes + ALIGN, np.uint8)
    start = (-raw.ctypes.data) % ALIGN
    return raw[start:start + nbytes].view(dtype).reshape(shape)


class Reader:
    """Restores values from an open restart file (h5py.File), checking every dataset's CRC-32."""

    def __init__(self, h5, path):
        self.h5 = h5
        self.path = path
        self._arrays = {}

    def problem(self, reason):
        return FileProblem(self.path, reason)

    def json(self, name):
        data = self._dataset_bytes(name)
        return json.loads(data.tobytes())

    def _dataset_bytes(self, name):
        if name not in self.h5:
            raise self.problem("lacks /%s" % name)
        dataset = self.h5[name]
        data = dataset[()]
        if crc32(data) != int(dataset.attrs["crc32"]):
            raise self.problem("damaged: dataset /%s does not match its checksum" % name)
        return data

    def array(self, path):
        if path not in self._arrays:
            dataset = self.h5[path]
            rows = int(dataset.attrs["rows"])
            dtype = _dtype_of(dataset.attrs["dtype"], dataset.attrs["descr"])
            if rows < 0:
                out = aligned_empty((), dtype)
                out[()] = dataset[()]
                stored = out
            else:
                out = aligned_empty((rows,) + dataset.shape[1:], dtype)
                stored = out[:dataset.shape[0]]
                out[dataset.shape[0]:] = 0
                if stored.size:
                    dataset.read_direct(stored)
            if crc32(stored) != int(dataset.attrs["crc32"]):
                raise self.problem("damaged: dataset /%s does not match its checksum" % path)
            self._arrays[path] = out
        return self._arrays[path]

    def view(self, spec):
        owner = self.array(spec["__view__"])
        return np.ndarray(tuple(spec["shape"]), _dtype_of(spec["dtype"], spec["descr"]),
                          buffer=owner, offset=spec["offset"], strides=tuple(spec["strides"]))

    def fields(self, path):
        return self.json(path + "/__fields__")

    def value(self, path, name, fields, template=None, label=""):
        """The value `name` of the group at `path` (`fields` its JSON document); `template`
        is the running code's current value there (None if unknown)."""
        child = "%s/%s" % (path, name)
        if name in fields:
            value = fields[name]
            return self.view(value) if isinstance(value, dict) and "__view__" in value else from_json(value)
        if child not in self.h5:
            raise self.problem("lacks %s, which this pygadget2 needs (the file was written by a "
                               "version without it)" % (label or child.replace("/", ".")))
        import h5py

        if isinstance(self.h5[child], h5py.Dataset):
            return self.array(child)
        return self.group(child, template, label or child.replace("/", "."))

    def group(self, path, template=None, label=""):
        attrs = self.h5[path].attrs
        kind, cls_name = str(attrs["kind"]), str(attrs["class"])
        fields = self.fields(path)
        names = [n for n in self.h5[path] if n != "__fields__"] + [n for n in fields if n != "__keys__"]
        if kind == "dict":
            keys = from_json(fields["__keys__"])
            return {key: self.value(path, "k%d" % k, fields, None, "%s[%r]" % (label, key))
                    for k, key in enumerate(keys)}
        if kind in ("list", "tuple"):
            items = [self.value(path, str(k), fields, None, "%s[%d]" % (label, k))
                     for k in range(len(names))]
            return items if kind == "list" else tuple(items)
        cls = self._resolve(cls_name, label)
        wanted = self._required(cls, template, names)
        values = {}
        for name in wanted:
            sub = getattr(template, name, None) if template is not None else None
            values[name] = self.value(path, name, fields, sub, "%s.%s" % (label, name))
        if kind == "namedtuple":
            return cls(**values)
        obj = cls.__new__(cls)
        for name, value in values.items():
            object.__setattr__(obj, name, value)
        return obj

    def _required(self, cls, template, names):
        if dataclasses.is_dataclass(cls):
            return [f.name for f in dataclasses.fields(cls)]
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
