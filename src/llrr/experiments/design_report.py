"""What ``llrr design`` prints: LMI gains with certificates and the GA excitation trajectory."""

from __future__ import annotations


from ..design import (
    ExcitationProblem, InfeasibleLMIError, calibration_lmi, inertia_norm_bound, mdot_norm_bound, observer_lmi,
    optimise_excitation,
)
from ..dynamics import base_parameters
from ..estimators import PAPER_ALPHA, PAPER_K0, PAPER_X
from ..parameters import Parameters
from ..simulation import load_scenario
from ..simulation.trajectories import RangeOfMotion

__all__ = ["run_design", "excitation_scenario"]


def excitation_scenario(excitation: dict, name: str = "calibration-ga") -> dict:
    """A calibration scenario (dict for :class:`~llrr.simulation.Scenario`) following a GA trajectory.

    ``excitation`` is an ``ExcitationResult.to_dict()``; the normal ROM is enforced.
    """
    base = load_scenario("calibration").model_dump(mode="json")
    base.update({"name": name, "rom": {"enforce": True}})
    base["trajectory"] = {"kind": "sum_of_sines", "offset_deg": [0.0, -90.0, 90.0],
                          "amplitude_deg": excitation["amplitude_deg"], "frequency": excitation["frequency_hz"],
                          "frequency_unit": "hz", "max_frequency_hz": 0.2}
    return base


def scenario_toml(d: dict) -> str:
    """TOML text of a scenario dict (written with tomli-w).

    TOML has no null: ``None`` entries are dropped (their defaults are ``None``), except a noise-free
    ``sensors.snr_db``, written as ``"none"``.
    """
    import copy

    import tomli_w

    d = copy.deepcopy(d)
    if isinstance(d.get("sensors"), dict) and "snr_db" in d["sensors"] and d["sensors"]["snr_db"] is None:
        d["sensors"]["snr_db"] = "none"

    def drop_none(x):
        if isinstance(x, dict):
            return {k: drop_none(v) for k, v in x.items() if v is not None}
        if isinstance(x, list):
            return [drop_none(v) for v in x]
        return x

    header = "# calibration scenario written by `llrr design --scenario-out` (GA trajectory, normal ROM)\n"
    return header + tomli_w.dumps(drop_none(d))


def run_design(seed: int = 0, n_gen: int = 30, pop_size: int = 60, uncertainty: float = 0.2,
               dq_max=(2.0, 2.0, 2.0)) -> dict:
    """LMI designs (eqs. 19/26 and 25/33) and the excitation trajectory (eq. 27)."""
    chi0 = base_parameters(Parameters.table2().with_bsip_uncertainty(uncertainty))
    rom = RangeOfMotion.normal().limits()
    zeta = mdot_norm_bound(chi0, rom, dq_max)
    paper_cal = calibration_lmi(PAPER_ALPHA, PAPER_K0, gamma=15.691)
    best_cal = calibration_lmi(PAPER_ALPHA, PAPER_K0)
    ndo = observer_lmi(zeta, Y=1.0 / PAPER_X)
    try:
        observer_lmi(30.0, Y=PAPER_X)
        printed = "feasible"
    except InfeasibleLMIError as exc:
        printed = f"infeasible: {exc}"
    paper_gamma = observer_lmi(zeta, Y=1.0 / PAPER_X, Gamma=0.9542e-3)
    normal = optimise_excitation(ExcitationProblem(), seed=seed, n_gen=n_gen, pop_size=pop_size)
    env = ExcitationProblem(rom=load_scenario("calibration").range_of_motion(), max_frequency_hz=0.2316)
    envelope = optimise_excitation(env, seed=seed, n_gen=n_gen, pop_size=pop_size)
    return {
        "model": "Table 2 with +%.0f %% BSIPs (eq. 30)" % (100 * uncertainty),
        "zeta": {"value": zeta, "definition": "max ||dM/dt||_2 over the normal ROM and |dq_i| <= dq_max",
                 "dq_max_rad_s": list(dq_max), "eq32_norm_M_max": inertia_norm_bound(chi0, rom)},
        "calibration_lmi": {"paper": paper_cal.to_dict(), "max_margin": best_cal.to_dict(),
                            "gamma_range": [0.0, 2 * PAPER_ALPHA / PAPER_K0]},
        "observer_lmi": {"paper_X": ndo.to_dict(), "paper_Gamma_check": paper_gamma.to_dict(),
                         "printed_Y_0.0028": printed},
        "excitation": {
            "normal_rom_0.2Hz": normal.to_dict(),
            "eq28_envelope": envelope.to_dict(),
            "note": "kappa_eq28 'hz' violates the 0.2 Hz cap and the normal ROM; 'rad_s' meets the cap",
        },
    }


def subject_nominal(height: float | None = None, mass: float | None = None, calibration=None,
                    allow_out_of_range: bool = False):
    """(nominal Parameters, {"height_m", "mass_kg"}) for ``llrr design --height H --mass M`` (the BSIP tables) or
    ``--from-calibration CAL`` (the nominal model that calibration started from, and its subject)."""
    if calibration is not None:
        if height is not None or mass is not None:
            raise ValueError("give --from-calibration or --height/--mass, not both")
        from ..estimators.results import CalibrationResult

        cal = CalibrationResult.load(calibration)
        subj = cal.metadata.get("subject") or {}
        h, m = subj.get("height_m"), subj.get("mass_kg")
        if cal.metadata.get("nominal_parameters"):
            p = Parameters.from_dict(cal.metadata["nominal_parameters"])
        elif h is not None and m is not None:
            p = Parameters.from_subject(h, m, allow_out_of_range=allow_out_of_range)
        else:
            raise ValueError(f"{calibration}: the calibration records neither its nominal parameters nor its subject "
                             "(metadata.subject.height_m, mass_kg); give --height and --mass")
        if h is None or m is None:
            raise ValueError(f"{calibration}: metadata.subject has no height_m/mass_kg (the scenario needs the "
                             "subject); give --height and --mass")
        return p, {"height_m": float(h), "mass_kg": float(m)}
    if height is None or mass is None:
        raise ValueError("give both --height and --mass (or --from-calibration CAL) to design for a subject")
    return Parameters.from_subject(height, mass, allow_out_of_range=allow_out_of_range), \
        {"height_m": float(height), "mass_kg": float(mass)}


def subject_scenario(design, subject: dict, name: str = "calibration-designed",
                     allow_out_of_range: bool = False) -> dict:
    """A calibration scenario (dict for :class:`~llrr.simulation.Scenario`) for ``subject`` following a
    :class:`~llrr.design.SubjectDesign` trajectory, normal ROM enforced, at the design's SNR and duration."""
    base = load_scenario("calibration").model_dump(mode="json")
    x = design.to_dict()
    base.update({"name": name, "rom": {"enforce": True}, "duration_s": design.duration})
    base["subject"] = {"model": "anthropometric", "height_m": subject["height_m"], "mass_kg": subject["mass_kg"],
                       **({"allow_out_of_range": True} if allow_out_of_range else {})}
    base["sensors"] = {**base["sensors"], "snr_db": design.snr_db}
    base["trajectory"] = {"kind": "sum_of_sines", "offset_deg": x["offset_deg"], "amplitude_deg": x["amplitude_deg"],
                          "frequency": x["frequency_hz"], "frequency_unit": "hz", "max_frequency_hz": 0.2}
    return base
