"""The session log: every accepted sample and its estimate, CSV, flushed at least once a second.

A flush is one ``write`` of whole lines (then ``fsync``), so after a crash the file holds every sample up to the
last flush and, at worst, nothing of the next: :func:`read_session` reads it back (dropping a torn last line,
which a crash of the machine, not of the process, can leave).  The columns ``time, q1..q3, [dq1..dq3,]
tau_a1..tau_a3`` and the JSON sidecar ``<log>.json`` make it a recording ``llrr estimate`` reads
(docs/recordings.md); the estimate columns are what the page showed (docs/live.md).
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

from .._outputs import OutputError, check_output, transaction

__all__ = ["SessionLog", "read_session", "check_log_path", "DROPPED_COLUMNS"]

DROPPED_COLUMNS = ["arrival_unix_s", "reason", "seq", "bytes"]
#: at most this many refused datagrams are written to ``<log>.dropped.csv`` (all are counted)
MAX_DROPPED_ROWS = 100_000


def check_log_path(path) -> Path:
    """A new .csv log: never overwrite an earlier session (it is patient data)."""
    path = check_output(path, suffixes=(".csv",), kind="session log")
    for p in (path, path.with_name(path.name + ".json")):
        if p.exists():
            raise OutputError(f"{p}: exists; a session log is never overwritten, choose another name")
    return path


def sample_columns(has_dq: bool) -> list[str]:
    cols = ["time", "q1", "q2", "q3"] + (["dq1", "dq2", "dq3"] if has_dq else []) + ["tau_a1", "tau_a2", "tau_a3"]
    return cols + ["seq", "arrival_unix_s", "tau_int_hat1", "tau_int_hat2", "tau_int_hat3", "display1", "display2",
                   "display3", "valid", "reason"]


class SessionLog:
    """Append-only CSV of the session (``rows`` are tuples in :func:`sample_columns` order)."""

    def __init__(self, path, sidecar: dict):
        self.path = check_log_path(path)
        self.dropped_path = self.path.with_name(self.path.stem + ".dropped.csv")
        self.sidecar = dict(sidecar)
        with transaction(self.path.with_name(self.path.name + ".json")) as (tmp,):
            tmp.write_text(json.dumps(self.sidecar, indent=2))
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o666)  # umask applies
        self._dfd = None
        self._rows: list = []
        self._dropped: list = []
        self.n_dropped_rows = 0
        self.header_written = False
        self._header = None
        self.n_written = 0
        self.closed = False

    def start(self, has_dq: bool) -> None:
        """The header, once the first sample says whether dq is measured."""
        self._header = ",".join(sample_columns(has_dq)) + "\n"
        self.header_written = True

    def append(self, row: tuple) -> None:
        self._rows.append(row)

    def dropped(self, arrival: float, reason: str, seq, nbytes: int) -> None:
        if self.n_dropped_rows < MAX_DROPPED_ROWS:
            self._dropped.append((arrival, reason, "" if seq is None else seq, nbytes))
            self.n_dropped_rows += 1

    def flush(self, sync: bool = True) -> int:
        """Write what is buffered as whole lines; returns the number of sample rows written."""
        if self.closed:
            return 0
        n = len(self._rows)
        if n or self._header:
            buf = io.StringIO()
            if self._header:
                buf.write(self._header)
                self._header = None
            rows, self._rows = self._rows, []
            w = buf.write
            for r in rows:  # floats as repr: the shortest text that reads back to the same double
                w(",".join(map(repr, r[:-1])))
                w(",")
                w(r[-1] or "ok")  # the reason: a plain string without commas; "ok" when valid
                w("\n")
            os.write(self._fd, buf.getvalue().encode())
            self.n_written += n
        if self._dropped:
            if self._dfd is None:
                self._dfd = os.open(self.dropped_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o666)
                os.write(self._dfd, (",".join(DROPPED_COLUMNS) + "\n").encode())
            rows, self._dropped = self._dropped, []
            os.write(self._dfd, "".join(f"{a!r},{r},{s},{b}\n" for a, r, s, b in rows).encode())
        if sync:
            self.sync()
        return n

    def sync(self) -> None:
        for fd in (self._fd, self._dfd):
            if fd is not None:
                try:
                    os.fsync(fd)
                except OSError:
                    pass

    def close(self, summary: dict | None = None) -> None:
        if self.closed:
            return
        self.flush()
        os.close(self._fd)
        if self._dfd is not None:
            os.close(self._dfd)
        self.closed = True
        if summary is not None:
            with transaction(self.summary_path) as (tmp,):
                tmp.write_text(json.dumps(summary, indent=2))

    @property
    def summary_path(self) -> Path:
        return self.path.with_name(self.path.stem + ".summary.json")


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
