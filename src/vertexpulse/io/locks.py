"""Output targets: checked before any work, locked while written, cleaned of dead writers' files.

Every command that writes a file (or a folder of files) does three things with it, in this order,
before it computes anything:

1. :func:`check_output`: the target's folder exists; the target does not name a directory (a
   trailing slash, or an existing directory, is refused with the file name to give instead); it
   is absent or a regular file (a device, a fifo or a socket is never replaced); it is not one of
   the inputs (same inode, so a hard link or another spelling of the input is caught too).
2. :func:`output_lock`: an exclusive lock on the target, held until the end. The lock is a file
   beside the target, ``.NAME.lock``, locked with ``flock`` through the ``filelock`` library and
   holding the writer's pid; it is taken with timeout 0, so a second writer fails at once with
   :class:`OutputLockedError` naming the lock file and the other writer's pid, and removed when
   the writer is done. A writer that is killed leaves its lock file unlocked (the kernel drops the
   ``flock`` with the process), and the next writer takes it.
3. Under the lock, :func:`remove_stale_temporaries`: the temporary files
   (``.NAME.XXXXXXXX.tmp.SUFFIX``) that :func:`vertexpulse.io.formats.atomic_path` leaves when
   its writer is killed before the rename are removed. They can only be a dead writer's: a live
   one would hold the lock.

Locks are re-entrant within one process (a sweep locks its points folder, and so does the
library's :func:`vertexpulse.app.sweep.run_points` it calls).
"""

from __future__ import annotations

import glob
import os
import re
import stat
from contextlib import contextmanager
from pathlib import Path

from filelock import FileLock, Timeout

from vertexpulse.errors import OutputError, OutputLockedError

__all__ = ["OutputError", "OutputLockedError", "check_output", "lock_path", "output_lock",
           "stale_temporaries", "remove_stale_temporaries"]


#: What a file of :func:`vertexpulse.io.formats.atomic_path` is called while it is written:
#: ``.NAME.`` + the random part of :func:`tempfile.mkstemp` + ``.tmp`` + the target's suffix.
TEMPORARY = re.compile(r"^\.(?P<name>.+)\.[A-Za-z0-9_]+\.tmp(?P<suffix>\.[^.]*)?$")

_KINDS = {stat.S_IFCHR: "a character device", stat.S_IFBLK: "a block device",
          stat.S_IFIFO: "a fifo", stat.S_IFSOCK: "a socket", stat.S_IFDIR: "a directory"}

#: Locks held by this process: lock path -> [FileLock, depth].
_HELD: dict[str, list] = {}


def _kind(st: os.stat_result) -> str:
    return _KINDS.get(stat.S_IFMT(st.st_mode), "not a regular file")


def check_output(path, *, inputs=(), folder: bool = False, where: str = "-o",
                 default_name: str | None = None) -> Path:
    """Check an output target before any work (module notes, step 1).

    Parameters
    ----------
    path : str or os.PathLike
        The target (a file, or a folder when ``folder``).
    inputs : iterable of path
        Files read by the same command; the target must not be one of them (same inode).
    folder : bool
        The target is a folder of outputs: absent or a directory.
    where : str
        How the messages name the target (the flag that gave it).
    default_name : str, optional
        The file name the messages suggest when ``path`` names a directory.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    OutputError
        Naming ``where``, the path and what is wrong; nothing has been written.
    """
    text = os.fspath(path)
    out = Path(text)
    name = f"{where} {text}"
    last = os.path.basename(text.rstrip("/" + os.sep)) if text.rstrip("/" + os.sep) else text
    if last not in (".", ".."):
        _check_name_lengths(out, name, folder)      # (a stat of a longer name raises)
    if not folder and (text.endswith(("/", os.sep)) or last in (".", "..") or out.is_dir()):
        hint = f" (e.g. {where} {out / default_name})" if default_name else ""
        exists = ("an existing directory" if out.is_dir() else
                  "a directory (trailing slash)" if text.endswith(("/", os.sep)) else
                  f"a directory ('{last}')")
        raise OutputError(f"{name}: names {exists}; give the output file's name{hint}")
    via = ""
    if os.path.islink(text):
        # the output is the link's target (written in place of it, as cp does); the link stays
        out = Path(os.path.realpath(text))
        via = f" (the target of the symbolic link {text})"
        _check_name_lengths(out, name, folder)
    parent = out.parent
    if not parent.is_dir():
        raise OutputError(f"{name}: the folder {parent}{via} does not exist")
    try:
        st = out.stat()
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise OutputError(f"{name}: cannot check it ({exc.strerror})") from None
    if st is not None:
        if folder and not stat.S_ISDIR(st.st_mode):
            kind = "a file" if stat.S_ISREG(st.st_mode) else _kind(st)
            raise OutputError(f"{name}: is {kind}, not a folder")
        if not folder and not stat.S_ISREG(st.st_mode):
            raise OutputError(f"{name}: is {_kind(st)}; refusing to replace it (give a regular "
                              "file's name)")
        for inp in inputs:
            try:
                same = inp is not None and os.path.samestat(st, os.stat(inp))
            except OSError:
                same = False
            if same:
                raise OutputError(f"{name}: is the input {os.fspath(inp)} itself; refusing to "
                                  "replace it (choose another output)")
    return out


