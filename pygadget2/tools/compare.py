"""`pygadget2-compare A B`: compare two snapshots, or two OutputDirs, e.g. a pygadget2 run against
GADGET-2's reference run (spec: formats.md §1–§5 for snapshots, logs.md §2–§5 for the logs).

Snapshots: particles are matched by ID (so particle order does not matter); for every block
present in both (POS VEL MASS U RHO HSML POT ACCE ENDT TSTP; MASS from the MASS block or the
mass table) the report gives max / median of |Δ| and of |Δ|/|a| (vectors: Euclidean norms) and
the number of particles above the tolerance |Δ| > atol + rtol·|a|.  Header fields are compared
too, every field of every file (counts and totals with their high words, num_files, mass table,
time, redshift, box, cosmology, flags, bytes 192–255).  An ID that occurs several times is
matched in file order and reported; NaN equals NaN at the same place.  Unknown blocks are
compared byte for byte; trailing bytes after the last block are named, not judged.

OutputDirs: every snapshot (set) present in either directory, plus energy.txt, info.txt,
timings.txt and cpu.txt line by line: numbers (anything that parses as a C float, including
`-nan`) are compared as numbers with the log tolerance, the rest as text.  Wall-clock numbers in
timings.txt and cpu.txt are shown but not judged unless `--strict-timings`.

Python API for tests: :func:`compare_snapshots`, :func:`compare_logs`, :func:`compare_dirs`;
each returns a report with `.ok` and `.format()`.  Exit status: 0 within tolerance, 1 above,
2 on unreadable input.
"""

import argparse
import math
import os
import re
import sys
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .. import snapformat as sf

FIELDS = ["POS", "VEL", "MASS", "U", "RHO", "HSML", "POT", "ACCE", "ENDT", "TSTP"]
LOG_FILES = ["energy.txt", "info.txt", "timings.txt", "cpu.txt"]
TIMING_LOGS = {"timings.txt", "cpu.txt"}


@dataclass
class Tolerance:
    rtol: float = 0.0
    atol: float = 0.0

    def __str__(self):
        return "%g/%g" % (self.rtol, self.atol)


@dataclass
class FieldDiff:
    """Differences of one field over the particles matched by ID."""

    name: str
    n: int
    max_abs: float
    median_abs: float
    max_rel: float
    median_rel: float
    n_over: int
    tol: Tolerance
    worst_id: Optional[int] = None

    @property
    def ok(self):
        return self.n_over == 0


@dataclass
class SnapshotComparison:
    a: str
    b: str
    n_a: int = 0
    n_b: int = 0
    n_matched: int = 0
    only_a: int = 0
    only_b: int = 0
    type_mismatch: int = 0
    duplicates_a: int = 0  # particles whose ID occurred before in A (matched in file order)
    duplicates_b: int = 0
    header: list = field(default_factory=list)  # (field, value A, value B)
    fields: list = field(default_factory=list)  # FieldDiff
    missing: list = field(default_factory=list)  # (field, "A"|"B") present in only one
    extra: list = field(default_factory=list)  # unknown blocks that differ (text)
    notes: list = field(default_factory=list)  # trailing bytes, not judged (text)

    @property
    def duplicate_ids(self):
        return self.duplicates_a + self.duplicates_b

    def field(self, name) -> Optional[FieldDiff]:
        return next((f for f in self.fields if f.name == name), None)

    @property
    def ok(self):
        return (not self.header and self.only_a == 0 and self.only_b == 0 and self.type_mismatch == 0
                and not self.missing and not self.extra and all(f.ok for f in self.fields))

    def format(self) -> str:
        out = ["snapshot A: %s  (%d particles)" % (self.a, self.n_a),
               "snapshot B: %s  (%d particles)" % (self.b, self.n_b)]
        if self.header:
            out.append("header: %d field(s) differ" % len(self.header))
            for name, va, vb in self.header:
                out.append("  %-24s A=%s  B=%s" % (name, va, vb))
        else:
            out.append("header: identical")
        out.append("particles: %d matched by ID, %d only in A, %d only in B, %d with another type"
                   % (self.n_matched, self.only_a, self.only_b, self.type_mismatch))
        if self.duplicate_ids:
            out.append("duplicate IDs: %d particle(s) in A and %d in B repeat an earlier ID; "
                       "repeats are matched in file order" % (self.duplicates_a, self.duplicates_b))
        for name, side in self.missing:
            out.append("block %s only in %s" % (name, side))
        out += self.extra + ["note: %s (not compared)" % note for note in self.notes]
        if self.fields:
            out.append("%-5s %8s %11s %11s %11s %11s %13s %7s  %s" % (
                "field", "n", "max|d|", "median|d|", "max rel", "median rel", "rtol/atol", "over", "status"))
            for f in self.fields:
                out.append("%-5s %8d %11.4g %11.4g %11.4g %11.4g %13s %7d  %s%s" % (
                    f.name, f.n, f.max_abs, f.median_abs, f.max_rel, f.median_rel, f.tol, f.n_over,
                    "ok" if f.ok else "FAIL", "" if f.ok or f.worst_id is None else " (worst ID %d)" % f.worst_id))
        out.append("RESULT: %s" % ("OK" if self.ok else "DIFFERENT"))
        return "\n".join(out)


