"""`pygadget2-info FILE…`: header and block table of GADGET snapshot / IC files
(spec: formats.md §1–§5, §9; GADGET-2 file: `io.c` for the layout).

For every file of each snapshot given (a member of a multi-file set or its base name shows the
whole set): format, byte order, the header fields, and one line per block with its label,
dtype, byte offset of the payload, payload bytes and the particles of each type in it; unknown
blocks and trailing bytes after the last block are listed as such, with their byte offset and size.
"""

import argparse
import sys

import numpy as np

from .. import snapformat as sf


def describe_file(layout: sf.FileLayout) -> str:
    h = layout.header
    order = {"<": "little endian", ">": "big endian"}[layout.byteorder]
    lines = ["file %s" % layout.path,
             "  format %d (%s), %d bytes" % (layout.format, order if layout.format != 3 else "HDF5", layout.size)]
    for name, _code, count in sf.HEADER_FIELDS:
        if name == "fill":
            raw = bytes(h["fill"])
            lines.append("  %-24s %s" % ("fill (bytes 196-255)", "all zero" if not any(raw) else raw.hex()))
            continue
        value = h[name]
        text = " ".join(_fmt(v) for v in np.atleast_1d(value)) if count > 1 else _fmt(value)
        lines.append("  %-24s %s" % (name, text))
    lines.append("  %-8s %-6s %-8s %12s %12s  %s" % ("block", "label", "dtype", "offset", "bytes",
                                                      "particles per type 0..5"))
    for info in layout.blocks:
        dtype = "%s%s" % (info.dtype.str, "x3" if info.ncomp == 3 else "") if info.known else "-"
        offset = "-" if info.offset < 0 else str(info.offset)
        nbytes = "-" if layout.format == 3 else str(info.nbytes)
        label = repr(info.label.decode("latin-1")) if info.label else "-"
        lines.append("  %-8s %-6s %-8s %12s %12s  %s" % (
            info.name, label, dtype, offset, nbytes,
            " ".join("%d" % c for c in info.counts) if info.known else _KIND_TEXT[info.kind]))
    for info in layout.extras():
        lines.append("  note: %s; GADGET-2 ignores it" % info.describe(layout.path))
    return "\n".join(lines)


_KIND_TEXT = {"unknown": "unknown block", "trailing": "not a block (trailing bytes)"}


def _fmt(value):
    value = value.item() if hasattr(value, "item") else value
    return repr(value) if isinstance(value, float) else str(value)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="pygadget2-info", description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="+", help="snapshot/IC files or base names of multi-file sets")
    args = parser.parse_args(argv)
    status = 0
    for name in args.files:
        try:
            for path in sf.snapshot_files(name):
                print(describe_file(sf.scan_file(path)))
                print()
        except (sf.SnapshotFormatError, OSError) as err:
            print("pygadget2-info: %s" % err, file=sys.stderr)
            status = 2
    return status


if __name__ == "__main__":
    sys.exit(main())