#: Characters the write adds to an output's name: the temporary file it goes through
#: (``.NAME.XXXXXXXX.tmp.SUFFIX``, :func:`~vertexpulse.io.formats.atomic_path`) and the lock
#: (``.NAME.lock``), beside the suffix itself.
_NAME_OVERHEAD = len(".") + len(".XXXXXXXX") + len(".tmp")


def _check_name_lengths(out: Path, name: str, folder: bool) -> None:
    """Every component of ``out`` within the file system's NAME_MAX, the file name with room
    for the temporary file and the lock the write makes beside it (a name that only fails at
    the write would lose a finished run)."""
    probe = out.parent
    while probe != probe.parent:
        try:
            if probe.is_dir():
                break
        except OSError:                          # a component too long to stat
            pass
        probe = probe.parent
    try:
        name_max = os.pathconf(probe, "PC_NAME_MAX")
    except (OSError, ValueError):
        name_max = 255
    for part in out.parts[:-1]:
        if len(os.fsencode(part)) > name_max:
            raise OutputError(f"{name}: the folder name {part[:20]}... is "
                              f"{len(os.fsencode(part))} bytes long, more than the "
                              f"{name_max} this file system allows")
    n = len(os.fsencode(out.name))
    room = name_max - _NAME_OVERHEAD - (0 if folder else len(os.fsencode(out.suffix)))
    if n > room:
        raise OutputError(f"{name}: the file name is {n} bytes long; this file system allows "
                          f"{name_max}, and the write needs {name_max - room} of them for its "
                          f"temporary file: at most {room}")


def lock_path(path) -> Path:
    """The lock file of an output target: ``.NAME.lock`` beside it."""
    path = Path(path)
    return path.parent / f".{path.name}.lock"


def _temporary_of(tmp: Path) -> Path | None:
    """The target that the :func:`~vertexpulse.io.formats.atomic_path` temporary ``tmp``
    (``.NAME.RANDOM.tmpSUFFIX`` beside ``NAME``) belongs to, or None if it is not one."""
    m = TEMPORARY.match(tmp.name)
    if m is None or Path(m["name"]).suffix != (m["suffix"] or ""):
        return None
    return tmp.parent / m["name"]


def stale_temporaries(path, *, folder: bool = False) -> list[Path]:
    """The temporary files that :func:`~vertexpulse.io.formats.atomic_path` left for ``path``.

    Parameters
    ----------
    path : str or os.PathLike
        An output target (a file, or with ``folder`` a folder).
    folder : bool
        Also the temporaries of the files directly inside the folder ``path`` (not of its
        subfolders), except those whose target has a lock file of its own (:func:`lock_path`):
        a file in the folder that another writer is writing under its own lock.

    Returns
    -------
    list of pathlib.Path
        Only temporaries whose name carries exactly the target's name and suffix, so that
        ``x`` never claims the temporary of ``x.nc``.
    """
    path = Path(path)
    pattern = os.path.join(glob.escape(os.fspath(path.parent)), f".{glob.escape(path.name)}.*.tmp*")
    found = [Path(p) for p in glob.glob(pattern) if _temporary_of(Path(p)) == path]
    if folder and path.is_dir():
        for p in path.glob(".*.tmp*"):
            target = _temporary_of(p)
            if target is not None and p.is_file() and not lock_path(target).exists():
                found.append(p)
    return found