def _as_snapshot(x):
    return x if isinstance(x, sf.Snapshot) else sf.read_snapshot(x)


def _present_types(snap):
    return [t for t in range(sf.NTYPES) if snap.npart[t] > 0]


def _particles(snap):
    """(ids as uint64, types) of all particles: types in order, file order within a type."""
    types = _present_types(snap)
    if not types:
        return np.zeros(0, np.uint64), np.zeros(0, np.int8)
    ids = np.concatenate([np.asarray(snap.get("ID", t)).astype(np.uint64) for t in types])
    return ids, np.concatenate([np.full(snap.npart[t], t, np.int8) for t in types])


def _values(snap, name):
    """(float64 values aligned with :func:`_particles`, mask of the particles that have them),
    or None when no type has block `name`; MASS comes from the MASS block or the mass table."""
    ncomp = sf.BLOCK_BY_NAME[name].ncomp
    values, has = [], []
    for t in _present_types(snap):
        v = snap.masses(t) if name == "MASS" else snap.get(name, t)
        n = snap.npart[t]
        has.append(np.full(n, v is not None))
        values.append(np.asarray(v, np.float64) if v is not None
                      else np.full((n, 3) if ncomp == 3 else n, np.nan))
    if not any(h.any() for h in has):
        return None
    return np.concatenate(values), np.concatenate(has)


def occurrences(ids):
    """For each element, how many earlier elements carry the same ID (0 for its first one)."""
    order = np.argsort(ids, kind="stable")
    ranked = ids[order]
    index = np.arange(len(ids))
    starts = np.ones(len(ids), bool)
    starts[1:] = ranked[1:] != ranked[:-1]
    first = np.maximum.accumulate(np.where(starts, index, 0)) if len(ids) else index
    result = np.empty(len(ids), np.int64)
    result[order] = index - first
    return result


def match_ids(ids_a, ids_b):
    """(ia, ib): the k-th particle with a given ID in A paired with the k-th with it in B."""
    occ_a, occ_b = occurrences(ids_a), occurrences(ids_b)
    _, dense = np.unique(np.concatenate([ids_a, ids_b]), return_inverse=True)
    width = int(max(occ_a.max(initial=0), occ_b.max(initial=0))) + 1
    key = dense.astype(np.int64) * width + np.concatenate([occ_a, occ_b])
    _, ia, ib = np.intersect1d(key[:len(ids_a)], key[len(ids_a):], assume_unique=True, return_indices=True)
    return ia, ib


