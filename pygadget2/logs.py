"""Log files and C-style number formatting (spec: logs.md §1–§6).

GADGET-2 writes energy.txt, info.txt, timings.txt and cpu.txt from task 0 with `fprintf` and
flushes after every record.  :class:`LogFiles` holds those four files (only on rank 0; other
ranks get a `LogFiles` whose writes do nothing), opened `"w"` for RestartFlag 0 and `"a"` for
every other flag, exactly as `open_outputfiles()` does.

The formatting helpers reproduce C's printf where Python differs:
* :func:`c_g` – C `%g`: glibc prints `-nan` for 0/0 (the sign bit of the default NaN is set),
  Python prints `nan`;
* :func:`d09` – GADGET's `%d%09d` print of a 64-bit count (`0000001472`).
"""

import math

from .endrun import EndRun

LOG_TAGS = ("CpuFile", "InfoFile", "EnergyFile", "TimingsFile")  # GADGET-2's opening order
LOG_NAMES = {"EnergyFile": "energy", "InfoFile": "info", "TimingsFile": "timings", "CpuFile": "cpu"}


def c_g(value) -> str:
    """Format like C's `%g` on x86 glibc (NaN prints as `-nan` when its sign bit is set, as the
    NaN of 0.0/0.0 has on x86; `nan` otherwise)."""
    value = float(value)
    if math.isnan(value):
        return "-nan" if math.copysign(1.0, value) < 0 else "nan"
    return "%g" % value


def c_div(numerator, denominator) -> float:
    """C double division: x/0 gives ±inf, 0/0 gives the x86 default NaN (sign bit set)."""
    numerator = float(numerator)
    denominator = float(denominator)
    if denominator == 0.0:
        if numerator == 0.0 or math.isnan(numerator):
            return -math.nan  # x86 produces the "default NaN", which has its sign bit set
        return math.copysign(math.inf, numerator) * math.copysign(1.0, denominator)
    return numerator / denominator


def c_int32(value: int) -> int:
    """An integer converted to a 32-bit C `int` (two's-complement wrap), as C's int arithmetic
    and casts give it (an ID passed as `int`, `BufferSize*1024*1024`, ...)."""
    value = int(value) & 0xFFFFFFFF
    return value - (1 << 32) if value >= (1 << 31) else value


def print_root(run, text: str) -> None:
    """Print GADGET-2 style stdout text (with its own newlines) on rank 0 only, flushed."""
    if run.comm.rank == 0:
        print(text, end="", flush=True)


def d09(count: int) -> str:
    """GADGET's `%d%09d` print of a 64-bit count: `(int)(n/1e9)` then `(int)(n%1e9)` as %09d."""
    count = int(count)
    return "%d%09d" % (count // 1000000000, count % 1000000000)


class LogFiles:
    """The four GADGET-2 log files in OutputDir, open on rank 0 only."""

    def __init__(self, output_dir: str, params, restart_flag: int, is_root: bool):
        self._files = {}
        if not is_root:
            return
        mode = "w" if restart_flag == 0 else "a"
        for tag in LOG_TAGS:
            path = output_dir + getattr(params, tag)
            try:
                self._files[LOG_NAMES[tag]] = open(path, mode)
            except OSError:
                raise EndRun(1, "error in opening file '%s'\n" % path, collective=False)

    def write(self, name: str, text: str) -> None:
        """Append `text` to log `name` (energy/info/timings/cpu) and flush, as GADGET-2 does."""
        handle = self._files.get(name)
        if handle is not None:
            handle.write(text)
            handle.flush()

    def close(self) -> None:
        for handle in self._files.values():
            handle.close()
        self._files = {}
