"""Compile-time options: GADGET-2's `Makefile` OPT lines -> a generated config module
(spec: options.md §1 syntax, §2/§3 the flags, §4 refused combinations; GADGET-2 files:
`Makefile`, the `#ifdef`s of every `*.c`, and `begrun.c` for the start-up checks).

GADGET-2 bakes its options into the binary with the C preprocessor.  pygadget2 reads the same
lines and writes a small Python module, ``config.py``, under ``<cache>/<hash>/`` (cache dir
``$PYGADGET2_CACHE_DIR``, default ``~/.cache/pygadget2``; hash of the normalised option set).

No numba kernel reads that module: the drivers pass the option switches to the kernels as
arguments, as array dtypes (DOUBLEPRECISION, LONGIDS) or as compile-time flags of a closure
(forcetree.walk_kernel), all of which are part of numba's cache key.  So all option sets share
one numba cache, ``<cache>/kernels/<version>-<key>/`` (:func:`kernel_cache_dir`), keyed by what
the kernels are compiled from: the pygadget2 version, a hash of every ``.py`` file of the
installed package (numba itself only checks the modification time of each kernel's own file,
not of the callees it compiled in from other files), and the numba, llvmlite, numpy and Python
versions.  A cache of another version or of changed sources is therefore never used.
Two choices keep a second option set from compiling again what the first compiled: the
kernels that read the IDs take them as 32-bit words (`rng.IdWords`), so LONGIDS changes no
kernel's argument types; and a tree walk compiled for the first time compiles its potential
walk with it (`forcetree.compile_potential_twin`), so OUTPUTPOTENTIAL and
COMPUTE_POTENTIAL_ENERGY find it compiled.  DOUBLEPRECISION changes every particle array's type
and compiles the kernels again.

What counts in an options file (options.md §1, GNU make semantics):

* only assignments to the variable ``OPT`` (``OPT += ...``; ``OPT = ...``/``OPT := ...``
  restart the list); every ``-DNAME`` / ``-DNAME=value`` token of the value defines a flag,
  ``-UNAME`` removes one; ``-DNAME`` means ``NAME=1`` (C preprocessor rule);
* ``#`` starts a comment to the end of the line, a trailing backslash continues a line;
* the file is read as make reads it (:mod:`pygadget2.gnumake`): the other variables (SYSTYPE,
  CC, ...) count only where ``ifeq``/``ifneq``/``ifdef``/``ifndef`` blocks decide which
  ``OPT`` lines make executes, or where ``OPT`` refers to them; what pygadget2 cannot decide
  without running make is refused with file and line.

Values are evaluated as GADGET-2's C code would see them (:mod:`pygadget2.cexpr`: C's int and
long types, undefined results refused): integer flags (PMGRID, PLACEHIGHRESREGION,
SELECTIVE_NO_GRAVITY, MAKEGLASS) as C integer expressions (``2+4+8+16``), floating flags
(ASMTH, RCUT, ENLARGEREGION, LONG_X/Y/Z, FORCETEST) as C double expressions.  Differences from GADGET-2 (which never complains): an unknown ``-D`` name, a
malformed value and the combinations that do not build (options.md §4 table: compile and link
errors) are refused here with the file and line; the combinations GADGET-2 checks at start-up
(LONG_X/Y/Z without NOGRAVITY) are refused by the parameter checks with GADGET-2's message
(see :func:`startup_refusals`).

Command line: ``python -m pygadget2.options --check FILE`` validates FILE, writes its
generated module and prints the flag set (used by the top-level ``Makefile``).
"""

import functools
import hashlib
import importlib.metadata
import importlib.util
import os
import re
import sys
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

from . import cexpr, gnumake

GENERATOR_VERSION = "1"