def _header_records(snap):
    return [np.frombuffer(raw, sf.header_dtype(snap.byteorder), 1)[0] for raw in snap.file_headers]


def _header_diffs(a, b, rtol):
    """Every header field: file by file when both have as many files, else the first files'
    headers with the per-file counts replaced by their sums over the files."""
    ha, hb = _header_records(a), _header_records(b)
    hdf5 = a.format == 3 or b.format == 3  # HDF5 keeps only 20 of the 60 fill bytes
    if len(ha) == len(hb):
        pairs = [(k, x, y) for k, (x, y) in enumerate(zip(ha, hb))]
        checks = []
    else:
        pairs = [(0, ha[0], hb[0])]
        checks = [("npart (all files)", a.npart, b.npart)]
    for filenr, xa, xb in pairs:
        suffix = " (file %d)" % filenr if len(pairs) > 1 else ""
        for name, _code, _count in sf.HEADER_FIELDS:
            if name == "npart" and len(ha) != len(hb):
                continue
            va, vb = xa[name], xb[name]
            if name == "fill":
                va, vb = bytes(va).hex(), bytes(vb).hex()
                if hdf5:
                    va, vb = va[:40], vb[:40]
            checks.append((name + suffix, va, vb))
    return [(name, _show(va), _show(vb)) for name, va, vb in checks if not _same_value(va, vb, rtol)]


def _same_value(va, vb, rtol):
    if isinstance(va, str):
        return va == vb
    xa, xb = np.asarray(va, np.float64), np.asarray(vb, np.float64)
    return bool(np.all((xa == xb) | (np.isnan(xa) & np.isnan(xb)) | (np.abs(xa - xb) <= rtol * np.abs(xa))))


def _show(value):
    if isinstance(value, (list, np.ndarray)) and np.ndim(value) > 0:
        return "[" + " ".join(_show(v) for v in np.asarray(value).tolist()) + "]"
    if hasattr(value, "item"):
        value = value.item()
    return repr(value) if isinstance(value, float) else str(value)


def _extra_diffs(sa, sb):
    """(differences of the unknown blocks, notes on trailing bytes) of two snapshots."""
    blocks_a = [e for e in sa.extra if e.raw is not None]
    blocks_b = [e for e in sb.extra if e.raw is not None]
    diffs = []
    for k in range(max(len(blocks_a), len(blocks_b))):
        if k >= len(blocks_a) or k >= len(blocks_b):
            item, side = (blocks_a[k], "A") if k < len(blocks_a) else (blocks_b[k], "B")
            diffs.append("%s only in %s" % (item.describe(), side))
            continue
        x, y = blocks_a[k], blocks_b[k]
        labels_differ = x.info.label and y.info.label and x.info.label != y.info.label
        if x.raw != y.raw or labels_differ:
            diffs.append("unknown blocks differ: A %s, B %s" % (x.describe(), y.describe()))
    notes = ["%s: %s" % (side, e.describe()) for side, snap in (("A", sa), ("B", sb))
             for e in snap.extra if e.raw is None]
    return diffs, notes


