"""Simulation scenarios: validated configuration (pydantic), TOML files, defaults.

Degrees appear only here (``*_deg`` fields); :meth:`Scenario.build` converts
them once into SI objects.  A bad field raises :class:`ScenarioError` naming
the field, the value and the allowed range.

The three scenarios of the paper ship as ``llrr/scenarios/*.toml``:
``calibration`` (eq. 28, subject relaxed), ``squat`` and ``leg_press``, all with
the paper's conditions: true plant Table 2, nominal (controller/estimator)
model +20 % BSIPs (eq. 30), SNR 40 dB on q and dq.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ..model import RobotModel
from ..parameters import ANTHROPOMETRY, Parameters
from .interaction import TorqueProfile
from .trajectories import RangeOfMotion, SumOfSines, eq28, exercise, sum_of_sines_deg

__all__ = ["Scenario", "ScenarioError", "load_scenario", "BUILTIN_SCENARIOS", "BuiltScenario"]

BUILTIN_SCENARIOS = ("calibration", "squat", "leg_press")


class ScenarioError(ValueError):
    """A scenario configuration is invalid."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SubjectConfig(_Model):
    model: Literal["table2", "anthropometric"] = "table2"
    height_m: float = Field(1.75, gt=0.5, lt=2.5)
    mass_kg: float = Field(75.0, gt=10.0, lt=250.0)
    allow_out_of_range: bool = False
    # a person is not the table (population studies): the anthropometric segment mass and CoM fraction, and
    # the link inertia, times these factors (thigh, shank, foot); (1, 1, 1) is the table
    segment_mass_factor: tuple[float, float, float] = (1.0, 1.0, 1.0)
    segment_com_factor: tuple[float, float, float] = (1.0, 1.0, 1.0)
    segment_inertia_factor: tuple[float, float, float] = (1.0, 1.0, 1.0)

    @field_validator("segment_mass_factor", "segment_com_factor", "segment_inertia_factor")
    @classmethod
    def _factor_range(cls, v):
        for i, x in enumerate(v):
            if not 0.1 <= x <= 10.0:
                raise ValueError(f"entry {i} ({('thigh', 'shank', 'foot')[i]}) = {x}: allowed range is [0.1, 10]")
        return v

    @property
    def off_table(self) -> bool:
        ones = (1.0, 1.0, 1.0)
        return (self.segment_mass_factor, self.segment_com_factor, self.segment_inertia_factor) != (ones,) * 3


class TrajectoryConfig(_Model):
    kind: Literal["eq28", "sum_of_sines", "squat", "leg_press"]
    # eq28 / sum_of_sines
    frequency_unit: Literal["hz", "rad_s"] = "hz"
    offset_deg: tuple[float, float, float] | None = None
    amplitude_deg: list[list[float]] | None = None
    frequency: list[list[float]] | None = None
    phase_deg: list[list[float]] | None = None
    # exercises
    start_deg: tuple[float, float, float] | None = None
    hip_deg: float = Field(90.0, ge=0.0, le=180.0)
    knee_deg: float = Field(90.0, ge=0.0, le=180.0)
    repetitions: int = Field(20, ge=1, le=25)
    period_s: float = Field(12.0, gt=0.5, le=600.0)
    max_frequency_hz: float = Field(0.25, gt=0.0, le=5.0)

    @model_validator(mode="after")
    def _sos_complete(self):
        if self.kind == "sum_of_sines":
            for f in ("offset_deg", "amplitude_deg", "frequency"):
                if getattr(self, f) is None:
                    raise ValueError(f"trajectory.{f} is required for kind = 'sum_of_sines'")
        return self


class RomConfig(_Model):
    """Anatomical limits [deg]: hip flexion = q1 + Br, knee flexion = -q2, ankle dorsiflexion = q3 - 90."""

    hip_flexion_deg: tuple[float, float] = (-20.0, 120.0)
    knee_flexion_deg: tuple[float, float] = (0.0, 135.0)
    ankle_dorsiflexion_deg: tuple[float, float] = (-50.0, 20.0)
    enforce: bool = True

    @field_validator("hip_flexion_deg", "knee_flexion_deg", "ankle_dorsiflexion_deg")
    @classmethod
    def _ordered(cls, v):
        if not v[0] < v[1]:
            raise ValueError(f"lower limit {v[0]} must be below upper limit {v[1]}")
        return v


