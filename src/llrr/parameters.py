"""Physical parameters of the 3-DOF robot + subject chain.

All quantities are SI (m, kg, kg m^2, N m s/rad, m/s^2, N m); every array is a
length-3 vector in joint order hip, knee, ankle.  Parameters are immutable
(frozen dataclass with read-only arrays): derive variants with the ``with_*``
methods, never by mutation.

References: Yepes et al. (2022), Table 2, Section 6.1, eqs. 11, 29, 30.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "Parameters",
    "ParameterError",
    "SubjectRangeError",
    "ANTHROPOMETRY",
    "ROBOT_LINK_MASSES",
    "SUBJECT_HEIGHT_RANGE",
    "SUBJECT_MAX_MASS",
]

#: Segment fractions used by the paper (Section 6.1, Table 2): lengths as a
#: fraction of body height (Plagenhoef, male/female average), masses as a
#: fraction of body mass (de Leva, average), CoM position as a fraction of the
#: segment length from the proximal joint.  The foot CoM fraction is the one the
#: paper *labels* (42.14 %); Table 2 tabulates b3 = 0.1382 m (60.06 % of l3) and
#: only that value reproduces eq. 29 (see docs/paper-errata.md, E2).
ANTHROPOMETRY = {
    "length_fraction": (0.2405, 0.2485, 0.1315),  # of height [-]
    "mass_fraction": (0.1447, 0.0457, 0.0133),  # of body mass [-]
    "com_fraction": (0.3853, 0.4437, 0.4214),  # of segment length [-]
}

#: Masses of the robot's own links from the CAD model (Table 2) [kg].
ROBOT_LINK_MASSES = (19.0, 9.0, 11.0)

#: The robot is built for subjects 1.44-1.85 m tall and up to 85 kg (Appendix A).
SUBJECT_HEIGHT_RANGE = (1.44, 1.85)  # [m]
SUBJECT_MAX_MASS = 85.0  # [kg]

_JOINTS = ("hip", "knee", "ankle")


class ParameterError(ValueError):
    """A physical parameter is malformed or out of its physical range."""


class SubjectRangeError(ParameterError):
    """The subject is outside the range the robot was built for."""


def _vector(name: str, value, *, positive: bool = True, allow_zero: bool = False) -> np.ndarray:
    """Validate and freeze a length-3 parameter vector."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ParameterError(f"{name}: expected 3 numbers (hip, knee, ankle), got {value!r}") from exc
    if arr.shape != (3,):
        raise ParameterError(
            f"{name}: expected shape (3,) in joint order hip, knee, ankle, got shape {arr.shape}"
        )
    for i, v in enumerate(arr):
        if not np.isfinite(v):
            raise ParameterError(f"{name}[{i}] ({_JOINTS[i]}) = {v}: must be finite")
        if positive and (v < 0 or (v == 0 and not allow_zero)):
            rng = ">= 0" if allow_zero else "> 0"
            raise ParameterError(f"{name}[{i}] ({_JOINTS[i]}) = {v}: allowed range is {rng}")
    arr.setflags(write=False)
    return arr


def _rod_inertia(mass: np.ndarray, com: np.ndarray) -> np.ndarray:
    """Paper's inertia rule I = 1/3 m (2 b)^2 (Section 6.1; errata E3)."""
    return mass * (2.0 * com) ** 2 / 3.0