def remove_stale_temporaries(path, *, folder: bool = False) -> list[Path]:
    """Remove :func:`stale_temporaries` of ``path``; call it only under :func:`output_lock`
    (a live writer's temporary file would otherwise go). Returns the files removed."""
    gone = []
    for tmp in stale_temporaries(path, folder=folder):
        try:
            tmp.unlink()
        except FileNotFoundError:
            continue
        gone.append(tmp)
    return gone


def _write_pid(fd: int) -> None:
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)


def _read_pid(lock: Path) -> int | None:
    try:
        return int(lock.read_text(encoding="ascii").split()[0])
    except (OSError, ValueError, IndexError, UnicodeDecodeError):
        return None


def _acquire(lock: Path, target: str):
    created = not lock.exists()
    try:   # probe the folder: filelock reads an uncreatable lock file as a held lock
        os.close(os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644))
    except PermissionError as exc:
        where = (f"the lock {lock} belongs to someone else" if lock.exists()
                 else f"cannot write in the folder {lock.parent}")
        raise OutputError(f"{target}: {where} ({exc.strerror})") from None
    except OSError as exc:
        raise OutputError(f"{target}: cannot write in the folder {lock.parent} "
                          f"({exc.strerror})") from None
    for attempt in range(2):
        fl = FileLock(lock, timeout=0, on_acquired=_write_pid)
        try:
            fl.acquire()
            return fl
        except Timeout:
            pid = _read_pid(lock)
            if pid is None and not lock.exists() and attempt == 0:
                continue            # the other writer finished between the probe and the lock
            who = "another writer" if pid is None else f"another writer (pid {pid})"
            raise OutputLockedError(f"{target}: {who} is writing it (lock {lock}); wait for it "
                                    "to finish or choose another output", lock, pid) from None
        except OSError as exc:
            if created:                 # leave nothing behind that this probe made
                lock.unlink(missing_ok=True)
            raise OutputError(f"{target}: cannot lock {lock} ({exc.strerror})") from None
    raise AssertionError("unreachable")  # pragma: no cover


@contextmanager
def output_lock(path, *, folder: bool = False, where: str = "-o"):
    """Hold the exclusive lock of an output target, and remove the stale temporary files of dead
    writers once it is held (module notes, steps 2 and 3).

    Parameters
    ----------
    path : str or os.PathLike
        The target (checked first with :func:`check_output`).
    folder : bool
        The target is a folder: its stale temporaries are looked for inside it too.
    where : str
        How messages name the target.

    Yields
    ------
    pathlib.Path
        The target.

    Raises
    ------
    OutputLockedError
        Another live writer holds the lock (at once: no waiting).
    OutputError
        The lock file cannot be created (a read-only or missing folder).
    """
    path = Path(path)
    lock = lock_path(path)
    key = os.path.join(os.path.realpath(lock.parent), lock.name)
    held = _HELD.get(key)
    if held is not None:                       # re-entrant within this process
        held[1] += 1
        try:
            yield path
        finally:
            held[1] -= 1
        return
    fl = _acquire(lock, f"{where} {os.fspath(path)}")
    _HELD[key] = [fl, 1]
    try:
        remove_stale_temporaries(path, folder=folder)
        yield path
    finally:
        del _HELD[key]
        try:
            # what this writer's own work left (an interrupted sweep's workers, terminated in
            # the middle of a point's write): still under the lock, so no live writer's
            try:
                remove_stale_temporaries(path, folder=folder)
            except OSError:
                pass
            lock.unlink(missing_ok=True)       # unlink while held: a waiter sees a dead inode
        finally:
            fl.release()
