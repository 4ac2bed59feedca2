"""The session log: every accepted sample and its estimate, CSV, flushed at least once a second.

A flush is one ``write`` of whole lines (then ``fsync``), so after a crash the file holds every sample up to the
last flush and, at worst, nothing of the next: :func:`read_session` reads it back (dropping a torn last line,
which a crash of the machine, not of the process, can leave).  The columns ``time, q1..qn, [dq1..dqn,]
tau_a1..tau_an`` (numbered in the model's joint order; the paper's robot: n = 3) and the JSON sidecar
``<log>.json`` make it a recording ``llrr estimate`` reads (docs/recordings.md); the estimate columns are what the
page showed (docs/live.md).

The log and its companions (``<log>.json``, ``<log>.dropped.csv``, ``<log>.summary.json``) are new files: a
session never writes into an earlier one's, nor through a symbolic link.  Both CSV files are opened when the
session starts (a later shortage of file descriptors cannot stop them) and every write error is kept, not
raised: :attr:`SessionLog.error` says what fails (the page and the terminal show it), the rows wait (up to
:data:`MAX_PENDING_ROWS`) for the next flush, and a write cut short is truncated back to the last whole line.
"""

from __future__ import annotations

import functools

import io
import json
import os
from pathlib import Path

from .._outputs import OutputError, check_output, transaction
from ..model import JOINTS

__all__ = ["SessionLog", "read_session", "check_log_path", "companion_paths", "DROPPED_COLUMNS"]

DROPPED_COLUMNS = ["arrival_unix_s", "reason", "seq", "bytes"]
#: at most this many refused datagrams are written to ``<log>.dropped.csv`` (all are counted)
MAX_DROPPED_ROWS = 100_000
#: rows kept in memory while the log cannot be written (2 minutes at 1 kHz); older ones are then given up
MAX_PENDING_ROWS = 120_000
_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)


def companion_paths(path: Path) -> dict:
    """The files a session log ``path`` comes with: sidecar, refused datagrams, summary."""
    return {"sidecar": path.with_name(path.name + ".json"), "dropped": path.with_name(path.stem + ".dropped.csv"),
            "summary": path.with_name(path.stem + ".summary.json")}


def check_log_path(path) -> Path:
    """A new .csv log whose companions are new too: never overwrite or extend an earlier session (it is patient
    data), never write through a symbolic link (also a dangling one)."""
    path = check_output(path, suffixes=(".csv",), kind="session log")
    for p in (path, *companion_paths(path).values()):
        if os.path.lexists(p):
            what = "is a symbolic link" if os.path.islink(p) else "exists"
            raise OutputError(f"{p}: {what}; a session log and its companion files (.csv.json, .dropped.csv, "
                              ".summary.json) are never overwritten, choose another name")
    return path


@functools.lru_cache(maxsize=256)
def csv_field(text: str) -> str:
    """``text`` as one CSV field (RFC 4180): quoted, with its quotes doubled, when it holds a comma, a quote or a
    line break (a reason such as "sender's period off: 1.05 ms, +5 %" must not split the row)."""
    if any(c in text for c in ',"\n\r'):
        return '"' + text.replace('"', '""') + '"'
    return text


def sample_columns(has_dq: bool, n: int = len(JOINTS)) -> list[str]:
    """The log's columns for ``n`` joints, numbered 1..n in the model's joint order (the paper's robot: 3)."""
    def num(name):
        return [f"{name}{j}" for j in range(1, n + 1)]

    cols = ["time", *num("q")] + (num("dq") if has_dq else []) + num("tau_a")
    return cols + ["seq", "arrival_unix_s", *num("tau_int_hat"), *num("display"), "valid", "reason"]


def _open_new(path: Path) -> int:
    try:
        return os.open(path, _FLAGS, 0o666)  # umask applies
    except OSError as exc:
        raise OutputError(f"{path}: cannot create it ({exc.strerror or exc})") from None


class _Out:
    """One append-only file: the bytes written so far (always whole lines), the current error ("" once a write
    succeeds again) and the first one."""

    def __init__(self, path: Path, fd: int):
        self.path, self.fd = path, fd
        self.size = 0  # bytes on disk, a whole number of lines
        self.error = ""
        self.first_error = ""
        self.n_errors = 0
        self.closed = False

    def _fail(self, what: str, exc: OSError) -> None:
        self.n_errors += 1
        self.error = f"{self.path}: cannot {what} ({exc.strerror or exc})"
        self.first_error = self.first_error or self.error

    def write(self, data: bytes) -> bool:
        """Append ``data`` whole, or nothing (a write cut short is truncated back); False and ``error`` on failure."""
        view = memoryview(data)
        done = 0
        try:
            while done < len(data):
                done += os.write(self.fd, view[done:])
        except OSError as exc:
            self._fail("write", exc)
            if done:
                try:
                    os.ftruncate(self.fd, self.size)
                except OSError:
                    pass
            return False
        self.size += done
        self.error = ""
        return True

    def sync(self) -> None:
        if self.closed:
            return
        try:
            os.fsync(self.fd)
        except OSError as exc:
            if self.closed:  # closed by the session's end while a flusher's sync ran in its thread
                return
            self._fail("sync", exc)

    def close(self) -> None:
        self.closed = True
        try:
            os.close(self.fd)
        except OSError:
            pass