@dataclass(frozen=True, eq=False)
class Parameters:
    """Combined robot + subject link parameters (all SI).

    Attributes
    ----------
    lengths : ndarray, shape (3,)
        Link lengths l1..l3 [m].
    masses : ndarray, shape (3,)
        Link masses m1..m3, robot link + subject segment [kg].
    com : ndarray, shape (3,)
        b_i, distance of link i's centre of mass from joint i along the link [m].
    inertia : ndarray, shape (3,)
        I_ci,zz, link inertia about its centre of mass [kg m^2].
    viscous_friction : ndarray, shape (3,)
        Diagonal of F_v [N m s/rad].
    gravity : float
        g0 [m/s^2], acting along -y; q1 is measured from the horizontal.
    saturation : ndarray, shape (3,)
        Actuator torque limits |tau_a,i| <= sat_i [N m].
    """

    lengths: np.ndarray  # [m]
    masses: np.ndarray  # [kg]
    com: np.ndarray  # [m]
    inertia: np.ndarray  # [kg m^2]
    viscous_friction: np.ndarray  # [N m s / rad]
    gravity: float = 9.8  # [m / s^2]
    saturation: np.ndarray = field(
        default_factory=lambda: np.array([768.458, 371.377, 102.689])
    )  # [N m]

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "lengths", _vector("lengths", self.lengths))
        set_(self, "masses", _vector("masses", self.masses))
        set_(self, "com", _vector("com", self.com))
        set_(self, "inertia", _vector("inertia", self.inertia, allow_zero=True))
        set_(self, "viscous_friction", _vector("viscous_friction", self.viscous_friction, allow_zero=True))
        set_(self, "saturation", _vector("saturation", self.saturation))
        g = self.gravity
        try:
            gf = float(g) if isinstance(g, (int, float, np.floating)) and not isinstance(g, bool) else float("nan")
        except OverflowError:
            gf = float("nan")
        if not np.isfinite(gf) or gf < 0:
            raise ParameterError(f"gravity = {g!r}: must be a finite number >= 0 [m/s^2]")
        set_(self, "gravity", float(g))

    # ------------------------------------------------------------------ builders
    @classmethod
    def table2(cls) -> "Parameters":
        """The paper's Table 2: subject 1.75 m, 75 kg, values exactly as tabulated.

        Notes
        -----
        b3 = 0.1382 m as tabulated (the label says 42.14 % x l3 = 0.0970 m);
        inertias are the tabulated 1/3 m (2b)^2 values.  See errata E2, E3.
        """
        return cls(
            lengths=(0.4209, 0.4349, 0.2301),
            masses=(29.8525, 12.4275, 11.9975),
            com=(0.1622, 0.193, 0.1382),
            inertia=(1.047, 0.6171, 0.3053),
            viscous_friction=(100.0, 100.0, 60.0),
            gravity=9.8,
            saturation=(768.458, 371.377, 102.689),
        )

    @classmethod
    def from_subject(
        cls,
        height: float,
        mass: float,
        *,
        segment_lengths=None,
        segment_masses=None,
        com_fractions=None,
        robot_masses=ROBOT_LINK_MASSES,
        viscous_friction=(100.0, 100.0, 60.0),
        gravity: float = 9.8,
        saturation=(768.458, 371.377, 102.689),
        allow_out_of_range: bool = False,
    ) -> "Parameters":
        """Nominal parameters for any subject from height and body mass.

        Segment lengths are ``length_fraction * height`` (the robot's telescopic
        links are set to the subject's segments, as in Table 2), link masses are
        ``robot_masses + mass_fraction * mass``, CoMs ``com_fraction * l_i`` and
        inertias the paper's ``I = 1/3 m (2 b)^2``.

        Parameters
        ----------
        height : float
            Body height [m]; the robot fits 1.44-1.85 m.
        mass : float
            Body mass [kg]; the robot carries up to 85 kg.
        segment_lengths, segment_masses, com_fractions : sequence of 3, optional
            Per-segment overrides (thigh, shank, foot) for users who do not follow
            the anthropometric tables (prosthesis, amputation).  ``None`` entries
            keep the table value.  Lengths in m, masses in kg (subject part only,
            the robot link mass is added), fractions dimensionless.
        allow_out_of_range : bool
            Accept a subject outside the robot's design range.
        """
        for name, v in (("height", height), ("mass", mass)):
            try:
                ok = isinstance(v, (int, float, np.floating)) and not isinstance(v, bool) and np.isfinite(float(v)) \
                    and v > 0
            except OverflowError:
                ok = False
            if not ok:
                raise ParameterError(f"{name} = {v!r}: must be a finite number > 0")
        lo, hi = SUBJECT_HEIGHT_RANGE
        if not allow_out_of_range:
            if not lo <= height <= hi:
                raise SubjectRangeError(
                    f"height = {height} m: the robot is built for {lo}-{hi} m "
                    "(allow_out_of_range=True, or --allow-out-of-range on the command line, to override)"
                )
            if mass > SUBJECT_MAX_MASS:
                raise SubjectRangeError(
                    f"mass = {mass} kg: the robot is built for up to {SUBJECT_MAX_MASS} kg "
                    "(allow_out_of_range=True, or --allow-out-of-range on the command line, to override)"
                )

        def merged(name, override, table):
            out = np.array(table, dtype=float)
            if override is not None:
                if len(override) != 3:
                    raise ParameterError(f"{name}: expected 3 entries (thigh, shank, foot), got {len(override)}")
                for i, v in enumerate(override):
                    if v is not None:
                        out[i] = float(v)
            return out

        a = ANTHROPOMETRY
        seg_len = merged("segment_lengths", segment_lengths, np.multiply(a["length_fraction"], height))
        seg_mass = merged("segment_masses", segment_masses, np.multiply(a["mass_fraction"], mass))
        fractions = merged("com_fractions", com_fractions, a["com_fraction"])
        _vector("segment_lengths", seg_len)
        _vector("segment_masses", seg_mass, allow_zero=True)
        _vector("com_fractions", fractions)
        if np.any(fractions > 1.0):
            i = int(np.argmax(fractions > 1.0))
            raise ParameterError(f"com_fractions[{i}] = {fractions[i]}: allowed range is (0, 1]")
        masses = np.asarray(_vector("robot_masses", robot_masses, allow_zero=True)) + seg_mass
        com = fractions * seg_len
        return cls(
            lengths=seg_len,
            masses=masses,
            com=com,
            inertia=_rod_inertia(masses, com),
            viscous_friction=viscous_friction,
            gravity=gravity,
            saturation=saturation,
        )

    # ------------------------------------------------------------------ variants
    def replace(self, **changes) -> "Parameters":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def with_bsip_uncertainty(self, u: float) -> "Parameters":
        """Every link mass, CoM distance and inertia multiplied by ``1 + u``.

        Eq. 30 is ``Parameters.table2().with_bsip_uncertainty(0.2)`` (errata E4):
        inertias are scaled, not recomputed from the scaled masses and CoMs.
        """
        if not np.isfinite(u) or u <= -1.0:
            raise ParameterError(f"u = {u!r}: allowed range is (-1, inf)")
        f = 1.0 + float(u)
        return self.replace(masses=self.masses * f, com=self.com * f, inertia=self.inertia * f)

    def with_random_bsip_uncertainty(self, u: float, rng: np.random.Generator) -> "Parameters":
        """Independent relative error per parameter, uniform in ``[-u, +u]``.

        Each of the nine BSIPs (m_i, b_i, I_ci,zz) gets its own factor
        ``1 + u * e``, ``e ~ U(-1, 1)``, drawn from ``rng`` (explicit generator).
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError("rng must be a numpy.random.Generator (e.g. numpy.random.default_rng(seed))")
        if not np.isfinite(u) or not 0.0 <= u < 1.0:
            raise ParameterError(f"u = {u!r}: allowed range is [0, 1)")
        e = rng.uniform(-1.0, 1.0, size=(3, 3))
        return self.replace(
            masses=self.masses * (1 + u * e[0]),
            com=self.com * (1 + u * e[1]),
            inertia=self.inertia * (1 + u * e[2]),
        )

    # ------------------------------------------------------------------ io
    def to_dict(self) -> dict:
        """Plain-Python representation (SI units)."""
        return {
            "lengths": self.lengths.tolist(),
            "masses": self.masses.tolist(),
            "com": self.com.tolist(),
            "inertia": self.inertia.tolist(),
            "viscous_friction": self.viscous_friction.tolist(),
            "gravity": self.gravity,
            "saturation": self.saturation.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Parameters":
        """Inverse of :meth:`to_dict`; unknown keys are an error."""
        known = {f.name for f in dataclasses.fields(cls)}
        if not isinstance(d, dict):
            raise ParameterError(f"expected an object with the fields {sorted(known)}, got {type(d).__name__}")
        extra = set(d) - known
        if extra:
            raise ParameterError(f"unknown parameter field(s) {sorted(extra)}; known: {sorted(known)}")
        missing = {"lengths", "masses", "com", "inertia", "viscous_friction"} - set(d)
        if missing:
            raise ParameterError(f"missing parameter field(s) {sorted(missing)}")
        return cls(**d)

    def __eq__(self, other) -> bool:
        if not isinstance(other, Parameters):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def __repr__(self) -> str:
        d = self.to_dict()
        body = ", ".join(f"{k}={v}" for k, v in d.items())
        return f"Parameters({body})"