class InteractionSegment(_Model):
    joint: Literal["hip", "knee", "ankle"]
    kind: Literal["constant", "ramp", "sinusoid"] = "constant"
    t_start: float = Field(0.0, ge=0.0)
    t_end: float = float("inf")
    value: float = Field(0.0, ge=-500.0, le=500.0)  # [N m]
    value_end: float = Field(0.0, ge=-500.0, le=500.0)  # [N m], ramps
    frequency_hz: float = Field(0.0, ge=0.0, le=50.0)  # sinusoids
    phase_deg: float = 0.0


class ControllerConfig(_Model):
    kind: Literal["computed_torque", "none"] = "computed_torque"
    kp: float = Field(150.0, ge=0.0, le=1e5)  # [1/s^2]
    td: float = Field(0.1, ge=0.0, le=10.0)  # [s]
    ti: float = Field(0.0, ge=0.0, le=1e4)  # [s]; 0 disables integral action (Table 2)


class SensorConfig(_Model):
    snr_db: float | None = Field(40.0, ge=0.0, le=200.0)  # None (TOML: "none"): noise-free

    @field_validator("snr_db", mode="before")
    @classmethod
    def _none_word(cls, v):
        return None if isinstance(v, str) and v.strip().lower() in ("none", "off") else v
    noisy_channels: list[Literal["q", "dq", "tau_a"]] = ["q", "dq"]
    encoder_counts_per_rev: int | None = Field(None, ge=16, le=2**31)
    velocity: Literal["measured", "differentiated"] = "measured"


class PlantConfig(_Model):
    """The true plant: integrator, and what a real robot has beyond the paper's model (docs/conventions.md)."""

    engine: Literal["compiled", "mujoco"] = "compiled"
    substeps: int = Field(1, ge=1, le=100)
    viscous_friction: tuple[float, float, float] | None = None  # override Table 2 [N m s/rad]
    coulomb_nm: tuple[float, float, float] = (0.0, 0.0, 0.0)  # kinetic Coulomb friction F_c [N m]
    static_nm: tuple[float, float, float] | None = None  # breakaway (static) friction F_s >= F_c [N m]; None: F_c
    stick_velocity: float = Field(1e-4, gt=0.0, le=0.1)  # below this |dq| a joint may stick [rad/s]
    armature: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rotor inertia at the joint [kg m^2]
    actuator_lag_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # first-order actuator time constant [s]

    @field_validator("coulomb_nm", "armature", "actuator_lag_s")
    @classmethod
    def _nonneg(cls, v):
        for i, x in enumerate(v):
            if not (x >= 0.0 and x < 1e4):
                raise ValueError(f"entry {i} ({('hip', 'knee', 'ankle')[i]}) = {x}: allowed range is [0, 1e4)")
        return v

    @model_validator(mode="after")
    def _static_above_kinetic(self):
        if self.static_nm is not None:
            for i, (fs, fc) in enumerate(zip(self.static_nm, self.coulomb_nm)):
                if not fs >= fc:
                    raise ValueError(f"plant.static_nm[{i}] = {fs} must be >= plant.coulomb_nm[{i}] = {fc} "
                                     "(breakaway friction is at least the kinetic level)")
        return self

    @property
    def breakaway_nm(self) -> tuple[float, float, float]:
        return self.coulomb_nm if self.static_nm is None else self.static_nm


