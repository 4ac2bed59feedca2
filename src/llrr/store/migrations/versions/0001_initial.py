"""The first schema: patients, robots, calibrations, sessions, repetitions, session files (issue 21).

Revision ID: 0001
Revises:
Create Date: 2026-12-18
"""
import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None

TZ = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "patients",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("code", sa.String(64), nullable=False, unique=True),
        sa.Column("height_m", sa.Float(), nullable=False),
        sa.Column("mass_kg", sa.Float(), nullable=False),
        sa.Column("notes", sa.Text(), nullable=False),
        sa.Column("created", TZ, nullable=False),
    )
    op.create_table(
        "robots",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("name", sa.String(200), nullable=False),
        sa.Column("joint_names", sa.JSON(), nullable=False),
        sa.Column("description_sha256", sa.String(64), nullable=False),
        sa.UniqueConstraint("name", "description_sha256"),
    )
    op.create_table(
        "calibrations",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("patient_id", sa.Integer(), sa.ForeignKey("patients.id"), nullable=False),
        sa.Column("robot_id", sa.Integer(), sa.ForeignKey("robots.id"), nullable=False),
        sa.Column("content", sa.JSON(), nullable=False),
        sa.Column("content_sha256", sa.String(64), nullable=False),
        sa.Column("log_sha256", sa.String(64)),
        sa.Column("log_path", sa.Text()),
        sa.Column("llrr_version", sa.String(40), nullable=False),
        sa.Column("created", TZ, nullable=False),
        sa.Column("method", sa.String(40), nullable=False),
    )
    op.create_index("ix_calibrations_patient_id", "calibrations", ["patient_id"])
    op.create_table(
        "sessions",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("patient_id", sa.Integer(), sa.ForeignKey("patients.id"), nullable=False),
        sa.Column("robot_id", sa.Integer(), sa.ForeignKey("robots.id"), nullable=False),
        sa.Column("calibration_id", sa.Integer(), sa.ForeignKey("calibrations.id")),
        sa.Column("method", sa.String(40), nullable=False),
        sa.Column("exercise", sa.String(80), nullable=False),
        sa.Column("targets", sa.JSON(), nullable=False),
        sa.Column("started", TZ, nullable=False),
        sa.Column("ended", TZ),
        sa.Column("status", sa.String(20), nullable=False),
        sa.Column("host", sa.String(255), nullable=False),
        sa.Column("pid", sa.Integer()),
        sa.CheckConstraint("status IN ('running', 'complete', 'interrupted')", name="session_status"),
    )
    op.create_index("ix_sessions_patient_id", "sessions", ["patient_id"])
    op.create_table(
        "repetitions",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("session_id", sa.Integer(), sa.ForeignKey("sessions.id"), nullable=False),
        sa.Column("index", sa.Integer(), nullable=False),
        sa.Column("joint", sa.String(200), nullable=False),
        sa.Column("peak_nm", sa.Float()),
        sa.Column("mean_nm", sa.Float()),
        sa.Column("impulse_nms", sa.Float()),
        sa.Column("time_in_band_s", sa.Float()),
        sa.UniqueConstraint("session_id", "index", "joint"),
    )
    op.create_index("ix_repetitions_session_id", "repetitions", ["session_id"])
    op.create_table(
        "session_files",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("session_id", sa.Integer(), sa.ForeignKey("sessions.id"), nullable=False),
        sa.Column("path", sa.Text(), nullable=False),
        sa.Column("sha256", sa.String(64)),
    )
    op.create_index("ix_session_files_session_id", "session_files", ["session_id"])


def downgrade() -> None:
    for t in ("session_files", "repetitions", "sessions", "calibrations", "robots", "patients"):
        op.drop_table(t)