def compare_snapshots(a, b, rtol=0.0, atol=0.0, tolerances=None, header_rtol=0.0) -> SnapshotComparison:
    """Compare snapshot `a` with `b` (paths or :class:`~pygadget2.snapformat.Snapshot`).

    `tolerances` maps a field name to a :class:`Tolerance` (or an (rtol, atol) pair) overriding
    the global `rtol`/`atol`.  Relative differences are |Δ|/|a|, a's value as the reference.
    Particles are matched by ID; an ID that occurs several times is matched in file order
    (its k-th particle in A with its k-th in B).  NaN equals NaN at the same place.
    """
    tolerances = dict(tolerances or {})
    sa, sb = _as_snapshot(a), _as_snapshot(b)
    rep = SnapshotComparison(str(a if not isinstance(a, sf.Snapshot) else sa.paths[0] if sa.paths else "A"),
                             str(b if not isinstance(b, sf.Snapshot) else sb.paths[0] if sb.paths else "B"),
                             n_a=sum(sa.npart), n_b=sum(sb.npart))
    rep.header = _header_diffs(sa, sb, header_rtol)
    rep.extra, rep.notes = _extra_diffs(sa, sb)
    (ids_a, types_a), (ids_b, types_b) = _particles(sa), _particles(sb)
    ia, ib = match_ids(ids_a, ids_b)
    rep.duplicates_a = int(np.count_nonzero(occurrences(ids_a)))
    rep.duplicates_b = int(np.count_nonzero(occurrences(ids_b)))
    rep.n_matched = len(ia)
    rep.only_a = len(ids_a) - len(ia)
    rep.only_b = len(ids_b) - len(ib)
    rep.type_mismatch = int(np.count_nonzero(types_a[ia] != types_b[ib]))
    for name in FIELDS:
        va, vb = _values(sa, name), _values(sb, name)
        if (va is None) != (vb is None):
            rep.missing.append((name, "A" if va is not None else "B"))
            continue
        if va is None:
            continue
        tol = tolerances.get(name, Tolerance(rtol, atol))
        if not isinstance(tol, Tolerance):
            tol = Tolerance(*tol)
        rep.fields.append(_field_diff(name, va, vb, ia, ib, ids_a, tol))
    return rep


def _field_diff(name, va, vb, ia, ib, ids_a, tol):
    """Differences of one field over the matched particles that have it on both sides."""
    valid = va[1][ia] & vb[1][ib]
    x, y, ids = va[0][ia][valid], vb[0][ib][valid], ids_a[ia][valid]
    equal = (x == y) | (np.isnan(x) & np.isnan(y))
    if x.ndim == 2:
        same = np.all(equal, axis=1)
        with np.errstate(invalid="ignore"):
            d = np.sqrt(np.sum((y - x) ** 2, axis=1))
        ref = np.sqrt(np.sum(x ** 2, axis=1))
    else:
        same = equal
        with np.errstate(invalid="ignore"):
            d = np.abs(y - x)
        ref = np.abs(x)
    d = np.where(same, 0.0, np.where(np.isnan(d), np.inf, d))
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(d == 0, 0.0, d / ref)
        over = ~same & ~(d <= tol.atol + tol.rtol * ref)
    n = len(d)
    if n == 0:
        return FieldDiff(name, 0, 0.0, 0.0, 0.0, 0.0, 0, tol, None)
    return FieldDiff(name, n, float(np.max(d)), float(np.median(d)), float(np.nanmax(rel)),
                     float(np.nanmedian(rel)), int(np.count_nonzero(over)), tol, int(ids[np.argmax(d)]))


# --- logs ----------------------------------------------------------------------------------
NUMBER = re.compile(r"([-+]?(?:nan|inf)|[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)")


def split_tokens(line: str):
    """(text skeleton, numbers): numbers replaced by '#', whitespace runs normalised."""
    parts = NUMBER.split(line.strip())
    text, numbers = [], []
    for i, part in enumerate(parts):
        if i % 2:
            numbers.append(float(part))
            text.append("#")
        else:
            text.append(re.sub(r"\s+", " ", part))
    return "".join(text), numbers


@dataclass
class LogComparison:
    a: str
    b: str
    lines_a: int = 0
    lines_b: int = 0
    text_diffs: int = 0
    number_diffs: int = 0  # numbers over tolerance (judged)
    max_abs: float = 0.0
    max_rel: float = 0.0
    judged: bool = True
    examples: list = field(default_factory=list)  # (line number, line A, line B)
    tol: Tolerance = field(default_factory=Tolerance)

    @property
    def ok(self):
        return self.lines_a == self.lines_b and self.text_diffs == 0 and (self.number_diffs == 0 or not self.judged)

    def format(self) -> str:
        status = "OK" if self.ok else "DIFFERENT"
        note = "" if self.judged else " (numbers not judged: wall-clock times)"
        out = ["log %s: %d/%d lines, %d text differences, %d numbers over rtol/atol %s, max|d| %.4g, max rel %.4g: %s%s"
               % (os.path.basename(self.a), self.lines_a, self.lines_b, self.text_diffs, self.number_diffs,
                  self.tol, self.max_abs, self.max_rel, status, note)]
        for lineno, la, lb in self.examples:
            out.append("  line %d:\n    A: %s\n    B: %s" % (lineno, la.rstrip("\n"), lb.rstrip("\n")))
        return "\n".join(out)


