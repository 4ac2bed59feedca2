"""Output paths: checked before the work starts, written whole or not at all.

* :func:`check_output` refuses an output that would overwrite an input, has the wrong extension, is a
  folder, or cannot be created, naming the user's path;
* :func:`transaction` writes several files into temporary names and renames them all at the end (on any
  failure, SIGINT or SIGTERM, nothing is left);
* :func:`output_folder` builds a whole folder beside the target and swaps it in, so a folder holds one
  complete run: llrr's own files of an earlier run (listed in its :data:`MANIFEST`) are replaced, the files the
  user added are carried over (hard links), and a user's file at a name the run writes is refused before the run;
  a non-empty folder that is not an llrr output needs ``force``;
* :func:`folder_lock` lets one run at a time write an output folder (``fcntl.flock`` on ``.NAME-llrr.lock``
  beside it); a second run is refused naming the holder, the lock of a killed run is taken over.

Files get the mode of the file they replace, or the umask (:func:`llrr._files.new_file_mode`).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import socket
import stat
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from ._files import new_file_mode

__all__ = ["OutputError", "check_output", "check_output_folder", "transaction", "output_folder", "folder_lock",
           "FolderLock", "lock_path", "recover_output_folder", "MANIFEST"]


class OutputError(ValueError):
    """An output path cannot be used; the message names it."""


def _same(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _within(path: Path, folder: Path) -> bool:
    """``path`` is ``folder`` or lies inside it (both resolved, symbolic links followed)."""
    p, f = Path(os.path.realpath(path)), Path(os.path.realpath(folder))
    return p == f or f in p.parents


def _writable_dir(folder: Path, what: Path) -> None:
    """The nearest existing ancestor of ``folder`` must be a folder that a file can be created in.

    Creating (and removing) a probe file is the only test that holds for root, read-only mounts and /proc.
    """
    p = folder
    while not p.exists():
        if p.parent == p:
            break
        p = p.parent
    if not p.is_dir():
        raise OutputError(f"{what}: cannot create it, {p} is a file, not a folder")
    if not os.access(p, os.W_OK | os.X_OK):
        raise OutputError(f"{what}: cannot write into {p} (permission denied)")
    try:
        fd, probe = tempfile.mkstemp(prefix=".llrr-probe.", dir=p)
    except OSError as exc:
        raise OutputError(f"{what}: cannot write into {p} ({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(probe)


def check_output(path, *, inputs=(), others=(), suffixes=None, kind="output") -> Path:
    """Validate an output file path before any work; returns it as a Path.

    ``inputs`` are files the run reads (also their ``.json`` sidecars); ``others`` are the run's other outputs,
    ``(path, what)`` for a file and ``(path, what, "folder")`` for a folder whose whole content is the run's.
    """
    path = Path(path)
    for other, what, *folder in others:
        other = Path(other)
        if _same(path, other) or Path(os.path.realpath(path)) == Path(os.path.realpath(other)):
            raise OutputError(f"{path}: the {kind} would overwrite the run's own {what} {other}; choose another "
                              "name")
        if folder and _within(path, other):
            raise OutputError(f"{path}: the {kind} would be written into the run's own {what} {other}; choose "
                              "another place")
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise OutputError(f"{path}: unsupported {kind} format {path.suffix or '(no extension)'!r}; use "
                          + " or ".join(suffixes))
    if path.is_dir():
        raise OutputError(f"{path}: is a folder; give a file name for the {kind}")
    for i in inputs:
        if i is None:
            continue
        i = Path(i)
        for inp in (i, i.with_name(i.name + ".json")):
            if _same(path, inp) or path.resolve() == inp.resolve():
                raise OutputError(f"{path}: the {kind} would overwrite the input {inp}; choose another name")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(f"{path}: cannot overwrite it (permission denied)")
    _writable_dir(path.parent, path)
    return path


@contextlib.contextmanager
def transaction(*paths):
    """Yield temporary paths for ``paths``; rename all of them into place only if the block succeeds."""
    paths = [Path(p) for p in paths]
    tmps = []
    current = None
    try:
        for p in paths:
            current = p
            p.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=p.suffix, dir=p.parent)
            os.close(fd)
            tmps.append(Path(tmp))
        current = None
        try:
            yield tmps
        except OSError as exc:  # a write failed: name the user's file, not the temporary one
            if exc.filename is not None and Path(exc.filename) in tmps:
                user = paths[tmps.index(Path(exc.filename))]
                raise OutputError(f"{user}: cannot write it ({exc.strerror})") from None
            raise
        for p, t in zip(paths, tmps):
            current = p
            os.chmod(t, new_file_mode(p))
            os.replace(t, p)
    except OSError as exc:
        if current is None:
            raise
        raise OutputError(f"{current}: cannot write it ({exc.strerror or exc})") from None
    finally:
        for t in tmps:
            if t.exists():
                t.unlink()


#: an llrr output folder written before manifests had this file (its llrr files are known by their names)
MARKER = "results.json"
#: the list of an output folder's own files (written last, with the run): ``{"llrr_version", "kind", "files"}``
MANIFEST = "manifest.json"
#: a folder with more entries than this that are not llrr's is not carried over into a new run
MAX_USER_ENTRIES = 10_000


def _entries(folder: Path) -> tuple[list[str], list[str]]:
    """(files, folders) below ``folder``, relative POSIX paths (a symbolic link is a file, never followed)."""
    files, dirs = [], []

    def unreadable(exc):  # a folder whose content is unknown would be lost with the old folder
        raise OutputError(f"{exc.filename}: cannot read it ({exc.strerror}), so a new run could not keep it; "
                          "give another folder for the outputs")

    for root, dnames, fnames in os.walk(folder, onerror=unreadable):
        rel = Path(root).relative_to(folder)
        for d in list(dnames):
            if os.path.islink(os.path.join(root, d)):  # a link to a folder is carried over as a link
                dnames.remove(d)
                fnames.append(d)
            else:
                dirs.append((rel / d).as_posix())
        files += [(rel / f).as_posix() for f in fnames]
        if len(files) + len(dirs) > MAX_USER_ENTRIES:
            raise OutputError(f"{folder}: holds more than {MAX_USER_ENTRIES} files; give an empty or new folder "
                              "for the outputs")
    return files, dirs


def _owned(folder: Path, kind: str, legacy) -> set[str] | None:
    """The files of ``folder`` that an earlier llrr run wrote; ``None``: not an llrr output folder."""
    man = folder / MANIFEST
    if man.is_file() and not man.is_symlink():
        try:
            d = json.loads(man.read_text())
            if isinstance(d, dict) and d.get("kind") == kind and isinstance(d.get("files"), list) \
                    and all(isinstance(f, str) for f in d["files"]):
                return {f for f in d["files"] if not Path(f).is_absolute() and ".." not in Path(f).parts} | {MANIFEST}
        except (OSError, ValueError):
            pass
    if (folder / MARKER).is_file():  # written by an llrr before manifests: its names are llrr's
        return set(legacy) | {MARKER}
    return None


@dataclass(frozen=True)
class FolderPlan:
    """What a run into an output folder keeps: the user's files and folders (relative paths)."""

    out: Path  # the user's path (messages)
    real: Path  # the folder itself, symbolic links resolved
    keep_files: tuple
    keep_dirs: tuple


