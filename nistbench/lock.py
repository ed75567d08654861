"""One command at a time per folder: a lock file that a writing command holds for its whole life.

``record`` holds its dataset folder, ``eval`` and ``online`` their results folder, ``label`` its label folder:
``FOLDER/.nistbench.lock``, locked with ``fcntl.flock`` and holding the holder's pid and command line. A second
command on the same folder stops at once with one line naming that pid and command (:class:`FolderLocked`).
The kernel releases a flock when its holder dies, so a lock file left by a killed command is simply taken over.
The holder removes the file when it is done (still locked, and a new holder checks that the file it locked is
the one at the path, so two commands never hold two files of one name), and the folder too if the lock
created it and nothing was written there (``eval`` of a mistyped dataset leaves no empty results folder).

Locks are re-entrant within a process (``record`` holds the folder and ``record_dataset`` takes it again), and
the descriptor is not inherited: worker processes never hold a lock, their parent does.
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from nistbench.errors import NistbenchError

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows: no flock, the folder is not locked
    fcntl = None

LOCK_FILE = ".nistbench.lock"

_held: dict[str, list] = {}  # resolved lock path -> [fd, depth, folders the lock created]
_guard = threading.Lock()


class FolderLocked(NistbenchError):
    """Another process holds the folder's lock."""


def lock_path(folder: str | Path) -> Path:
    return Path(folder) / LOCK_FILE


def _command() -> str:
    argv = list(sys.argv)
    if argv and os.path.basename(argv[0]) in ("nistbench", "__main__.py"):
        argv[0] = "nistbench"
    return " ".join(argv) or "python"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def holder(folder: str | Path) -> tuple[int | None, str]:
    """(pid, command) written in the folder's lock file; (None, "") if it names none."""
    try:
        text = lock_path(folder).read_text(errors="replace")
    except OSError:
        return None, ""
    first, _, command = text.partition("\n")
    try:
        return int(first.strip()), command.strip()
    except ValueError:
        return None, ""


def _refusal(folder: Path) -> FolderLocked:
    pid, command = holder(folder)
    if pid is None:
        who = "another process (it has not written its pid yet)"
    elif _alive(pid):
        who = f"pid {pid} ({command or 'unknown command'})"
    else:  # the kernel keeps a flock while any descriptor of it is open, e.g. in a child of the dead holder
        who = f"a process that pid {pid} ({command or 'unknown command'}, no longer running) left behind"
    return FolderLocked(f"{folder} is in use by {who}; wait for it to finish or stop it, then run this again")


def _missing_parents(folder: Path) -> list[Path]:
    """``folder`` and its ancestors that do not exist yet, outermost first."""
    missing = []
    for d in (folder, *folder.parents):
        if d.exists():
            break
        missing.append(d)
    return missing[::-1]


def _open_locked(folder: Path, key: str) -> int:
    """A descriptor of the folder's lock file, flock'ed; retried while a releasing holder removes the file
    (a lock on a file no longer at ``key`` would lock nothing)."""
    for _ in range(100):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            fd = os.open(key, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
        except FileNotFoundError:  # the folder was just removed by a holder that created it: again
            continue
        except OSError as exc:
            raise NistbenchError(f"cannot lock the folder ({exc.strerror})", path=folder) from None
        try:
            if fcntl is not None:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            here, ours = os.stat(key), os.fstat(fd)
        except BlockingIOError:
            os.close(fd)
            raise _refusal(folder) from None
        except FileNotFoundError:  # unlinked by its releasing holder between our open and flock
            os.close(fd)
            continue
        except BaseException:
            os.close(fd)
            raise
        if (here.st_dev, here.st_ino) == (ours.st_dev, ours.st_ino):
            return fd
        os.close(fd)  # replaced by a newer file: lock that one
    raise NistbenchError("cannot lock the folder (its lock file keeps changing)", path=folder)


def acquire(folder: str | Path) -> None:
    """Lock ``folder`` (created if missing) for this process, or raise :class:`FolderLocked`."""
    folder = Path(folder)
    created = _missing_parents(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise NistbenchError(f"cannot create the folder ({exc.strerror})", path=folder) from None
    key = str(lock_path(folder).resolve())
    with _guard:
        if key in _held:
            _held[key][1] += 1
            return
        try:
            fd = _open_locked(folder, key)
        except BaseException:
            _remove_empty(created)
            raise
        # ours now: a lock file a killed holder left (its pid still in it) is taken over
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n{_command()}\n".encode(errors="replace"), 0)
        _held[key] = [fd, 1, created]


def _remove_empty(folders: list[Path]) -> None:
    """Remove the folders this lock created, innermost first, as long as they are empty (nothing was written)."""
    for d in reversed(folders):
        try:
            d.rmdir()
        except OSError:
            break


def release(folder: str | Path) -> None:
    key = str(lock_path(folder).resolve())
    with _guard:
        entry = _held.get(key)
        if entry is None:
            return
        entry[1] -= 1
        if entry[1] > 0:
            return
        del _held[key]
        fd, _, created = entry
        try:
            os.unlink(key)  # while still locked: a process that opened it before retries on the new file
        except OSError:
            pass
        finally:
            if fcntl is not None:
                fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)
        _remove_empty(created)


@contextmanager
def folder_lock(folder: str | Path) -> Iterator[Path]:
    """Hold ``folder``'s lock for the ``with`` block (see the module docstring)."""
    acquire(folder)
    try:
        yield Path(folder)
    finally:
        release(folder)


__all__ = ["LOCK_FILE", "FolderLocked", "acquire", "folder_lock", "holder", "lock_path", "release"]