def compare_logs(a, b, rtol=0.0, atol=0.0, judge_numbers=True, max_examples=5) -> LogComparison:
    """Compare two log files line by line: numbers as numbers (|Δ| <= atol + rtol·|a|), text exactly."""
    with open(a) as fa, open(b) as fb:
        la, lb = fa.readlines(), fb.readlines()
    rep = LogComparison(str(a), str(b), len(la), len(lb), judged=judge_numbers, tol=Tolerance(rtol, atol))
    for i, (x, y) in enumerate(zip(la, lb)):
        tx, nx = split_tokens(x)
        ty, ny = split_tokens(y)
        bad = tx != ty or len(nx) != len(ny)
        if bad:
            rep.text_diffs += 1
        over = False
        for u, v in zip(nx, ny):
            if u == v or (math.isnan(u) and math.isnan(v)):
                continue
            d = abs(u - v)
            if math.isnan(d):
                d = math.inf
            rep.max_abs = max(rep.max_abs, d)
            rep.max_rel = max(rep.max_rel, d / abs(u) if u != 0 else math.inf)
            if not d <= atol + rtol * abs(u):
                rep.number_diffs += 1
                over = True
        if (bad or (over and judge_numbers)) and len(rep.examples) < max_examples:
            rep.examples.append((i + 1, x, y))
    return rep


# --- directories -----------------------------------------------------------------------------
@dataclass
class DirComparison:
    a: str
    b: str
    snapshots: list = field(default_factory=list)  # (name, SnapshotComparison or None)
    logs: list = field(default_factory=list)  # (name, LogComparison or None)
    missing: list = field(default_factory=list)  # (name, "A"|"B")

    @property
    def ok(self):
        return (not self.missing and all(r is not None and r.ok for _, r in self.snapshots)
                and all(r is not None and r.ok for _, r in self.logs))

    def format(self) -> str:
        out = ["output A: %s" % self.a, "output B: %s" % self.b]
        for name, side in self.missing:
            out.append("%s only in %s" % (name, side))
        out.append("")
        out.append("%-28s %s" % ("snapshot", "result (worst field: max rel)"))
        for name, rep in self.snapshots:
            worst = max(rep.fields, key=lambda f: (not f.ok, f.max_rel), default=None)
            summary = "OK" if rep.ok else "DIFFERENT"
            if worst is not None:
                summary += "  (%s: max rel %.3g, max|d| %.3g)" % (worst.name, worst.max_rel, worst.max_abs)
            out.append("%-28s %s" % (name, summary))
        for name, rep in self.snapshots:
            if not rep.ok:
                out += ["", rep.format()]
        out.append("")
        for name, rep in self.logs:
            out.append(rep.format())
        out.append("")
        out.append("RESULT: %s" % ("OK" if self.ok else "DIFFERENT"))
        return "\n".join(out)


def snapshot_sets(directory):
    """Base names of the snapshot (sets) in a directory: `snapshot_000`, `snapshot_001.hdf5` -> base."""
    names = set()
    for entry in os.listdir(directory):
        if entry.startswith("."):
            continue
        m = re.match(r"^(.*_\d{3,})(\.\d+)?(\.hdf5)?$", entry)
        if m and os.path.isfile(os.path.join(directory, entry)):
            names.add(m.group(1))
    return sorted(names)


