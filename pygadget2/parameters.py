"""The parameter file: GADGET-2's `read_parameter_file()` and `read_outputlist()` (begrun.c;
spec: parameters.md §3 parser rules, §4 the 65 tags, §5 output list; options.md §4 items 2-6
for the checks that follow the parse).

Behaviour is GADGET-2's, byte for byte where files and stdout are concerned:

* lines are read as `fgets(buf, 200)` chunks (a physical line of more than 199 characters is
  split), split into whitespace tokens, lines with fewer than two tokens are ignored, a first
  token starting with `%` is a comment, everything after the second token is ignored;
* tags match exactly, the first occurrence is consumed, a repeated or unknown tag (also `#`)
  gives ``Error in file %s:   Tag '%s' not allowed or multiple defined.``;
* values convert with C's `atof` / `atoi` (longest numeric prefix, garbage gives 0);
* `<file>-usedvalues` lists the accepted tags in file order (`%-35s` + `%g`/`%s`/`%d`) and is
  copied to `<OutputDir>parameters-usedvalues` even when errors were found;
* missing tags are reported in table order; any error ends the run with status 0.

GADGET-2's messages are the text of the :class:`~pygadget2.endrun.EndRun` raised (printed on
stdout by the command line) or are written to `out` (stdout) on success.  pygadget2's
additions -- the file and line of every problem, warnings about values that C reads
differently from what they look like (``1.5`` for an int tag, ``abc`` for a number) -- go to
`err` (stderr), so stdout stays GADGET-2's.  Unlike GADGET-2, string values of 100 or more
characters (an overflow in C) are refused.
"""

import math
import os
import re
import sys
from typing import Dict, List

from .allvars import MAXLEN_FILENAME, MAXLEN_OUTPUTLIST
from .atomicwrite import os_reason
from .endrun import EndRun
from .logs import c_g

S, I, D = "S", "I", "D"
# parameters.md §4, in the order of GADGET-2's tag table.
TAGS = (
    ("InitCondFile", S), ("OutputDir", S), ("SnapshotFileBase", S), ("EnergyFile", S),
    ("CpuFile", S), ("InfoFile", S), ("TimingsFile", S), ("RestartFile", S),
    ("ResubmitCommand", S), ("OutputListFilename", S), ("OutputListOn", I), ("Omega0", D),
    ("OmegaBaryon", D), ("OmegaLambda", D), ("HubbleParam", D), ("BoxSize", D),
    ("PeriodicBoundariesOn", I), ("TimeOfFirstSnapshot", D), ("CpuTimeBetRestartFile", D),
    ("TimeBetStatistics", D), ("TimeBegin", D), ("TimeMax", D), ("TimeBetSnapshot", D),
    ("UnitVelocity_in_cm_per_s", D), ("UnitLength_in_cm", D), ("UnitMass_in_g", D),
    ("TreeDomainUpdateFrequency", D), ("ErrTolIntAccuracy", D), ("ErrTolTheta", D),
    ("ErrTolForceAcc", D), ("MinGasHsmlFractional", D), ("MaxSizeTimestep", D),
    ("MinSizeTimestep", D), ("MaxRMSDisplacementFac", D), ("ArtBulkViscConst", D),
    ("CourantFac", D), ("DesNumNgb", D), ("MaxNumNgbDeviation", D),
    ("ComovingIntegrationOn", I), ("ICFormat", I), ("SnapFormat", I),
    ("NumFilesPerSnapshot", I), ("NumFilesWrittenInParallel", I), ("ResubmitOn", I),
    ("TypeOfTimestepCriterion", I), ("TypeOfOpeningCriterion", I), ("TimeLimitCPU", D),
    ("SofteningHalo", D), ("SofteningDisk", D), ("SofteningBulge", D), ("SofteningGas", D),
    ("SofteningStars", D), ("SofteningBndry", D), ("SofteningHaloMaxPhys", D),
    ("SofteningDiskMaxPhys", D), ("SofteningBulgeMaxPhys", D), ("SofteningGasMaxPhys", D),
    ("SofteningStarsMaxPhys", D), ("SofteningBndryMaxPhys", D), ("BufferSize", I),
    ("PartAllocFactor", D), ("TreeAllocFactor", D), ("GravityConstantInternal", D),
    ("InitGasTemp", D), ("MinGasTemp", D),
)
TAG_TYPES = dict(TAGS)
assert len(TAGS) == 65