def _parents(paths) -> set[str]:
    """Every folder above the relative paths ``paths``."""
    return {p.as_posix() for f in paths for p in Path(f).parents if p != Path(".")}


def _clashes(files, dirs, writes) -> list[str]:
    """The user's entries at a path the run writes as a file, or needs as a folder."""
    writes = set(writes)
    needed = _parents(writes)
    return sorted({f for f in files if f in writes or f in needed} | {d for d in dirs if d in writes})


def _plan(out: Path, real: Path, force: bool, kind: str, writes, legacy, before: bool) -> FolderPlan:
    if not real.is_dir():
        return FolderPlan(out, real, (), ())
    files, dirs = _entries(real)
    owned = _owned(real, kind, legacy)
    if owned is None and (files or dirs) and not force:
        raise OutputError(f"{out}: folder exists and is not an llrr output folder (no {MANIFEST}); choose another, "
                          "empty it, or pass --force to write into it (its files are kept)")
    owned = owned or set()
    user_files = [f for f in files if f not in owned]
    # a folder is kept if it holds a user's file, or is empty and not one of llrr's
    holding_user, non_empty, llrr_dirs = _parents(user_files), _parents(files + dirs), _parents(owned)
    user_dirs = [d for d in dirs if d in holding_user or (d not in non_empty and d not in llrr_dirs)]
    clash = _clashes(user_files, user_dirs, writes)
    if clash:
        shown = ", ".join(clash[:5]) + (f" and {len(clash) - 5} more" if len(clash) > 5 else "")
        raise OutputError(f"{out}: {'a run' if before else 'the run'} would overwrite {shown}, which llrr did not "
                          "write; move them away or choose another folder" + ("" if before else
                                                                               " (nothing was changed)"))
    return FolderPlan(out, real, tuple(user_files), tuple(user_dirs))