class Scenario(_Model):
    """One simulated session (see docs/conventions.md for the angle conventions)."""

    name: str = "custom"
    exercise: Literal["calibration", "squat", "leg_press", "custom"] = "custom"
    sample_period_s: float = Field(0.001, gt=1e-5, le=0.1)
    duration_s: float | None = Field(None, gt=0.0, le=86400.0)
    backrest_deg: float = Field(90.0, ge=0.0, le=180.0)
    seed: int = Field(0, ge=0)
    uncertainty: float = Field(0.2, gt=-0.9, lt=2.0)
    # sign/size of each BSIP's error in the nominal model (rows m, b, I; hip, knee, ankle), each in [-1, 1]:
    # nominal = true x (1 + uncertainty x pattern); None: all +1 (eq. 30)
    uncertainty_pattern: tuple[tuple[float, float, float], tuple[float, float, float],
                               tuple[float, float, float]] | None = None
    subject: SubjectConfig = SubjectConfig()
    trajectory: TrajectoryConfig
    rom: RomConfig = RomConfig()
    interaction: list[InteractionSegment] = []
    controller: ControllerConfig = ControllerConfig()
    sensors: SensorConfig = SensorConfig()
    plant: PlantConfig = PlantConfig()

    @field_validator("uncertainty_pattern")
    @classmethod
    def _pattern_range(cls, v):
        if v is not None:
            for row in v:
                for x in row:
                    if not -1.0 <= x <= 1.0:
                        raise ValueError(f"entry {x}: allowed range is [-1, 1]")
        return v

    @model_validator(mode="after")
    def _off_table_needs_anthropometry(self):
        if self.subject.off_table and self.subject.model != "anthropometric":
            raise ValueError("subject.segment_*_factor: needs subject.model = 'anthropometric'")
        return self

    # ---------------------------------------------------------------- loading
    @classmethod
    def from_dict(cls, data: dict, source: str = "scenario") -> "Scenario":
        return validated(cls, data, source, ScenarioError)

    @classmethod
    def from_toml(cls, path) -> "Scenario":
        from .._files import read_structured

        data = read_structured(path, tomllib.loads, tomllib.TOMLDecodeError, ScenarioError, "scenario", "TOML")
        return cls.from_dict(data, source=str(path))

    def with_overrides(self, *, seed=None, snr_db=..., uncertainty=None, height=None, mass=None, duration=None,
                       plant=None, allow_out_of_range=None) -> "Scenario":
        """Copy with command-line overrides applied (validated again); ``plant`` is a dict of [plant] fields."""
        d = self.model_dump()
        if allow_out_of_range is not None:
            d["subject"]["allow_out_of_range"] = bool(allow_out_of_range)
        if plant:
            d["plant"] = {**d["plant"], **plant}
        if seed is not None:
            d["seed"] = seed
        if snr_db is not ...:
            d["sensors"]["snr_db"] = snr_db
        if uncertainty is not None:
            d["uncertainty"] = uncertainty
        if height is not None or mass is not None:
            d["subject"]["model"] = "anthropometric"
            if height is not None:
                d["subject"]["height_m"] = height
            if mass is not None:
                d["subject"]["mass_kg"] = mass
        if duration is not None:
            d["duration_s"] = duration
        return Scenario.from_dict(d, source=f"scenario {self.name!r}")

    # ---------------------------------------------------------------- building
    def true_parameters(self) -> Parameters:
        s = self.subject
        if s.model == "table2":
            p = Parameters.table2()
        else:
            p = Parameters.from_subject(s.height_m, s.mass_kg, allow_out_of_range=s.allow_out_of_range)
            if s.off_table:
                a = ANTHROPOMETRY
                p = Parameters.from_subject(
                    s.height_m, s.mass_kg, allow_out_of_range=s.allow_out_of_range,
                    segment_masses=np.multiply(a["mass_fraction"], s.mass_kg) * np.asarray(s.segment_mass_factor),
                    com_fractions=np.minimum(np.multiply(a["com_fraction"], s.segment_com_factor), 1.0))
                p = p.replace(inertia=p.inertia * np.asarray(s.segment_inertia_factor))
        if self.plant.viscous_friction is not None:
            p = p.replace(viscous_friction=self.plant.viscous_friction)
        return p

    def nominal_parameters(self) -> Parameters:
        """The model the controller and the estimators start from (eq. 30 for u = 0.2)."""
        if self.uncertainty_pattern is None:
            return self.true_parameters().with_bsip_uncertainty(self.uncertainty)
        p, e = self.true_parameters(), np.asarray(self.uncertainty_pattern, dtype=float)
        u = float(self.uncertainty)
        return p.replace(masses=p.masses * (1 + u * e[0]), com=p.com * (1 + u * e[1]),
                         inertia=p.inertia * (1 + u * e[2]))

    def true_model(self) -> RobotModel:
        """The plant's :class:`RobotModel` (its Coulomb level is the kinetic one; the plant adds stiction)."""
        pl = self.plant
        return RobotModel.from_parameters(self.true_parameters(), coulomb=pl.coulomb_nm, armature=pl.armature)

    def nominal_model(self) -> RobotModel:
        """The controller's model: nominal BSIPs, the known viscous friction, no Coulomb or armature (paper)."""
        return RobotModel.from_parameters(self.nominal_parameters())

    def trajectory_object(self) -> SumOfSines:
        tr = self.trajectory
        if tr.kind == "eq28":
            traj = eq28(tr.frequency_unit, duration=self.duration_s or 30.0)
        elif tr.kind == "sum_of_sines":
            traj = sum_of_sines_deg(
                tr.offset_deg, tr.amplitude_deg, tr.frequency, frequency_unit=tr.frequency_unit,
                phase_deg=tr.phase_deg, duration=self.duration_s or 30.0,
            )
            if traj.max_frequency_hz() > tr.max_frequency_hz:
                raise ScenarioError(
                    f"trajectory.frequency: {traj.max_frequency_hz():.3f} Hz exceeds "
                    f"trajectory.max_frequency_hz = {tr.max_frequency_hz} Hz"
                )
        else:
            start = tr.start_deg or ((-90.0, 0.0, 90.0) if tr.kind == "squat" else (40.0, 0.0, 90.0))
            traj = exercise(start, (tr.hip_deg, -tr.knee_deg, 0.0), tr.repetitions, tr.period_s, tr.kind,
                            duration=self.duration_s)
        return traj

    def interaction_profile(self) -> TorqueProfile:
        segs = [
            {**s.model_dump(exclude={"phase_deg"}), "phase": np.radians(s.phase_deg)} for s in self.interaction
        ]
        return TorqueProfile.from_segments(segs)

    def range_of_motion(self) -> RangeOfMotion:
        r = self.rom
        return RangeOfMotion.from_degrees(r.hip_flexion_deg, r.knee_flexion_deg, r.ankle_dorsiflexion_deg)

    def build(self) -> "BuiltScenario":
        """Convert to SI objects (the single degrees -> radians conversion)."""
        traj = self.trajectory_object()
        duration = self.duration_s or traj.duration
        n = int(round(duration / self.sample_period_s))
        c = self.controller
        kp = c.kp if c.kind == "computed_torque" else 0.0
        counts = self.sensors.encoder_counts_per_rev
        return BuiltScenario(
            scenario=self,
            true_params=self.true_parameters(),
            nominal_params=self.nominal_parameters(),
            true_model=self.true_model(),
            nominal_model=self.nominal_model(),
            trajectory=traj,
            interaction=self.interaction_profile(),
            rom=self.range_of_motion(),
            backrest=float(np.radians(self.backrest_deg)),
            n_samples=n,
            dt=self.sample_period_s,
            kp=kp,
            kd=kp * c.td,
            ki=(kp / c.ti) if c.ti > 0 else 0.0,
            quantisation=(2 * np.pi / counts) if counts else 0.0,
        )