_WHITESPACE = b" \t\n\v\f\r"


class Parameters:
    """The parsed parameter file.  Attributes are named as GADGET-2's tags (`params.TimeMax`,
    `params.OutputDir` with `/` appended), plus `OutputListTimes` (list of floats, empty
    without an output list), `OutputListLength`, `parameter_file` and `tag_lines` (tag -> line
    of the parameter file)."""

    def __init__(self, parameter_file: str):
        self.parameter_file = parameter_file
        self.tag_lines: Dict[str, int] = {}
        self.OutputListTimes: List[float] = []
        self.OutputListLength = 0
        for tag, kind in TAGS:
            setattr(self, tag, "" if kind == S else (0 if kind == I else 0.0))

    def as_dict(self) -> dict:
        return {tag: getattr(self, tag) for tag, _ in TAGS}

    def where(self, tag: str) -> str:
        line = self.tag_lines.get(tag)
        return "%s:%d" % (self.parameter_file, line) if line else self.parameter_file


# --- C number conversion -----------------------------------------------------------------
_DEC = re.compile(rb"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_HEX = re.compile(rb"[+-]?0[xX](?:[0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)(?:[pP][+-]?\d+)?")
_SPECIAL = re.compile(rb"([+-]?)(inf(?:inity)?|nan(?:\([0-9A-Za-z_]*\))?)", re.I)
_INT = re.compile(rb"[+-]?\d+")


def c_strtod_prefix(text: bytes):
    """C `strtod` on `text`: (value, number of bytes used); (0.0, 0) if there is no number."""
    k = 0
    while k < len(text) and text[k:k + 1] in _WHITESPACE:
        k += 1
    body = text[k:]
    match = _HEX.match(body)
    if match:
        literal = match.group().decode()
        if "p" not in literal.lower():
            literal += "p0"
        return float.fromhex(literal), k + match.end()
    match = _SPECIAL.match(body)
    if match:
        sign = -1.0 if match.group(1) == b"-" else 1.0
        word = match.group(2).lower()
        value = math.inf if word.startswith(b"inf") else math.nan
        return math.copysign(value, sign), k + match.end()
    match = _DEC.match(body)
    if match:
        return float(match.group()), k + match.end()
    return 0.0, 0


def c_atof(text: bytes) -> float:
    """C `atof`: the longest valid numeric prefix, 0 if none."""
    return c_strtod_prefix(text)[0]


def c_atoi(text: bytes) -> int:
    """C `atoi` on glibc: `(int) strtol(text, NULL, 10)`."""
    k = 0
    while k < len(text) and text[k:k + 1] in _WHITESPACE:
        k += 1
    match = _INT.match(text[k:])
    if not match:
        return 0
    value = max(-(1 << 63), min((1 << 63) - 1, int(match.group())))
    value &= 0xFFFFFFFF
    return value - (1 << 32) if value >= (1 << 31) else value


def _split_fgets(data: bytes):
    """Yield (line number, chunk, is_continuation) like repeated `fgets(buf, 200, fd)`: a chunk
    ends after `\\n` or after 199 bytes; a NUL byte ends the C string."""
    lineno = 0
    pos = 0
    while pos < len(data):
        end = data.find(b"\n", pos)
        end = len(data) if end < 0 else end + 1
        physical = data[pos:end]
        pos = end
        lineno += 1
        for start in range(0, len(physical), 199):
            yield lineno, physical[start:start + 199].split(b"\0", 1)[0], start > 0


# --- the parser ----------------------------------------------------------------------------
class _Report:
    """Collects GADGET-2's stdout text (for the EndRun message) and pygadget2's stderr notes."""

    def __init__(self, err):
        self.stdout: List[str] = []
        self.err = err
        self.error = False

    def gadget(self, text: str):
        self.stdout.append(text)
        self.error = True

    def note(self, where: str, text: str):
        self.err.write("%s: %s\n" % (where, text))


def read_parameter_file(path, ntask: int = 1, cfg=None, out=None, err=None) -> Parameters:
    """Parse GADGET-2 parameter file `path` for a run on `ntask` MPI tasks (rank 0's job).

    Writes `<path>-usedvalues` (as GADGET-2 does, also when errors are found), reads the output
    list if `OutputListOn`, then applies GADGET-2's start-up checks against `ntask` and the
    active options `cfg` (default: `pygadget2.config`).  Raises ``EndRun(0, gadget_text)`` on
    error.  The copy to `<OutputDir>parameters-usedvalues` is left to :func:`copy_usedvalues`,
    which begrun calls once the whole start-up has been checked (GADGET-2 copies at once, so a
    failing run overwrites the copy of the previous good run; pygadget2 does not).
    """
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    path = os.fspath(path)
    report = _Report(err)
    params = Parameters(path)
    try:
        with open(path, "rb") as handle:
            data = handle.read()
    except OSError as exc:
        report.note(path, "cannot open the parameter file: %s" % (exc.strerror or exc))
        raise EndRun(0, "\nParameter file %s not found.\n\n" % path)
    used_path = path + "-usedvalues"
    seen = _parse(data, params, report, used_path)
    if params.OutputDir and not params.OutputDir.endswith("/"):
        params.OutputDir += "/"
    missing = [tag for tag, _ in TAGS if tag not in (seen or {})]
    for tag in missing:
        report.gadget("Error. I miss a value for tag '%s' in parameter file '%s'.\n" % (tag, path))
    if missing and seen is not None:
        report.note(path, "%d of the 65 required tags missing: %s" % (len(missing), " ".join(missing)))
    if params.OutputListOn and not report.error:
        _read_outputlist(params, report, out)
    if report.error:
        raise EndRun(0, "".join(report.stdout))
    check_parameters(params, ntask, cfg, err)
    return params


def _parse(data: bytes, params: Parameters, report: _Report, used_path: str):
    """The tag loop; returns the dict of accepted tags (None if the usedvalues file failed).
    A write error after the open (a full disk) is noted with the OS's reason; GADGET-2 does not
    check its fprintf calls and goes on, and so does this."""
    try:
        used = open(used_path, "wb")
    except OSError as exc:
        report.gadget("error opening file '%s' \n" % used_path)
        report.note(used_path, "cannot write: %s (GADGET-2 then reads no tag at all)" % exc.strerror)
        return None
    lines: List[bytes] = []
    seen = _parse_tags(data, params, report, lines)
    try:
        with used:
            used.write(b"".join(lines))
    except OSError as exc:
        report.note(used_path, "cannot write: %s" % os_reason(exc))
    return seen


def _parse_tags(data: bytes, params: Parameters, report: _Report, lines: List[bytes]):
    """Store every accepted tag, appending its usedvalues line to `lines`; returns them by line."""
    seen: Dict[str, int] = {}
    for lineno, chunk, continued in _split_fgets(data):
        tokens = chunk.split()
        if len(tokens) < 2 or tokens[0][:1] == b"%":
            continue
        where = "%s:%d" % (params.parameter_file, lineno)
        if continued:
            report.note(where, "line longer than 199 characters: GADGET-2 reads the rest "
                               "as a new line")
        tag = tokens[0].decode("latin-1")
        if tag not in TAG_TYPES or tag in seen:
            report.gadget("Error in file %s:   Tag '%s' not allowed or multiple defined.\n"
                          % (params.parameter_file, tag))
            report.note(where, _unknown_reason(tag, seen, params.parameter_file))
            continue
        seen[tag] = lineno
        params.tag_lines[tag] = lineno
        lines.append(_store(params, tag, tokens[1], where, report))
    return seen


def _unknown_reason(tag, seen, path):
    if tag in seen:
        return "tag '%s' given again (first on line %d)" % (tag, seen[tag])
    if tag.startswith("#"):
        return "'#' is not a comment character in GADGET-2 parameter files; use '%'"
    import difflib

    close = difflib.get_close_matches(tag, TAG_TYPES, n=1, cutoff=0.8)
    return "unknown tag '%s'%s" % (tag, "; did you mean '%s'?" % close[0] if close else "")


def _store(params, tag, value: bytes, where, report) -> bytes:
    """Convert and store one value; return its usedvalues line."""
    kind = TAG_TYPES[tag]
    if kind == S:
        if len(value) >= MAXLEN_FILENAME:
            report.error = True
            report.note(where, "value of %s has %d characters; GADGET-2 allows at most %d "
                               "(a longer one overflows its buffer)"
                        % (tag, len(value), MAXLEN_FILENAME - 1))
        setattr(params, tag, value.decode("latin-1"))
        return b"%-35s%s\n" % (tag.encode(), value)
    if kind == D:
        number, used = c_strtod_prefix(value)
        if used != len(value):
            report.note(where, "value '%s' of %s is not a plain number; GADGET-2 (atof) reads %s"
                        % (value.decode("latin-1"), tag, c_g(number)))
        setattr(params, tag, number)
        return ("%-35s%s\n" % (tag, c_g(number))).encode()
    number = c_atoi(value)
    match = _INT.match(value)
    if not match or match.end() != len(value) or int(match.group()) != number:
        report.note(where, "value '%s' of %s is not an integer; GADGET-2 (atoi) reads %d"
                    % (value.decode("latin-1"), tag, number))
    setattr(params, tag, number)
    return ("%-35s%d\n" % (tag, number)).encode()


def copy_usedvalues(path: str, params: Parameters, err=None) -> None:
    """GADGET-2's `cp <file>-usedvalues <OutputDir>parameters-usedvalues` (rank 0)."""
    _copy_usedvalues(os.fspath(path) + "-usedvalues", params, _Report(sys.stderr if err is None else err))


def _copy_usedvalues(used_path: str, params: Parameters, report: _Report):
    """`cp <file>-usedvalues <OutputDir>parameters-usedvalues`."""
    target = params.OutputDir + "parameters-usedvalues"
    try:
        with open(used_path, "rb") as src:
            content = src.read()
        with open(target, "wb") as dst:
            dst.write(content)
    except OSError as exc:
        report.note(params.where("OutputDir"), "cannot write '%s': %s (GADGET-2's cp fails the "
                                               "same way; the run will stop when the log files "
                                               "are opened)" % (target, os_reason(exc)))


def _read_outputlist(params: Parameters, report: _Report, out):
    """`read_outputlist()`: whitespace-separated numbers up to the first non-number, at most
    MAXLEN_OUTPUTLIST; path relative to the current directory."""
    name = params.OutputListFilename
    try:
        with open(name, "rb") as handle:
            data = handle.read()
    except OSError as exc:
        report.gadget("can't read output list in file '%s'\n" % name)
        report.note(params.where("OutputListFilename"), "cannot open '%s': %s"
                    % (name, exc.strerror))
        return
    times = []
    pos = 0
    while len(times) < MAXLEN_OUTPUTLIST:
        value, used = c_strtod_prefix(data[pos:])
        if used == 0:
            rest = data[pos:].split()
            if rest:
                report.note(name, "output list ends at '%s' (GADGET-2 stops at the first "
                                  "non-number; %d time(s) read)"
                            % (rest[0][:40].decode("latin-1"), len(times)))
            break
        times.append(value)
        pos += used
    params.OutputListTimes = times
    params.OutputListLength = len(times)
    out.write("\nfound %d times in output-list.\n" % len(times))


def check_parameters(params: Parameters, ntask: int, cfg=None, err=None):
    """GADGET-2's checks after the parse (options.md §4 items 2-6), in GADGET-2's order; the
    first failing one ends the run with its message; all failing ones are noted on `err`."""
    err = sys.stderr if err is None else err
    if cfg is None:
        from . import config as cfg
    from .options import startup_refusals

    failures = []
    n = params.NumFilesWrittenInParallel
    if n < 1:
        failures.append(("NumFilesWrittenInParallel", "NumFilesWrittenInParallel MUST be at least 1\n",
                         "NumFilesWrittenInParallel is %d" % n))
    if n > ntask:
        failures.append(("NumFilesWrittenInParallel",
                         "NumFilesWrittenInParallel MUST be smaller than number of processors\n",
                         "NumFilesWrittenInParallel %d > %d MPI task(s)" % (n, ntask)))
    periodic = bool(cfg.PERIODIC)
    if periodic and params.PeriodicBoundariesOn == 0:
        failures.append(("PeriodicBoundariesOn",
                         "Code was compiled with periodic boundary conditions switched on.\n"
                         "You must set `PeriodicBoundariesOn=1', or recompile the code.\n",
                         "PeriodicBoundariesOn 0, but the options set PERIODIC"))
    if not periodic and params.PeriodicBoundariesOn == 1:
        failures.append(("PeriodicBoundariesOn",
                         "Code was compiled with periodic boundary conditions switched off.\n"
                         "You must set `PeriodicBoundariesOn=0', or recompile the code.\n",
                         "PeriodicBoundariesOn 1, but the options do not set PERIODIC"))
    if params.TypeOfTimestepCriterion >= 1:
        failures.append(("TypeOfTimestepCriterion",
                         "The specified timestep criterion\nis not valid\n",
                         "TypeOfTimestepCriterion must be 0"))
    for message in startup_refusals(cfg):
        failures.append((None, message, "options set LONG_X/Y/Z without NOGRAVITY (%s)"
                         % (getattr(cfg, "SOURCE", None) or "options")))
    if failures:
        for tag, _, note in failures:
            err.write("%s: %s\n" % (params.where(tag) if tag else params.parameter_file, note))
        raise EndRun(0, failures[0][1])


# --- RestartFlag 1 (parameters.md §6; begrun.c's `RestartFlag == 1` branch) ----------------
# The tags whose value comes from the new parameter file when a run continues from restart
# files: the fields begrun.c copies back from the freshly read `all` into `All` (the output
# list with OutputListOn), TimeMax (readjust_timebase) and the two allocation factors
# (restart() itself).  Every other tag is taken from the restart files.
RESTART_CHANGEABLE = frozenset((
    "OutputDir", "SnapshotFileBase", "EnergyFile", "CpuFile", "InfoFile", "TimingsFile",
    "RestartFile", "ResubmitCommand", "OutputListFilename", "OutputListOn",
    "CpuTimeBetRestartFile", "TimeBetStatistics", "TimeMax", "TimeBetSnapshot",
    "TreeDomainUpdateFrequency", "ErrTolIntAccuracy", "ErrTolForceAcc", "MaxSizeTimestep",
    "MinSizeTimestep", "MaxRMSDisplacementFac", "ArtBulkViscConst", "CourantFac",
    "MaxNumNgbDeviation", "SnapFormat", "NumFilesPerSnapshot", "NumFilesWrittenInParallel",
    "ResubmitOn", "TypeOfTimestepCriterion", "TypeOfOpeningCriterion", "TimeLimitCPU",
    "BufferSize", "PartAllocFactor", "TreeAllocFactor",
))


def with_values(text: str, changes: dict, width: int = 26) -> str:
    """Parameter-file `text` with the values of the tags in `changes` replaced (a line's tag is
    its first word, as for read_parameter_file); every tag must occur (KeyError otherwise).
    For scripts and tests that run a reference case with a few values changed."""
    missing = dict(changes)
    lines = []
    for line in text.splitlines():
        words = line.split()
        if words and words[0] in changes:
            line = "%-*s %s" % (width, words[0], changes[words[0]])
            missing.pop(words[0], None)
        lines.append(line)
    if missing:
        raise KeyError("tags not in the parameter file: %s" % ", ".join(sorted(missing)))
    return "\n".join(lines) + "\n"


def saved_values(params: Parameters) -> dict:
    """The tag values as restart files record them (and the output list)."""
    values = params.as_dict()
    values["OutputListTimes"] = list(params.OutputListTimes)
    return values


def _same(a, b) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def restart_refusals(saved: dict, params: Parameters) -> List[str]:
    """One line per tag that `params` changes although GADGET-2 takes it from the restart
    files (where it would silently keep the old value): tag, old and new value, file:line."""
    lines = []
    for tag, kind in TAGS:
        if tag in RESTART_CHANGEABLE or tag not in saved:
            continue
        old, new = saved[tag], getattr(params, tag)
        if not _same(old, new):
            texts = [_shown(kind, old), _shown(kind, new)]
            if texts[0] == texts[1]:  # doubles that %g prints alike
                texts = [repr(old), repr(new)]
            lines.append("%s: %s in the restart files, %s in %s" % (tag, texts[0], texts[1], params.where(tag)))
    return lines


def _shown(kind, value) -> str:
    return "'%s'" % value if kind == S else (c_g(value) if kind == D else "%d" % value)