def _current_folder_inside(real: Path) -> bool:
    try:
        cwd = Path(os.path.realpath(os.getcwd()))
    except OSError:
        return False
    return cwd == real or real in cwd.parents


def check_output_folder(out, *, force: bool = False, kind: str = "reproduce", writes=(), legacy=()) -> FolderPlan:
    """Validate an output folder before any work (see :func:`output_folder`); returns what a run keeps.

    ``writes``: the relative paths the run will write; ``legacy``: the names an llrr without manifests wrote.
    """
    out = Path(out)
    real = Path(os.path.realpath(out))
    if real.exists() and not real.is_dir():
        raise OutputError(f"{out}: is a file; give a folder for the outputs")
    if real.parent == real:
        raise OutputError(f"{out}: cannot replace the root folder; give a folder for the outputs")
    if real.is_dir() and os.path.ismount(real):
        raise OutputError(f"{out}: is a mount point, which a run cannot replace whole; give a folder inside it")
    if _current_folder_inside(real):
        raise OutputError(f"{out}: is the current folder (or holds it), which a run replaces whole; run it from "
                          f"outside, e.g. cd {real.parent} && llrr ... --out {real.name}")
    plan = _plan(out, real, force, kind, writes, legacy, before=True)
    _writable_dir(real.parent, out)
    return plan


def _carry_over(plan: FolderPlan, into: Path) -> None:
    """Hard-link (or copy) the user's files and folders of ``plan.real`` into ``into``."""
    for d in plan.keep_dirs:
        (into / d).mkdir(parents=True, exist_ok=True)
        shutil.copystat(plan.real / d, into / d, follow_symlinks=False)
    for f in plan.keep_files:
        src, dst = plan.real / f, into / f
        dst.parent.mkdir(parents=True, exist_ok=True)
        try:
            if src.is_symlink():
                os.symlink(os.readlink(src), dst)
            else:
                os.link(src, dst, follow_symlinks=False)
        except OSError as exc:
            if src.is_symlink() or not src.is_file():
                raise OutputError(f"{plan.out / f}: cannot carry it over into the new run ({exc.strerror or exc}); "
                                  "move it away") from None
            shutil.copy2(src, dst)  # another file system or no hard links: a copy


def _write_manifest(tmp: Path, kind: str) -> None:
    from ._version import __version__

    files, _ = _entries(tmp)
    text = json.dumps({"llrr_version": __version__, "kind": kind, "files": sorted(files)}, indent=1)
    (tmp / MANIFEST).write_text(text)
    os.chmod(tmp / MANIFEST, new_file_mode(tmp / MANIFEST))


