"""`pygadget2-convert IN OUT --format {1,2,3}`: rewrite a GADGET snapshot / IC file in another
format, byte order or number of files (spec: formats.md §2–§5, §9).

Everything is read and checked before anything is written, and every output file is written
under a hidden temporary name and renamed when complete: bad input never overwrites OUT.
OUT is a base name in GADGET-2's sense: `OUT` or `OUT.N` (multi-file), `.hdf5` appended for
format 3.  The header (including the carried-over bytes 192–255) is kept; converting between
formats 1 and 2 gives exactly the file GADGET-2 would have written in the other format.
Unknown blocks are kept where the output format can hold them (see
:func:`pygadget2.snapformat.write_snapshot`); what is left out is named on stderr.  A failed
write names the file and the OS's reason ("No space left on device").
"""

import argparse
import sys

from .. import snapformat as sf

BYTEORDERS = {"little": "<", "big": ">", "native": "=", "keep": None}


def convert(src, dst, fmt=None, byteorder=None, nfiles=None, warn=None):
    """Convert snapshot `src` to `dst`; returns the names written.  `warn(text)` is told about
    unknown blocks and trailing bytes of `src` that the output leaves out."""
    snap = sf.read_snapshot(src)
    order = byteorder
    if order == "=":
        order = "<" if sys.byteorder == "little" else ">"
    return sf.write_snapshot(snap, dst, fmt=fmt, nfiles=nfiles, byteorder=order, warn=warn)


def _warn(text):
    print("pygadget2-convert: warning: %s" % text, file=sys.stderr)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="pygadget2-convert", description=__doc__.split("\n\n")[0])
    parser.add_argument("input", help="snapshot file, member of a multi-file set, or its base name")
    parser.add_argument("output", help="output base name (GADGET-2 naming: OUT, OUT.N, .hdf5 for format 3)")
    parser.add_argument("--format", type=int, choices=(1, 2, 3), default=None,
                        help="output SnapFormat (default: that of the input)")
    parser.add_argument("--byteorder", choices=sorted(BYTEORDERS), default="keep",
                        help="byte order of formats 1/2 (default: keep the input's)")
    parser.add_argument("--nfiles", type=int, default=None,
                        help="number of output files (default: as the input; 1 = single file)")
    args = parser.parse_args(argv)
    if args.nfiles is not None and args.nfiles < 1:
        parser.error("--nfiles must be >= 1")
    try:
        names = convert(args.input, args.output, args.format, BYTEORDERS[args.byteorder], args.nfiles, _warn)
    except (sf.SnapshotFormatError, OSError) as err:
        print("pygadget2-convert: %s" % err, file=sys.stderr)
        return 2
    for name in names:
        print(name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