# --- the flags (options.md §2 in Makefile order, then §3) --------------------------------
SWITCHES = (
    "PERIODIC", "UNEQUALSOFTENINGS", "PEANOHILBERT", "WALLCLOCK",
    "DOUBLEPRECISION", "DOUBLEPRECISION_FFTW",
    "SYNCHRONIZATION", "FLEXSTEPS", "PSEUDOSYMMETRIC", "NOSTOP_WHEN_BELOW_MINTIMESTEP",
    "NOPMSTEPADJUSTMENT",
    "HAVE_HDF5", "OUTPUTPOTENTIAL", "OUTPUTACCELERATION", "OUTPUTCHANGEOFENTROPY",
    "OUTPUTTIMESTEP",
    "NOGRAVITY", "NOTREERND", "NOTYPEPREFIX_FFTW", "TWODIMS", "SPH_BND_PARTICLES",
    "NOVISCOSITYLIMITER", "COMPUTE_POTENTIAL_ENERGY", "LONGIDS", "ISOTHERM_EQS",
    "ADAPTIVE_GRAVSOFT_FORGAS",
    # §3: tested in the code but not listed in the Makefile
    "SFR", "BLACK_HOLES", "COOLING", "STELLARAGE", "METALS", "CONDUCTION", "DEBUG",
    # build-only: needed by GADGET-2's HDF5 code with HDF5 >= 1.8, no effect on behaviour
    "H5_USE_16_API",
)
INT_FLAGS = {"PMGRID": 0, "PLACEHIGHRESREGION": 0, "SELECTIVE_NO_GRAVITY": 0, "MAKEGLASS": 0}
FLOAT_FLAGS = {"ENLARGEREGION": 0.0, "ASMTH": 1.25, "RCUT": 4.5, "LONG_X": 0.0, "LONG_Y": 0.0,
               "LONG_Z": 0.0, "FORCETEST": 0.0}
# Order used for listings: the Makefile's order.
FLAG_ORDER = (
    "PERIODIC", "UNEQUALSOFTENINGS", "PEANOHILBERT", "WALLCLOCK",
    "PMGRID", "PLACEHIGHRESREGION", "ENLARGEREGION", "ASMTH", "RCUT",
    "DOUBLEPRECISION", "DOUBLEPRECISION_FFTW",
    "SYNCHRONIZATION", "FLEXSTEPS", "PSEUDOSYMMETRIC", "NOSTOP_WHEN_BELOW_MINTIMESTEP",
    "NOPMSTEPADJUSTMENT",
    "HAVE_HDF5", "OUTPUTPOTENTIAL", "OUTPUTACCELERATION", "OUTPUTCHANGEOFENTROPY",
    "OUTPUTTIMESTEP",
    "NOGRAVITY", "NOTREERND", "NOTYPEPREFIX_FFTW", "LONG_X", "LONG_Y", "LONG_Z", "TWODIMS",
    "SPH_BND_PARTICLES", "NOVISCOSITYLIMITER", "COMPUTE_POTENTIAL_ENERGY", "LONGIDS",
    "ISOTHERM_EQS", "ADAPTIVE_GRAVSOFT_FORGAS", "SELECTIVE_NO_GRAVITY",
    "FORCETEST", "MAKEGLASS",
    "SFR", "BLACK_HOLES", "COOLING", "STELLARAGE", "METALS", "CONDUCTION", "DEBUG",
    "H5_USE_16_API",
)
KNOWN_FLAGS = frozenset(FLAG_ORDER)
assert KNOWN_FLAGS == frozenset(SWITCHES) | frozenset(INT_FLAGS) | frozenset(FLOAT_FLAGS)

# Combinations with which GADGET-2.0.7 does not build (options.md §4 table).  Each entry:
# (test on the defined set, message).
BUILD_REFUSALS = (
    (lambda d: "ADAPTIVE_GRAVSOFT_FORGAS" in d and "UNEQUALSOFTENINGS" not in d,
     "ADAPTIVE_GRAVSOFT_FORGAS requires UNEQUALSOFTENINGS (GADGET-2 does not compile without "
     "it: GravDataGet[].Soft is only declared with UNEQUALSOFTENINGS)"),
    (lambda d: "TWODIMS" in d and "PERIODIC" not in d,
     "TWODIMS requires PERIODIC (GADGET-2 does not compile without it: boxSize_Z undefined "
     "in density.c/hydra.c)"),
    (lambda d: "MAKEGLASS" in d and "PMGRID" not in d,
     "MAKEGLASS requires PMGRID (GADGET-2 does not compile without it: GravPM undefined in "
     "timestep.c)"),
    (lambda d: "SFR" in d,
     "SFR is not part of the public GADGET-2 (it does not link: rearrange_particle_sequence() "
     "is missing)"),
    (lambda d: "BLACK_HOLES" in d,
     "BLACK_HOLES is not part of the public GADGET-2 (it does not link: "
     "rearrange_particle_sequence() is missing)"),
    (lambda d: "DEBUG" in d,
     "DEBUG does not build in the public GADGET-2 (it does not link: terminate_processes() is "
     "missing)"),
)