@contextlib.contextmanager
def output_folder(out, *, force: bool = False, kind: str = "reproduce", writes=(), legacy=()):
    """Yield a fresh temporary folder beside ``out``; on success it replaces ``out`` whole.

    The run's files are listed in ``MANIFEST``; the user's files of the earlier folder (everything its manifest
    does not list) are carried over, and a user's file at a name the run wrote is refused (nothing changed).
    """
    plan = check_output_folder(out, force=force, kind=kind, writes=writes, legacy=legacy)
    out, real = plan.out, plan.real
    try:
        real.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{real.name}.", dir=real.parent))
    except OSError as exc:
        raise OutputError(f"{out}: cannot create the output folder ({exc.strerror or exc})") from None
    old = None
    try:
        mask = os.umask(0o022)
        os.umask(mask)
        os.chmod(tmp, stat.S_IMODE(real.stat().st_mode) if real.is_dir() else 0o777 & ~mask)
        yield tmp
        written, _ = _entries(tmp)
        plan = _plan(out, real, force, kind, written + [MANIFEST], legacy, before=False)  # as it is now
        _write_manifest(tmp, kind)
        _carry_over(plan, tmp)
        if real.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{real.name}.old.", dir=real.parent))
            os.rmdir(old)
            os.replace(real, old)
        os.replace(tmp, real)
    except OSError as exc:
        raise OutputError(f"{out}: cannot write the output folder ({exc.strerror or exc})") from None
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
        if old is not None and old.exists():
            shutil.rmtree(old, ignore_errors=True)


#: the names :func:`tempfile.mkdtemp` gives output_folder's temporary folders: ``.NAME.`` or ``.NAME.old.`` + 8
_TMP_CHARS = frozenset("abcdefghijklmnopqrstuvwxyz0123456789_")


def recover_output_folder(out) -> list[str]:
    """After taking over the lock of a killed run: clean up what :func:`output_folder` left beside ``out``.

    A killed run can leave its temporary folder (an incomplete run: removed) and, if it died between the two
    renames of the swap, the earlier run renamed away while ``out`` is missing (renamed back). Returns notes.
    """
    real = Path(os.path.realpath(out))
    notes = []
    if not real.parent.is_dir():
        return notes
    tmps, olds = [], []
    for p in real.parent.iterdir():
        rest = p.name[len(real.name) + 2:] if p.name.startswith(f".{real.name}.") else None
        if rest is None or not p.is_dir() or p.is_symlink():
            continue
        if rest.startswith("old.") and len(rest) == 12 and set(rest[4:]) <= _TMP_CHARS:
            olds.append(p)
        elif len(rest) == 8 and set(rest) <= _TMP_CHARS:
            tmps.append(p)
    if not real.exists() and olds:
        keep = max(olds, key=lambda p: p.stat().st_mtime)
        os.replace(keep, real)
        olds.remove(keep)
        notes.append(f"{out}: put back the earlier run, which the killed run had moved to {keep.name}")
    for p in tmps + olds:
        shutil.rmtree(p, ignore_errors=True)
        notes.append(f"{out}: removed {p.name}, left by the killed run")
    return notes


# ------------------------------------------------------------------------------------------ one run per folder
def lock_path(out) -> Path:
    """The lock file of the output folder ``out``: ``.NAME-llrr.lock`` beside it (the folder itself is swapped;
    not ``.NAME.*``, the temporary folders' names)."""
    real = Path(os.path.realpath(out))
    return real.parent / f".{real.name}-llrr.lock"


@dataclass(frozen=True)
class FolderLock:
    """A held lock; ``previous`` is the record of a holder that ended without releasing it (e.g. kill -9)."""

    folder: Path
    path: Path
    previous: dict | None

    def previous_text(self) -> str:
        return "" if self.previous is None else _holder(self.previous)


