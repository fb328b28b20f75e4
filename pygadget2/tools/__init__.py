"""Command-line tools around GADGET-2 snapshot files (built on :mod:`pygadget2.snapformat`):
``pygadget2-info`` (:mod:`.info`), ``pygadget2-convert`` (:mod:`.convert`), ``pygadget2-compare``
(:mod:`.compare`).  Each module has ``main(argv=None)`` returning the exit status."""