class SessionLog:
    """Append-only CSV of the session (``rows`` are tuples in :func:`sample_columns` order)."""

    def __init__(self, path, sidecar: dict):
        self.path = check_log_path(path)
        c = companion_paths(self.path)
        self.dropped_path = c["dropped"]
        self.sidecar_path = c["sidecar"]
        self.sidecar = dict(sidecar)
        created = []
        try:
            with transaction(self.sidecar_path) as (tmp,):
                tmp.write_text(json.dumps(self.sidecar, indent=2))
            created.append(self.sidecar_path)
            self._log = _Out(self.path, _open_new(self.path))
            created.append(self.path)
            self._drop = _Out(self.dropped_path, _open_new(self.dropped_path))
            created.append(self.dropped_path)
        except BaseException:
            if len(created) == 2:
                os.close(self._log.fd)
            for p in created:  # whole or not at all
                try:
                    os.unlink(p)
                except OSError:
                    pass
            raise
        self._drop.write((",".join(DROPPED_COLUMNS) + "\n").encode())
        self._rows: list = []
        self._dropped: list = []
        self.n_dropped_rows = 0
        self.n_given_up = 0  # rows never written (the log failed for longer than MAX_PENDING_ROWS)
        self.header_written = False
        self._header = None
        self.n_written = 0
        self.closed = False
        self.summary_error = ""

    @property
    def error(self) -> str:
        """What fails now ("" when the last writes succeeded)."""
        e = [x.error for x in (self._log, self._drop) if x.error] + ([self.summary_error] if self.summary_error else [])
        if self.n_given_up:
            e.append(f"{self.n_given_up} rows could not be kept")
        return "; ".join(e)

    @property
    def errors(self) -> str:
        """Every file's first error and the count ("" when nothing ever failed): the session's report."""
        e = [f"{x.first_error} ({x.n_errors} failure(s))" for x in (self._log, self._drop) if x.n_errors]
        e += [self.summary_error] if self.summary_error else []
        e += [f"{self.n_given_up} rows could not be kept"] if self.n_given_up else []
        return "; ".join(e)

    @property
    def size(self) -> int:
        """Bytes of the log on disk: whole lines only (what ``/session.csv`` serves)."""
        return self._log.size

    def start(self, has_dq: bool, n: int = len(JOINTS)) -> None:
        """The header, once the first sample says whether dq is measured (``n``: the session's joints)."""
        self._header = ",".join(sample_columns(has_dq, n)) + "\n"
        self.header_written = True

    def append(self, row: tuple) -> None:
        self._rows.append(row)

    def dropped(self, arrival: float, reason: str, seq, nbytes: int) -> None:
        if self.n_dropped_rows < MAX_DROPPED_ROWS:
            self._dropped.append((arrival, reason, "" if seq is None else seq, nbytes))
            self.n_dropped_rows += 1

    def flush(self, sync: bool = True) -> int:
        """Write what is buffered as whole lines; returns the number of sample rows written (0 if the write
        failed: the rows stay for the next flush, and :attr:`error` says why)."""
        if self.closed:
            return 0
        n = len(self._rows)
        written = 0
        if n or self._header:
            buf = io.StringIO()
            if self._header:
                buf.write(self._header)
            w = buf.write
            for r in self._rows:  # floats as repr: the shortest text that reads back to the same double
                w(",".join(map(repr, r[:-1])))
                w(",")
                w(csv_field(r[-1] or "ok"))  # the reason; "ok" when valid
                w("\n")
            if self._log.write(buf.getvalue().encode()):
                self._header = None
                self._rows = []
                self.n_written += n
                written = n
            elif n > MAX_PENDING_ROWS:
                cut = n - MAX_PENDING_ROWS
                del self._rows[:cut]
                self.n_given_up += cut
        if self._dropped:
            if self._drop.write("".join(f"{a!r},{csv_field(r)},{s},{b}\n" for a, r, s, b in self._dropped).encode()):
                self._dropped = []
            elif len(self._dropped) > MAX_PENDING_ROWS:
                del self._dropped[:len(self._dropped) - MAX_PENDING_ROWS]
        if sync:
            self.sync()
        return written

    def sync(self) -> None:
        self._log.sync()
        self._drop.sync()

    def close(self, summary: dict | None = None) -> None:
        """Flush, close, write the summary; never raises (a failure is in :attr:`error`)."""
        if self.closed:
            return
        self.flush()
        self._log.close()
        self._drop.close()
        self.closed = True
        if summary is not None:
            p = companion_paths(self.path)["summary"]
            try:
                if os.path.lexists(p):
                    raise OutputError(f"{p}: appeared during the session; the summary is not written over it")
                with transaction(p) as (tmp,):
                    tmp.write_text(json.dumps(summary, indent=2, allow_nan=False))
            except (OSError, ValueError) as exc:
                self.summary_error = f"summary not written: {exc}"

    @property
    def summary_path(self) -> Path:
        return companion_paths(self.path)["summary"]


def read_session(path):
    """The log as a DataFrame, up to its last complete line (also after a crash)."""
    import pandas as pd

    path = Path(path)
    data = path.read_bytes()
    end = data.rfind(b"\n")
    data = data[: end + 1] if end >= 0 else b""
    if not data:
        return pd.DataFrame()
    return pd.read_csv(io.BytesIO(data), dtype={"reason": str}, low_memory=False)