# Silently ignored or overridden combinations: accepted (as GADGET-2 does), but noted.
NOTES = (
    (lambda d: "PMGRID" not in d and any(f in d for f in ("PLACEHIGHRESREGION", "ENLARGEREGION",
                                                          "ASMTH", "RCUT")),
     "PLACEHIGHRESREGION/ENLARGEREGION/ASMTH/RCUT have no effect without PMGRID"),
    (lambda d: "FLEXSTEPS" in d and ("SYNCHRONIZATION" in d or "PSEUDOSYMMETRIC" in d),
     "FLEXSTEPS is set: SYNCHRONIZATION/PSEUDOSYMMETRIC are inactive (as in GADGET-2)"),
    (lambda d: "NOTYPEPREFIX_FFTW" in d and "DOUBLEPRECISION_FFTW" in d,
     "NOTYPEPREFIX_FFTW wins over DOUBLEPRECISION_FFTW"),
    (lambda d: "SFR" not in d and ("STELLARAGE" in d or "METALS" in d),
     "STELLARAGE/METALS only act together with SFR: no effect"),
)

LONG_FLAGS = ("LONG_X", "LONG_Y", "LONG_Z")
LONG_WITHOUT_NOGRAVITY_MESSAGE = (
    "Code was compiled with LONG_X/Y/Z, but not with NOGRAVITY.\n"
    "Stretched periodic boxes are not implemented for gravity yet.\n")


class OptionsError(Exception):
    """An options file could not be used; `problems` lists every problem as `file:line: text`."""

    def __init__(self, problems):
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


@dataclass(frozen=True)
class OptionSet:
    """A normalised set of defined flags: name -> value (True for switches, int or float)."""

    flags: Dict[str, object] = field(default_factory=dict)
    source: Optional[str] = None
    lines: Dict[str, int] = field(default_factory=dict)  # name -> line of its definition
    notes: Tuple[str, ...] = ()

    @property
    def defined(self) -> frozenset:
        return frozenset(self.flags)

    def description(self) -> str:
        """One `-DNAME[=value]` per line, in the Makefile's flag order."""
        out = []
        for name in FLAG_ORDER:
            if name in self.flags:
                value = self.flags[name]
                out.append("-D%s" % name if value is True else "-D%s=%s" % (name, _value_text(value)))
        return "".join(line + "\n" for line in out)

    def config_hash(self) -> str:
        text = "pygadget2-config %s\n%s" % (GENERATOR_VERSION, self.description())
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _value_text(value) -> str:
    return repr(value) if isinstance(value, float) else str(value)


# --- reading -----------------------------------------------------------------------------
def read_options(path) -> OptionSet:
    """Read a `Makefile.options` or a complete GADGET-2 `Makefile`.

    Raises :class:`OptionsError` listing every problem (unknown flag names, bad values, refused
    combinations) with file and line.
    """
    path = os.fspath(path)
    try:
        with open(path, "r", encoding="utf-8", errors="surrogateescape") as handle:
            text = handle.read()
    except OSError as exc:
        raise OptionsError(["%s: cannot read options file: %s" % (path, exc.strerror)])
    return parse_options(text, path)