def compare_dirs(a, b, rtol=0.0, atol=0.0, tolerances=None, log_rtol=0.0, log_atol=0.0,
                 strict_timings=False, header_rtol=0.0, logs=LOG_FILES) -> DirComparison:
    rep = DirComparison(str(a), str(b))
    sa, sb = snapshot_sets(a), snapshot_sets(b)
    for name in sorted(set(sa) | set(sb)):
        if name not in sa or name not in sb:
            rep.missing.append((name, "A" if name in sa else "B"))
            continue
        rep.snapshots.append((name, compare_snapshots(os.path.join(a, name), os.path.join(b, name),
                                                      rtol, atol, tolerances, header_rtol)))
    for name in logs:
        pa, pb = os.path.join(a, name), os.path.join(b, name)
        if not (os.path.exists(pa) and os.path.exists(pb)):
            if os.path.exists(pa) or os.path.exists(pb):
                rep.missing.append((name, "A" if os.path.exists(pa) else "B"))
            continue
        judge = strict_timings or name not in TIMING_LOGS
        rep.logs.append((name, compare_logs(pa, pb, log_rtol, log_atol, judge)))
    return rep


def _parse_tol(text):
    try:
        name, values = text.split("=", 1)
        parts = [float(v) for v in values.split(",")]
        return name.upper(), Tolerance(parts[0], parts[1] if len(parts) > 1 else 0.0)
    except ValueError:
        raise argparse.ArgumentTypeError("expected FIELD=RTOL[,ATOL], e.g. POS=1e-6,1e-9: %r" % text)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="pygadget2-compare", description=__doc__.split("\n\n")[0])
    parser.add_argument("a", help="snapshot (file, member or base name of a set) or OutputDir")
    parser.add_argument("b", help="the same kind as A")
    parser.add_argument("--rtol", type=float, default=0.0, help="relative tolerance of every field (default 0)")
    parser.add_argument("--atol", type=float, default=0.0, help="absolute tolerance of every field (default 0)")
    parser.add_argument("--tol", type=_parse_tol, action="append", default=[], metavar="FIELD=RTOL[,ATOL]",
                        help="per-field tolerance, repeatable (fields: %s)" % " ".join(FIELDS))
    parser.add_argument("--header-rtol", type=float, default=0.0, help="relative tolerance of header numbers")
    parser.add_argument("--log-rtol", type=float, default=0.0, help="relative tolerance of numbers in the logs")
    parser.add_argument("--log-atol", type=float, default=0.0, help="absolute tolerance of numbers in the logs")
    parser.add_argument("--strict-timings", action="store_true",
                        help="also judge the numbers of timings.txt and cpu.txt (wall-clock times)")
    parser.add_argument("--plot", metavar="PNG",
                        help="two OutputDirs: also draw A against B (energies, their difference, the "
                             "snapshots' differences per field; needs the 'plots' extra)")
    args = parser.parse_args(argv)
    if args.plot and not (os.path.isdir(args.a) and os.path.isdir(args.b)):
        parser.error("--plot compares two runs: A and B must be OutputDirs")
    tolerances = dict(args.tol)
    try:
        if os.path.isdir(args.a) and os.path.isdir(args.b):
            rep = compare_dirs(args.a, args.b, args.rtol, args.atol, tolerances, args.log_rtol, args.log_atol,
                               args.strict_timings, args.header_rtol)
        else:
            rep = compare_snapshots(args.a, args.b, args.rtol, args.atol, tolerances, args.header_rtol)
    except (sf.SnapshotFormatError, OSError) as err:
        print("pygadget2-compare: %s" % err, file=sys.stderr)
        return 2
    print(rep.format())
    if args.plot:
        from .plots.compare_runs import compare_runs

        compare_runs(args.a, args.b, args.plot, labels=(args.a, args.b))
        print("picture: %s" % args.plot)
    return 0 if rep.ok else 1


if __name__ == "__main__":
    sys.exit(main())