@dataclass(frozen=True)
class BuiltScenario:
    """A scenario in SI units, ready to simulate."""

    scenario: Scenario
    true_params: Parameters
    nominal_params: Parameters
    true_model: RobotModel
    nominal_model: RobotModel
    trajectory: SumOfSines
    interaction: TorqueProfile
    rom: RangeOfMotion
    backrest: float  # [rad]
    n_samples: int
    dt: float  # [s]
    kp: float  # [1/s^2]
    kd: float  # [1/s]
    ki: float  # [1/s^3]
    quantisation: float  # encoder step [rad], 0 = none


def validated(cls, data: dict, source: str, error: type[Exception]):
    """``cls.model_validate(data)``, a pydantic error turned into ``error`` naming ``source`` and every field."""
    try:
        return cls.model_validate(data)
    except ValidationError as exc:
        raise error(_format_errors(exc, source)) from None


def _format_errors(exc: ValidationError, source: str) -> str:
    lines = [f"{source}: invalid configuration"]
    for e in exc.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "(root)"
        inp = e.get("input")
        shown = "" if isinstance(inp, dict) else f" = {inp!r}"
        lines.append(f"  {loc}{shown}: {e['msg']}")
    return "\n".join(lines)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A built-in scenario by name (``calibration``, ``squat``, ``leg_press``) or a TOML file."""
    key = str(name_or_path).replace("-", "_")
    if key in BUILTIN_SCENARIOS:
        text = resources.files("llrr").joinpath("scenarios", f"{key}.toml").read_text()
        return Scenario.from_dict(tomllib.loads(text), source=f"built-in scenario {key!r}")
    return Scenario.from_toml(name_or_path)
