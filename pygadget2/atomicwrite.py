"""Writing a file under a hidden temporary name and renaming it when complete (pygadget2's
crash safety for snapshots; GADGET-2's `io.c` writes the final name directly, so a crash or a
full disk leaves a torn snapshot there; spec: formats.md §2 for the file names).

* :func:`temp_name` – `<dir>/.<name>.tmp<pid>@<host>`: the writing process and its host are in
  the name, so a later writer can tell a stale temporary file from a live one;
* :class:`AtomicFile` – the context manager the snapshot writers use; an OS error while
  creating, writing or renaming becomes a :class:`WriteError` naming the file, the temporary
  file and the OS's reason (strerror: "No space left on device"), and the temporary file is
  removed;
* :func:`remove_stale_temps` – removes the temporary files of earlier writers of the same
  targets that were killed or whose rename failed: only names of this host whose process is
  no longer alive (a live writer's file, or one of another host, is never touched).
"""

import os
import re
import socket
import sys


def _host():
    return socket.gethostname().replace("/", "_")


def temp_name(path, pid=None):
    """The hidden temporary name `path` is written under before being renamed to it."""
    head, tail = os.path.split(str(path))
    return os.path.join(head, ".%s.tmp%d@%s" % (tail, os.getpid() if pid is None else pid, _host()))


def _temp_pattern(target_regex):
    return re.compile(r"^\.(%s)\.tmp(\d+)@(.+)$" % target_regex)


def pid_alive(pid) -> bool:
    """Whether process `pid` exists on this host (a process of another user counts as alive)."""
    if pid <= 0:
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


def remove_stale_temps(directory, target_regex) -> list:
    """Remove `directory`'s temporary files of targets matching `target_regex` (a regular
    expression for the final file name) left by dead processes of this host; returns them."""
    pattern = _temp_pattern(target_regex)
    host = _host()
    try:
        entries = os.listdir(directory or ".")
    except OSError:
        return []
    removed = []
    for entry in entries:
        match = pattern.match(entry)
        if not match or match.group(3) != host:
            continue
        pid = int(match.group(2))
        if pid == os.getpid() or pid_alive(pid):
            continue
        path = os.path.join(directory, entry)
        try:
            os.remove(path)
        except OSError:
            continue
        removed.append(path)
        sys.stderr.write("pygadget2: removed the stale temporary file '%s' (its writer, process %d, "
                         "is no longer running)\n" % (path, pid))
    return removed


def os_reason(err: OSError) -> str:
    """The OS's text for `err` (strerror of its errno; h5py's errors carry errno too)."""
    if err.errno:
        return os.strerror(err.errno)
    return err.strerror or str(err)


class WriteError(OSError):
    """Writing `path` failed: `stage` is "open" (the temporary file could not be created),
    "write" or "rename"; `reason` the OS's text for it."""

    def __init__(self, path, tmp, stage, err: OSError):
        self.path, self.tmp, self.stage, self.reason = path, tmp, stage, os_reason(err)
        super().__init__(err.errno, self.reason)

    def __str__(self):
        what = {"open": "cannot create the temporary file '%s' for '%s'" % (self.tmp, self.path),
                "write": "cannot write '%s' (as the temporary file '%s', now removed)" % (self.path, self.tmp),
                "rename": "cannot rename the complete temporary file '%s' to '%s'" % (self.tmp, self.path)}
        return "%s: %s" % (what[self.stage], self.reason)


class AtomicFile:
    """Context manager: a path to write to (hidden temp name) that is renamed to `path` on
    success and removed on error, so the real name never holds a torn file.  Stale temporary
    files of `path` are removed first; OS errors leave as :class:`WriteError`."""

    def __init__(self, path):
        self.path = str(path)
        self.tmp = temp_name(self.path)

    def __enter__(self):
        head, tail = os.path.split(self.path)
        remove_stale_temps(head, re.escape(tail))
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            try:
                os.replace(self.tmp, self.path)
            except OSError as err:
                self._remove_tmp()
                raise WriteError(self.path, self.tmp, "rename", err) from err
            return False
        created = os.path.exists(self.tmp)
        self._remove_tmp()
        if isinstance(exc, OSError) and not isinstance(exc, WriteError):
            raise WriteError(self.path, self.tmp, "write" if created else "open", exc) from exc
        return False

    def _remove_tmp(self):
        try:
            os.remove(self.tmp)
        except OSError:
            pass