def parse_options(text: str, source: str = "<options>") -> OptionSet:
    """Parse the text of an options file (see :func:`read_options`)."""
    problems: List[str] = []
    raw: Dict[str, Tuple[Optional[str], int]] = {}
    notes: List[str] = []
    try:
        assignments = gnumake.opt_assignments(text, source)
    except gnumake.MakeError as exc:
        raise OptionsError(exc.problems)
    for lineno, operator, value in assignments:
        if operator == "=":
            raw = {}
        for token in value.split():
            _take_token(token, lineno, source, raw, problems, notes)
    flags: Dict[str, object] = {}
    lines: Dict[str, int] = {}
    for name, (text_value, lineno) in raw.items():
        value = _evaluate(name, text_value, "%s:%d" % (source, lineno), problems, notes)
        if value is not None:
            flags[name] = value
            lines[name] = lineno
    defined = frozenset(flags)
    for test, message in BUILD_REFUSALS:
        if test(defined):
            problems.append("%s: %s" % (source, message))
    if problems:
        raise OptionsError(problems)
    for test, message in NOTES:
        if test(defined):
            notes.append(message)
    return OptionSet(flags=flags, source=source, lines=lines, notes=tuple(notes))


def _take_token(token, lineno, source, raw, problems, notes):
    where = "%s:%d" % (source, lineno)
    if token.startswith("-U") and len(token) > 2:
        raw.pop(token[2:], None)
        return
    if not token.startswith("-D"):
        notes.append("%s: ignoring '%s' in OPT (not a -D flag)" % (where, token))
        return
    body = token[2:]
    name, has_value, value = body.partition("=")
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
        problems.append("%s: malformed flag '%s'" % (where, token))
        return
    if name not in KNOWN_FLAGS:
        problems.append("%s: unknown option -D%s (not a GADGET-2.0.7 flag%s)"
                        % (where, name, _suggest(name)))
        return
    if name in raw and raw[name][0] != (value if has_value else None):
        notes.append("%s: -D%s redefined (the last definition wins, as with the C compiler)"
                     % (where, name))
    raw[name] = (value if has_value else None, lineno)


def _suggest(name: str) -> str:
    import difflib

    close = difflib.get_close_matches(name.upper(), FLAG_ORDER, n=1, cutoff=0.75)
    return "; did you mean %s?" % close[0] if close else ""


def _evaluate(name, text_value, where, problems, notes):
    """The value of a flag as GADGET-2's C code sees it, or None after recording a problem."""
    if name in SWITCHES:
        if text_value is not None and text_value.strip() in ("0", "0L", "0u"):
            notes.append("%s: -D%s=%s still defines %s (GADGET-2 tests #ifdef)"
                         % (where, name, text_value, name))
        return True
    if text_value is None:
        text_value = "1"
    if text_value.strip() == "":
        problems.append("%s: -D%s= has an empty value" % (where, name))
        return None
    try:
        value = cexpr.CExpression(text_value, integer=name in INT_FLAGS).evaluate().value
    except cexpr.Undefined as exc:
        problems.append("%s: value '%s' of -D%s is not a valid C expression: %s"
                        % (where, text_value, name, exc))
        return None
    except ValueError as exc:
        kind = "a C integer expression" if name in INT_FLAGS else "a number"
        problems.append("%s: value '%s' of -D%s is not %s (%s)" % (where, text_value, name, kind, exc))
        return None
    if name in INT_FLAGS:
        if not -2 ** 63 <= value < 2 ** 63:
            problems.append("%s: value '%s' of -D%s = %d does not fit in a C long (64 bits)"
                            % (where, text_value, name, value))
            return None
        if name == "PMGRID" and value <= 0:
            problems.append("%s: -DPMGRID=%s: the mesh size must be positive" % (where, text_value))
            return None
        return int(value)
    return float(value)


def startup_refusals(cfg) -> List[str]:
    """GADGET-2's start-up refusals that depend on the options alone (options.md §4 item 6),
    as GADGET-2's exact stdout text; `cfg` is an OptionSet or a generated config module."""
    defined = cfg.defined if isinstance(cfg, OptionSet) else cfg.DEFINED
    if any(f in defined for f in LONG_FLAGS) and "NOGRAVITY" not in defined:
        return [LONG_WITHOUT_NOGRAVITY_MESSAGE]
    return []


