"""Atomic, durable file writes: a crash or an error never leaves a half-written dataset, checkpoint or
report under the real name, and what a killed writer leaves behind can be found and removed.

* :func:`atomic_write`: write to a temporary beside the target, fsync it, rename it over the target,
  fsync the folder (so the rename survives a power cut too).
* :func:`append_line`: append one line to a log and fsync it; a crash leaves at most an incomplete
  last line (no newline), which the log's reader drops.
* :func:`remove_stale_temporaries`: the temporaries a killed writer left in a folder.

Files are created with the user's umask, as ``open`` would create them.
"""

from __future__ import annotations

import errno
import os
import re
import time
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Iterator

# ".<target name>.<8 hex>.partial<suffix>"; and ".<target name>.<8 chars><suffix>", the mkstemp names
# that earlier versions used, so that their leftovers are found too.
_TEMPORARY = re.compile(r"\.(?P<name>.+)\.(?:[0-9a-f]{8}\.partial|[a-z0-9_]{8})(?P<suffix>\.[^.]+)")

TEST_PAUSE = "JAXSHIFT_TEST_PAUSE"
"""Environment variable of :func:`pause_for_test` (tests/test_crash.py); nothing in jaxshift sets it."""


def _temporary_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.urandom(4).hex()}.partial{path.suffix or '.tmp'}")


def is_temporary(name: str) -> bool:
    """Whether a file name is one of :func:`atomic_write`'s temporaries (this version's or an earlier one's)."""
    match = _TEMPORARY.fullmatch(name)
    return match is not None and match["suffix"] == (Path(match["name"]).suffix or ".tmp")


@contextmanager
def atomic_write(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` to write to; on success it is flushed to disk, renamed
    over ``path`` and the folder is synced, on any error it is removed and ``path`` is left as it was.

    The temporary name keeps ``path``'s suffix, so writers that add one (``np.savez`` adds ``.npz``)
    write exactly where they are told. A process killed while writing leaves the temporary;
    :func:`remove_stale_temporaries` finds it.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        temporary = _temporary_path(path)
        try:
            # Mode 0666 minus the umask, as open() creates files (mkstemp would make it 0600);
            # O_EXCL so that it is never someone else's file.
            os.close(os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
            break
        except FileExistsError:
            continue
    try:
        yield temporary
        with open(temporary, "rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    sync_folder(path.parent)


def sync_folder(folder: str | Path) -> None:
    """fsync a folder, so that a rename or a new file in it is on disk (POSIX; nothing elsewhere)."""
    if not hasattr(os, "O_DIRECTORY"):
        return
    descriptor = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(descriptor)
    except OSError as error:
        if error.errno not in (errno.EINVAL, errno.ENOTSUP):  # a file system that cannot sync folders
            raise
    finally:
        os.close(descriptor)


def append_line(path: str | Path, line: str, *, test_point: str | None = None) -> None:
    """Append ``line`` and a newline to ``path`` (created if absent) and fsync it.

    A crash can leave only an incomplete last line, without its newline. ``test_point`` names the
    append for :func:`pause_for_test`.
    """
    if "\n" in line:
        raise ValueError(f"{path}: a line to append must not contain a newline")
    path = Path(path)
    created = not path.exists()
    data = (line + "\n").encode("utf-8")
    with open(path, "ab") as handle:
        # Two writes into one buffer, i.e. one write to the file, unless the test hook flushes between them.
        handle.write(data[: len(data) // 2])
        if test_point is not None:
            pause_for_test(test_point, handle)
        handle.write(data[len(data) // 2:])
        handle.flush()
        os.fsync(handle.fileno())
    if created:
        sync_folder(path.parent)


def remove_stale_temporaries(folder: str | Path) -> list[tuple[Path, int]]:
    """Remove the temporaries of :func:`atomic_write` in ``folder`` (files of its naming pattern
    only); returns each removed path with its size in bytes.

    For a folder that one process owns (a run folder), at its start: any temporary there is then
    the leftover of a killed writer.
    """
    folder = Path(folder)
    removed = []
    if not folder.is_dir():
        return removed
    for entry in sorted(folder.iterdir()):
        if is_temporary(entry.name) and entry.is_file() and not entry.is_symlink():
            size = entry.stat().st_size
            entry.unlink(missing_ok=True)
            removed.append((entry, size))
    return removed


def pause_for_test(point: str, handle: IO | None = None) -> None:
    """Crash-test hook, inert unless the environment variable ``JAXSHIFT_TEST_PAUSE`` equals ``point``:
    then flush ``handle``, create the file named by ``JAXSHIFT_TEST_PAUSE_FILE`` and sleep, so that a
    test can SIGKILL the process exactly there (tests/test_crash.py)."""
    if os.environ.get(TEST_PAUSE) != point:
        return
    if handle is not None:
        handle.flush()
    Path(os.environ[f"{TEST_PAUSE}_FILE"]).write_text(point)
    time.sleep(600)  # the test kills the process long before