def _record() -> dict:
    return {"llrr_lock": 1, "pid": os.getpid(), "host": socket.gethostname(),
            "started": time.strftime("%Y-%m-%d %H:%M:%S %z"), "command": " ".join(["llrr", *sys.argv[1:]])[:500]}


def _holder(rec: dict | None) -> str:
    if not rec:
        return "details not written yet"
    text = f"PID {rec.get('pid', '?')}"
    if rec.get("host") and rec.get("host") != socket.gethostname():
        text += f" on {rec['host']}"
    if rec.get("started"):
        text += f", started {rec['started']}"
    if rec.get("command"):
        text += f": {rec['command']}"
    return text


def _read_record(fd: int) -> tuple[dict | None, bool]:
    """(record, is ours): an empty file is an llrr lock without a record."""
    data = os.pread(fd, 65536, 0)
    if not data.strip():
        return None, True
    try:
        rec = json.loads(data)
    except ValueError:
        return None, False
    return (rec, True) if isinstance(rec, dict) and rec.get("llrr_lock") == 1 else (None, False)


def _refuse_if_held(out: Path, path: Path) -> None:
    """Raise the "in use" error if ``path`` (opened read-only: flock needs no write access) is locked."""
    import fcntl

    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError:
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            rec, _ = _read_record(fd)
            raise OutputError(f"{out}: in use by another llrr run ({_holder(rec)}); wait for it to end or stop it, "
                              "then try again") from None
        except OSError:
            return
    finally:
        os.close(fd)


@contextlib.contextmanager
def folder_lock(out):
    """Hold the output folder ``out`` for one run: ``fcntl.flock`` on :func:`lock_path`.

    A second run is refused with :class:`OutputError` naming the holder (PID, host, start time, command). The
    kernel releases a killed holder's lock, so it is taken over; :attr:`FolderLock.previous` then names it. The
    lock file is created without following symbolic links, and a file there that is not an llrr lock is refused.
    """
    import fcntl

    out = Path(out)
    path = lock_path(out)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out}: cannot create {path.parent} ({exc.strerror or exc})") from None
    flags = os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC
    while True:
        try:
            fd = os.open(path, flags, 0o666)
        except OSError as exc:
            if exc.errno == errno.EACCES:  # another user's lock file: name its holder if it holds it
                _refuse_if_held(out, path)
            why = "a symbolic link" if exc.errno == errno.ELOOP else (exc.strerror or str(exc))
            raise OutputError(f"{out}: cannot open its lock file {path} ({why}); remove it if no llrr run "
                              "uses the folder") from None
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                raise OutputError(f"{out}: its lock file {path} is not a regular file; remove it")
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                rec, _ = _read_record(fd)
                raise OutputError(f"{out}: in use by another llrr run ({_holder(rec)}); wait for it to end or "
                                  "stop it, then try again") from None
            except OSError as exc:
                raise OutputError(f"{out}: cannot lock {path} ({exc.strerror or exc})") from None
            st = os.fstat(fd)
            try:
                now = os.stat(path, follow_symlinks=False)
            except FileNotFoundError:
                now = None
            if now is None or (now.st_dev, now.st_ino) != (st.st_dev, st.st_ino):
                os.close(fd)  # its holder removed it as we opened it: lock the new one
                continue
            previous, ours = _read_record(fd)
            if not ours:
                raise OutputError(f"{out}: {path} exists and is not an llrr lock file; remove it if it is not "
                                  "yours")
        except BaseException:
            os.close(fd)
            raise
        break
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(_record()).encode(), 0)
        yield FolderLock(out, path, previous)
    finally:
        try:  # remove it while holding it (a waiter that opened it sees another inode and retries)
            now = os.stat(path, follow_symlinks=False)
            if (now.st_dev, now.st_ino) == (os.fstat(fd).st_dev, os.fstat(fd).st_ino):
                os.unlink(path)
        except OSError:
            pass
        os.close(fd)


def file_mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)
