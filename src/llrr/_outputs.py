"""Output paths: checked before the work starts, written whole or not at all.

* :func:`check_output` refuses an output that would overwrite an input, has the wrong extension, is a
  folder, or cannot be created, naming the user's path;
* :func:`transaction` writes several files into temporary names and renames them all at the end (on any
  failure, SIGINT or SIGTERM, nothing is left);
* :func:`output_folder` builds a whole folder beside the target and swaps it in, so a folder holds one
  complete run (an earlier run is replaced whole; a folder that is not an llrr output needs ``force``).

Files get the mode of the file they replace, or the umask (:func:`llrr.simulation.recording.new_file_mode`).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import stat
import tempfile
from pathlib import Path

from ._files import new_file_mode

__all__ = ["OutputError", "check_output", "check_output_folder", "transaction", "output_folder"]


class OutputError(ValueError):
    """An output path cannot be used; the message names it."""


def _same(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _writable_dir(folder: Path, what: Path) -> None:
    """The nearest existing ancestor of ``folder`` must be a writable folder."""
    p = folder
    while not p.exists():
        if p.parent == p:
            break
        p = p.parent
    if not p.is_dir():
        raise OutputError(f"{what}: cannot create it, {p} is a file, not a folder")
    if not os.access(p, os.W_OK | os.X_OK):
        raise OutputError(f"{what}: cannot write into {p} (permission denied)")


def check_output(path, *, inputs=(), suffixes=None, kind="output") -> Path:
    """Validate an output file path before any work; returns it as a Path."""
    path = Path(path)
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


#: a folder with this file is an llrr output folder, which a new run may replace whole
MARKER = "results.json"


def check_output_folder(out, *, force: bool = False) -> Path:
    """Validate an output folder before any work (see :func:`output_folder`)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: is a file; give a folder for the outputs")
    if out.is_dir() and any(out.iterdir()) and not (out / MARKER).exists() and not force:
        raise OutputError(f"{out}: folder exists and is not an llrr output folder (no {MARKER}); "
                          "choose another, empty it, or pass --force to replace it")
    _writable_dir(out.parent, out)
    if out.is_dir() and not os.access(out.parent, os.W_OK | os.X_OK):
        raise OutputError(f"{out}: cannot replace it, {out.parent} is not writable")
    return out


@contextlib.contextmanager
def output_folder(out, *, force: bool = False):
    """Yield a fresh temporary folder beside ``out``; on success it replaces ``out`` whole."""
    out = check_output_folder(out, force=force)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    except OSError as exc:
        raise OutputError(f"{out}: cannot create the output folder ({exc.strerror or exc})") from None
    old = None
    try:
        mask = os.umask(0o022)
        os.umask(mask)
        os.chmod(tmp, 0o777 & ~mask)
        yield tmp
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
            os.rmdir(old)
            os.replace(out, old)
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
        if old is not None and old.exists():
            shutil.rmtree(old, ignore_errors=True)


def file_mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)