# --- the generated module ----------------------------------------------------------------
def cache_root() -> str:
    root = os.environ.get("PYGADGET2_CACHE_DIR")
    if not root:
        root = os.path.join(os.path.expanduser("~"), ".cache", "pygadget2")
    return os.path.abspath(root)


def config_dir(option_set: OptionSet) -> str:
    return os.path.join(cache_root(), option_set.config_hash())


PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))
KERNEL_TOOLCHAIN = ("numba", "llvmlite", "numpy")


def source_files(package_dir: str = PACKAGE_DIR):
    """(relative path with `/`, path) of every ``.py`` file under `package_dir`, in path order."""
    for root, dirs, files in os.walk(package_dir):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        for name in sorted(f for f in files if f.endswith(".py")):
            path = os.path.join(root, name)
            yield os.path.relpath(path, package_dir).replace(os.sep, "/"), path


@functools.lru_cache(maxsize=None)
def source_digest(package_dir: str = PACKAGE_DIR) -> str:
    """sha256 of every ``.py`` file under `package_dir` (relative path and content, in path
    order): the source state the kernels are compiled from."""
    digest = hashlib.sha256()
    for relative, path in source_files(package_dir):
        with open(path, "rb") as handle:
            content = handle.read()
        digest.update(b"%s\0%d\0" % (relative.encode(), len(content)))
        digest.update(content)
    return digest.hexdigest()


def _toolchain_versions() -> str:
    versions = []
    for name in KERNEL_TOOLCHAIN:
        try:
            versions.append("%s %s" % (name, importlib.metadata.version(name)))
        except importlib.metadata.PackageNotFoundError:
            versions.append("%s none" % name)
    versions.append("python %s %s" % (sys.implementation.cache_tag, sys.version.split()[0]))
    return "\n".join(versions)


def kernel_cache_dir(package_dir: str = PACKAGE_DIR, version: Optional[str] = None) -> str:
    """numba's cache for the kernels of this installation, shared by every option set:
    ``<cache>/kernels/<version>-<key>``, `key` from the version, :func:`source_digest` and
    the toolchain versions."""
    if version is None:
        from . import __version__ as version
    text = "pygadget2 %s\nsources %s\n%s\n" % (version, source_digest(package_dir),
                                               _toolchain_versions())
    key = hashlib.sha256(text.encode()).hexdigest()[:16]
    return os.path.join(cache_root(), "kernels", "%s-%s" % (version, key))


def module_text(option_set: OptionSet) -> str:
    """The source of the generated config module for `option_set` (content depends only on the
    normalised option set, so concurrent writers write the same bytes)."""
    flags = option_set.flags
    out = ['"""pygadget2 compile-time configuration, generated by pygadget2.options -- do not edit.',
           "",
           "Option set (GADGET-2 -D flags):",
           ""]
    out += ["    " + line for line in option_set.description().splitlines()] or ["    (none)"]
    out += ['"""', "", "import numpy as _np", "",
            "CONFIG_HASH = %r" % option_set.config_hash(),
            "SOURCE = None  # path of the options file, set when the module is activated", ""]
    for name in FLAG_ORDER:
        if name in SWITCHES:
            out.append("%s = %r" % (name, name in flags))
        elif name in INT_FLAGS:
            out.append("%s = %d" % (name, flags.get(name, INT_FLAGS[name])))
        else:
            out.append("%s = %r" % (name, float(flags.get(name, FLOAT_FLAGS[name]))))
    double = "DOUBLEPRECISION" in flags
    longids = "LONGIDS" in flags
    out += ["",
            "FLOAT_TYPE = _np.%s" % ("float64" if double else "float32"),
            "ID_TYPE = _np.%s" % ("uint64" if longids else "uint32"),
            "FLOAT_DTYPE = _np.dtype(FLOAT_TYPE)",
            "ID_DTYPE = _np.dtype(ID_TYPE)",
            "DEFINED = frozenset(%r)" % (sorted(flags),),
            "DESCRIPTION = %r" % option_set.description(),
            "NOTES = %r" % (tuple(option_set.notes),),
            ""]
    return "\n".join(out)


