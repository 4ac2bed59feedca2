"""The store's tables (SQLAlchemy 2 ORM).  Samples are never here: a session's log stays a CSV/Parquet file, named by
its path and SHA-256 (:class:`SessionFile`).  Times are UTC; quantities SI (m, kg, N m, N m s, s)."""

from __future__ import annotations

from datetime import datetime, timezone

from sqlalchemy import JSON, CheckConstraint, DateTime, Float, ForeignKey, Integer, String, Text, UniqueConstraint
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

__all__ = ["Base", "Patient", "RobotRow", "Calibration", "SessionRow", "Repetition", "SessionFile",
           "SESSION_STATUSES"]

#: a session is running while its process lives, then complete (a clean end) or interrupted (found running with
#: its process gone, or ended by an error)
SESSION_STATUSES = ("running", "complete", "interrupted")


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


class Base(DeclarativeBase):
    pass


class Patient(Base):
    __tablename__ = "patients"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    code: Mapped[str] = mapped_column(String(64), unique=True, nullable=False)  # pseudonymous: the only identifier
    height_m: Mapped[float] = mapped_column(Float, nullable=False)
    mass_kg: Mapped[float] = mapped_column(Float, nullable=False)
    notes: Mapped[str] = mapped_column(Text, nullable=False, default="")
    created: Mapped[datetime] = mapped_column(DateTime(timezone=True), nullable=False, default=utcnow)
    calibrations: Mapped[list["Calibration"]] = relationship(back_populates="patient", order_by="Calibration.id")
    sessions: Mapped[list["SessionRow"]] = relationship(back_populates="patient", order_by="SessionRow.id")


class RobotRow(Base):
    __tablename__ = "robots"
    __table_args__ = (UniqueConstraint("name", "description_sha256"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), nullable=False)
    joint_names: Mapped[list] = mapped_column(JSON, nullable=False)
    description_sha256: Mapped[str] = mapped_column(String(64), nullable=False)


class Calibration(Base):
    __tablename__ = "calibrations"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    patient_id: Mapped[int] = mapped_column(ForeignKey("patients.id"), nullable=False, index=True)
    robot_id: Mapped[int] = mapped_column(ForeignKey("robots.id"), nullable=False)
    content: Mapped[dict] = mapped_column(JSON, nullable=False)  # the calibration file's JSON, its hash inside
    content_sha256: Mapped[str] = mapped_column(String(64), nullable=False)
    log_sha256: Mapped[str | None] = mapped_column(String(64))  # None: a simulated calibration
    log_path: Mapped[str | None] = mapped_column(Text)
    llrr_version: Mapped[str] = mapped_column(String(40), nullable=False)
    created: Mapped[datetime] = mapped_column(DateTime(timezone=True), nullable=False, default=utcnow)
    method: Mapped[str] = mapped_column(String(40), nullable=False)
    patient: Mapped[Patient] = relationship(back_populates="calibrations")
    robot: Mapped[RobotRow] = relationship()


class SessionRow(Base):
    __tablename__ = "sessions"
    __table_args__ = (CheckConstraint("status IN ('running', 'complete', 'interrupted')", name="session_status"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    patient_id: Mapped[int] = mapped_column(ForeignKey("patients.id"), nullable=False, index=True)
    robot_id: Mapped[int] = mapped_column(ForeignKey("robots.id"), nullable=False)
    calibration_id: Mapped[int | None] = mapped_column(ForeignKey("calibrations.id"))
    method: Mapped[str] = mapped_column(String(40), nullable=False)
    exercise: Mapped[str] = mapped_column(String(80), nullable=False, default="")
    targets: Mapped[dict] = mapped_column(JSON, nullable=False, default=dict)
    started: Mapped[datetime] = mapped_column(DateTime(timezone=True), nullable=False, default=utcnow)
    ended: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    status: Mapped[str] = mapped_column(String(20), nullable=False, default="running")
    host: Mapped[str] = mapped_column(String(255), nullable=False, default="")  # the machine and process that
    pid: Mapped[int | None] = mapped_column(Integer)                              # runs it (interrupted detection)
    patient: Mapped[Patient] = relationship(back_populates="sessions")
    robot: Mapped[RobotRow] = relationship()
    calibration: Mapped[Calibration | None] = relationship()
    repetitions: Mapped[list["Repetition"]] = relationship(order_by="(Repetition.index, Repetition.joint)")
    files: Mapped[list["SessionFile"]] = relationship(order_by="SessionFile.id")


class Repetition(Base):
    """One repetition at one joint: peak and mean torque [N m], impulse [N m s], time in the target band [s]."""
    __tablename__ = "repetitions"
    __table_args__ = (UniqueConstraint("session_id", "index", "joint"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"), nullable=False, index=True)
    index: Mapped[int] = mapped_column(Integer, nullable=False)
    joint: Mapped[str] = mapped_column(String(200), nullable=False)
    peak_nm: Mapped[float | None] = mapped_column(Float)
    mean_nm: Mapped[float | None] = mapped_column(Float)
    impulse_nms: Mapped[float | None] = mapped_column(Float)
    time_in_band_s: Mapped[float | None] = mapped_column(Float)


class SessionFile(Base):
    __tablename__ = "session_files"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"), nullable=False, index=True)
    path: Mapped[str] = mapped_column(Text, nullable=False)
    sha256: Mapped[str | None] = mapped_column(String(64))
