"""Ending a run: GADGET-2's `endrun.c` (spec: parameters.md §2, options.md §4).

GADGET-2 ends with `endrun(n)`: n == 0 means `MPI_Finalize(); exit(0)` (used for every user
error detected collectively), n > 0 prints
``task %d: endrun called with an error level of %d\\n\\n\\n`` and calls `MPI_Abort(n)`, whose
process exit status is `n & 255` under the usual launchers (818 -> 50).

Here code deep inside the solver raises :class:`EndRun`; only the command-line driver
(`pygadget2.main`) turns it into GADGET-2's message and exit status.  Kernels never raise it
(they return status codes that the drivers check), so MPI stays out of them.
"""


class EndRun(Exception):
    """Stop the run with GADGET-2's error level `code` after printing `message`.

    `message` is printed verbatim to stdout (GADGET-2 prints its messages with printf, so the
    text carries its own newlines).  `collective` is True when every rank detects the error
    together (GADGET-2's `endrun(0)` paths); otherwise one rank aborts the whole job.
    """

    def __init__(self, code: int, message: str = "", collective: bool = None):
        super().__init__(message)
        self.code = int(code)
        self.message = message
        self.collective = (self.code == 0) if collective is None else collective

    def __reduce__(self):  # picklable, so that one rank's error can be sent to the others
        return (EndRun, (self.code, self.message, self.collective))

    def exit_status(self) -> int:
        """The process exit status GADGET-2 gets for this error level (MPI_Abort(n) -> n & 255)."""
        return self.code & 255


def endrun_line(task: int, code: int) -> str:
    """GADGET-2's line for `endrun(code)` with code > 0."""
    return "task %d: endrun called with an error level of %d\n\n\n" % (task, code)