def write_module(option_set: OptionSet) -> str:
    """Write `<cache>/<hash>/config.py` (atomically; unchanged if already there); return path."""
    directory = config_dir(option_set)
    os.makedirs(directory, exist_ok=True)
    path = os.path.join(directory, "config.py")
    text = module_text(option_set)
    try:
        with open(path, "r") as handle:
            if handle.read() == text:
                return path
    except OSError:
        pass
    tmp = "%s.%d.tmp" % (path, os.getpid())
    with open(tmp, "w") as handle:
        handle.write(text)
    os.replace(tmp, path)
    return path


def activate(option_set: OptionSet):
    """Make `option_set` the configuration of this process: write the generated module, point
    numba's cache at :func:`kernel_cache_dir` and install the module as `pygadget2.config`.

    Activating the same set again returns the active module; a different set raises
    RuntimeError (kernels compiled against one configuration cannot switch).
    """
    active = sys.modules.get("pygadget2.config")
    wanted = option_set.config_hash()
    if active is not None:
        if getattr(active, "CONFIG_HASH", None) == wanted:
            return active
        raise RuntimeError("pygadget2: configuration %s is already active; cannot switch to %s "
                           "(%s) in the same process" % (active.CONFIG_HASH, wanted,
                                                        option_set.source))
    path = write_module(option_set)
    numba_dir = kernel_cache_dir()
    os.makedirs(numba_dir, exist_ok=True)
    os.environ["NUMBA_CACHE_DIR"] = numba_dir
    numba = sys.modules.get("numba")
    if numba is not None:
        numba.config.CACHE_DIR = numba_dir
    spec = importlib.util.spec_from_file_location("pygadget2.config", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.SOURCE = None if option_set.source is None else os.path.abspath(option_set.source)
    module.CONFIG_DIR = os.path.dirname(path)
    module.NUMBA_CACHE_DIR = numba_dir
    sys.modules["pygadget2.config"] = module
    import pygadget2

    pygadget2.config = module
    return module


def activate_default():
    """What `from pygadget2 import config` does when nobody activated: the file named by
    $PYGADGET2_OPTIONS, else the empty option set."""
    path = os.environ.get("PYGADGET2_OPTIONS")
    return activate(read_options(path) if path else OptionSet())


def config_listing(cfg) -> str:
    """The human-readable description of an active config module (for stdout and OutputDir)."""
    lines = ["options file: %s" % (cfg.SOURCE or "(none: all options off)"),
             "config hash: %s" % cfg.CONFIG_HASH]
    flags = cfg.DESCRIPTION.splitlines()
    lines.append("active options (%d):" % len(flags))
    lines += ["  " + flag for flag in flags] or ["  (none)"]
    lines += ["note: " + note for note in cfg.NOTES]
    lines.append("generated config: %s" % os.path.join(cfg.CONFIG_DIR, "config.py"))
    lines.append("numba cache: %s" % cfg.NUMBA_CACHE_DIR)
    return "".join(line + "\n" for line in lines)


def main(argv=None) -> int:
    """`python -m pygadget2.options --check FILE`: validate, write the generated module, list."""
    args = sys.argv[1:] if argv is None else list(argv)
    if len(args) != 2 or args[0] != "--check":
        print("usage: python -m pygadget2.options --check OPTIONSFILE", file=sys.stderr)
        return 2
    try:
        option_set = read_options(args[1])
    except OptionsError as exc:
        for problem in exc.problems:
            print(problem, file=sys.stderr)
        print("pygadget2: %d problem(s) in %s" % (len(exc.problems), args[1]), file=sys.stderr)
        return 1
    cfg = activate(option_set)
    sys.stdout.write(config_listing(cfg))
    for message in startup_refusals(cfg):
        sys.stderr.write("warning: GADGET-2 refuses this option set at start-up:\n" + message)
    return 0


if __name__ == "__main__":
    sys.exit(main())
