"""The paper's study in one function: calibration, squat and leg press for every registered
method (the paper's ID, NDO, IID, INDO and llrr's GMO, KF, STO), plus the experiments behind the
18 requirements.

Which model a method runs on comes from its registration (``llrr.estimators.registry``): the
nominal model (ID, NDO), the paper's online calibration inside the method (IID, INDO), or the
model of the batch calibration (``llrr calibrate``'s default, with its identified friction) of
the same calibration log (GMO, KF, STO), with the sensor noise of each recording's SNR.

``run_study(StudyConfig())`` is what ``llrr reproduce`` runs.  Every random
number comes from the scenario seeds derived from ``config.seed``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from .._version import __version__
from ..model import RobotModel
from ..estimators import EstimateResult, OnlineCalibrator
from ..estimators.estimators import calibrated_model
from ..estimators.output import DEFAULT_DISPLAY_CUTOFF_HZ, DEFAULT_DISPLAY_ORDER, BiofeedbackFilter
from ..estimators.registry import get as method_spec, make_estimator, names as method_names, run_all
from ..estimators.results import CalibrationResult
from ..evaluation.metrics import compute_metrics, step_response
from ..evaluation.requirements import evaluate_requirements
from ..simulation import KG_TO_NM, Recording, Scenario, load_scenario, simulate
from ..simulation.simulate import noise_free_key

__all__ = ["StudyConfig", "StudyResult", "run_study", "METHODS", "methods"]


def methods() -> tuple[str, ...]:
    """Every registered method (the study runs them all)."""
    return method_names()


#: the registered methods at import (kept for callers that want a constant)
METHODS = methods()


class StudyConfig(BaseModel):
    """Settings of ``llrr reproduce`` (paper conditions by default)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    seed: int = Field(0, ge=0)
    snr_db: float | None = Field(40.0, ge=0.0, le=200.0)
    uncertainty: float = Field(0.2, gt=-0.9, lt=2.0)
    height_m: float | None = Field(None, gt=0.5, lt=2.5)
    mass_kg: float | None = Field(None, gt=10.0, lt=250.0)
    calibration: str = "calibration"
    squat: str = "squat"
    leg_press: str = "leg_press"
    ndo_x: float = Field(0.0028, gt=0.0, le=1.0)  # X = Y^-1 of Section 6.4
    alpha: float = Field(1.0, gt=0.0, le=100.0)
    K0: float = Field(0.0212, gt=0.0, le=1e3)
    calibration_filter_hz: float | None = Field(2.0, gt=0.0, le=100.0)
    requirements: bool = True
    #: the biofeedback output stage (a causal Butterworth low-pass of every method's estimate)
    display_order: int = Field(DEFAULT_DISPLAY_ORDER, ge=1, le=8)
    display_cutoff_hz: float | None = Field(DEFAULT_DISPLAY_CUTOFF_HZ, gt=0.0, lt=500.0)
    #: options of the registered methods (e.g. {"gmo_gain": 25.0, "kf_torque_rate": 1.0}); see docs/estimators.md
    estimator_options: dict = Field(default_factory=dict)

    @field_validator("estimator_options")
    @classmethod
    def _known_options(cls, v):  # a misspelt option would otherwise be ignored: the run without it
        from ..estimators.registry import specs

        known = sorted({o for s in specs() for o in s.options})
        unknown = sorted(set(v) - set(known))
        if unknown:
            raise ValueError(f"{', '.join(map(str, unknown))}: no registered method takes it; the options are "
                             f"{', '.join(known)}")
        return v
    # scenario fields (nested dicts, as in the TOML) applied to the study's scenarios before the overrides
    # above, keyed "all", "calibration", "squat" or "leg_press" (population studies); None: the scenarios as is
    scenario_overrides: dict[str, dict] | None = None

    def scenario(self, name: str, seed_offset: int = 0, over: dict | None = None) -> Scenario:
        sc = load_scenario(name)
        if self.scenario_overrides:
            role = {self.calibration: "calibration", self.squat: "squat", self.leg_press: "leg_press"}.get(name)
            for key in ("all", role):
                if key in self.scenario_overrides:
                    sc = _with_fields(sc, self.scenario_overrides[key], name)
        sc = sc.with_overrides(seed=self.seed + seed_offset, snr_db=self.snr_db, uncertainty=self.uncertainty,
                               height=self.height_m, mass=self.mass_kg)
        if over:
            d = sc.model_dump()
            for k, v in over.items():
                if isinstance(v, dict):
                    d[k] = {**d[k], **v}
                else:
                    d[k] = v
            sc = Scenario.from_dict(d, source=f"scenario {name!r}")
        return sc


def _with_fields(sc: Scenario, over: dict, name: str) -> Scenario:
    """``sc`` with the fields of ``over`` (a dict value updates that table's keys), validated again."""
    d = sc.model_dump()
    for k, v in over.items():
        d[k] = {**d[k], **v} if isinstance(v, dict) and isinstance(d.get(k), dict) else v
    return Scenario.from_dict(d, source=f"scenario {name!r}")


@dataclass
class StudyResult:
    config: StudyConfig
    calibration: CalibrationResult
    calibration_recording: Recording
    recordings: dict  # exercise -> Recording
    estimates: dict  # exercise -> method -> EstimateResult
    metrics: dict  # exercise -> method -> JointMetrics
    calibration_batch: CalibrationResult | None = None  # the batch calibration of the same log (not the paper's)
    display_metrics: dict = field(default_factory=dict)  # exercise -> method -> JointMetrics of the biofeedback output
    evidence: dict = field(default_factory=dict)  # method -> evidence dict
    requirements: dict = field(default_factory=dict)  # method -> id -> RequirementResult
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = {
            "llrr_version": __version__,
            "config": self.config.model_dump(mode="json"),
            "calibration": _calibration_dict(self.calibration),
            "calibration_batch": None if self.calibration_batch is None else _calibration_dict(self.calibration_batch),
            "exercises": {ex: {m: jm.to_dict() for m, jm in ms.items()} for ex, ms in self.metrics.items()},
            "display": {"settings": {"order": self.config.display_order, "cutoff_hz": self.config.display_cutoff_hz},
                        "delay_s": {m: ev.get("display_delay_s") for m, ev in self.evidence.items()},
                        "exercises": {ex: {m: jm.to_dict() for m, jm in ms.items()}
                                      for ex, ms in self.display_metrics.items()}},
            "methods": {m: {"title": method_spec(m).title, "model": method_spec(m).model,
                            "convergence": method_spec(m).convergence, "paper": method_spec(m).paper}
                        for m in self.metrics.get("squat", {})},
            "requirements": {m: {str(i): r.to_dict() for i, r in rs.items()} for m, rs in self.requirements.items()},
        }
        d.update(self.extra)
        return d


def _calibration_dict(cal: CalibrationResult) -> dict:
    """The calibration block of results.json (the same keys for the online and the batch calibration)."""
    return {
        "chi_true": None if cal.chi_true is None else cal.chi_true.tolist(),
        "chi_initial": cal.chi_initial.tolist(),
        "chi_estimated": cal.chi_hat.tolist(),
        "relative_error": None if cal.relative_error is None else cal.relative_error.tolist(),
        "convergence_time_s": _norm_converged(cal, CONVERGENCE_TOLERANCE),
        "convergence_definition": "first time after which ||chi_hat - chi|| / ||chi|| stays <= "
                                  f"{CONVERGENCE_TOLERANCE:g} (chi: truth, else the final estimate); null for a "
                                  "batch fit, which has no history",
        "convergence_time_per_parameter_s": [None if not np.isfinite(v) else float(v)
                                             for v in cal.convergence_time_s],
        "convergence_time_per_parameter_tolerance": cal.tolerance,
        "condition_number": cal.condition_number,
    }


#: tolerance of the summary convergence time in results.json (relative norm error); the
#: per-parameter times use the calibrator's 2 % and are null where a parameter does not stay
#: within it (under 40 dB the ankle parameters wander by a few % with alpha = 1)
CONVERGENCE_TOLERANCE = 0.02
#: requirement 14 moves the hip and knee to this close to the configured ROM limits [deg]
ROM_MARGIN_DEG = 5.0


def _norm_converged(cal: CalibrationResult, tol: float):
    if cal.chi_history.size == 0:
        return None
    ref = cal.chi_true if cal.chi_true is not None else cal.chi_hat
    err = np.linalg.norm(cal.chi_history - ref, axis=1) / np.linalg.norm(ref)
    ok = err <= tol
    if not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return float(cal.time_history[0] if bad.size == 0 else cal.time_history[bad[-1] + 1])


@dataclass
class _Calibration:
    """The calibrations of one calibration log: the paper's online one and the batch one."""

    online: CalibrationResult
    batch: CalibrationResult | None
    recording: Recording
    batch_error: str | None = None


def _sensor_noise(rec: Recording) -> dict:
    """The sensors' noise of a recording from its SNR (simulation metadata), else measured from it."""
    ns = rec.metadata.get("noise_sigma")
    if ns and ns.get("q") is not None and ns.get("dq") is not None:
        return {"sigma_q": ns["q"], "sigma_dq": ns["dq"]}
    from ..estimators.momentum import sensor_noise

    m = sensor_noise(rec)
    return {"sigma_q": m["q"], "sigma_dq": m["dq"]}


def _estimators(nominal: RobotModel, cfg: StudyConfig, cal: _Calibration | None, rec: Recording):
    cal_opts = {"alpha": cfg.alpha, "K0": cfg.K0, "filter_hz": cfg.calibration_filter_hz}
    opts = {"Y": 1.0 / cfg.ndo_x, "calibrator_options": cal_opts, **_sensor_noise(rec), **cfg.estimator_options}
    out = {}
    for m in methods():
        spec = method_spec(m)
        if spec.model == "calibrated":
            if cal is None or cal.batch is None:
                continue  # no calibrated model: the method is reported as not run
            model = calibrated_model(cal.batch, nominal)
        else:
            model = nominal
        out[m] = make_estimator(m, model, **opts)
    return out


class _Runner:
    """Caches calibrations per (nominal model, noise, seed), and what the simulations share: each
    scenario's noise-free signal power (so that a session with noise runs its noise-free pass once for
    all its seeds and SNRs) and the noise-free recordings themselves."""

    def __init__(self, cfg: StudyConfig, progress):
        self.cfg = cfg
        self.progress = progress or (lambda msg: None)
        self._cal = {}
        self._power = {}  # noise_free_key -> signal_power
        self._clean = {}  # the whole scenario (JSON) -> its noise-free Recording

    def simulate(self, sc: Scenario, built=None) -> Recording:
        """``simulate(sc)`` (``built``: ``sc.build()`` if the caller has it), with the noise-free pass shared
        (the same numbers)."""
        key = noise_free_key(sc)
        clean = sc.sensors.snr_db is None or not sc.sensors.noisy_channels
        whole = sc.model_dump_json() if clean else None  # a recording's metadata names its own scenario
        if clean and whole in self._clean:
            return self._clean[whole]
        rec = simulate(sc if built is None else built, signal_power=self._power.get(key))
        self._power.setdefault(key, rec.metadata["signal_power"])
        if clean:
            self._clean[whole] = rec
        return rec

    def calibrate(self, uncertainty=None, snr_db=..., seed_offset=0) -> _Calibration:
        u = self.cfg.uncertainty if uncertainty is None else uncertainty
        snr = self.cfg.snr_db if snr_db is ... else snr_db
        key = (u, snr, seed_offset)
        if key not in self._cal:
            from ..estimators.batch_calibration import BatchCalibrator, CalibrationError

            sc = self.cfg.scenario(self.cfg.calibration, seed_offset).with_overrides(snr_db=snr, uncertainty=u)
            b = sc.build()
            rec = self.simulate(sc, b)
            cal = OnlineCalibrator(_estimator_model(b), b.dt, alpha=self.cfg.alpha, K0=self.cfg.K0,
                                   filter_hz=self.cfg.calibration_filter_hz).run(rec)
            try:
                batch, err = BatchCalibrator(_estimator_model(b), b.dt).run(rec), None
            except CalibrationError as e:  # refused: the calibrated methods are not run on it
                batch, err = None, str(e)
            self._cal[key] = _Calibration(cal, batch, rec, err)
        return self._cal[key]

    def estimate(self, sc: Scenario, cal: _Calibration, rec: Recording | None = None):
        b = sc.build()
        rec = self.simulate(sc, b) if rec is None else rec
        est = _estimators(_estimator_model(b), self.cfg, cal, rec)
        return rec, run_all(est, rec, calibration=cal.online)  # the paper's calibration for IID and INDO


def _estimator_model(b) -> RobotModel:
    """The estimators' nominal model: nominal BSIPs with the plant's (known) viscous friction (paper)."""
    return RobotModel.from_parameters(b.nominal_params).replace(viscous=b.true_params.viscous_friction)


def _hk(values):
    return [values[0], values[1]]


def _mape_hk(res: EstimateResult, rec: Recording, joints=(0, 1)):
    jm = compute_metrics(res.tau_int_hat, rec.tau_int, res.valid)
    return max(jm.MAPE[j] if jm.MAPE[j] is not None else float("inf") for j in joints)


def _steady_band(res: EstimateResult, rec: Recording, settle=1.0) -> float:
    """95th percentile of |e| where tau_int has been constant for >= settle s (worst of hip, knee)."""
    t = rec.time
    worst = 0.0
    for j in (0, 1):
        tau = rec.tau_int[:, j]
        change = np.flatnonzero(np.diff(tau) != 0) + 1
        last_change = np.zeros_like(t)
        idx = np.searchsorted(change, np.arange(len(t)), side="right") - 1
        ok = idx >= 0
        last_change[ok] = t[change[idx[ok]]]
        steady = (t - last_change >= settle) & res.valid
        e = np.abs(res.tau_int_hat[steady, j] - tau[steady])
        worst = max(worst, float(np.percentile(e, 95)) if e.size else float("inf"))
    return worst


def _step_metrics(res: EstimateResult, rec: Recording, t_step: float):
    return [step_response(rec.time, res.tau_int_hat[:, j], rec.tau_int[:, j], t_step) for j in (0, 1)]


def _display(cfg: StudyConfig, rec: Recording, res: EstimateResult) -> np.ndarray:
    """The biofeedback output of an estimate (NaN where the estimate is not valid)."""
    return BiofeedbackFilter(rec.sample_period, cfg.display_order, cfg.display_cutoff_hz).run(res.tau_int_hat,
                                                                                               res.valid)


def run_study(cfg: StudyConfig | None = None, progress: Callable[[str], None] | None = None) -> StudyResult:
    """Run the whole study (see module docstring)."""
    cfg = cfg or StudyConfig()
    R = _Runner(cfg, progress)
    if cfg.requirements:  # requirement 3 needs these noise-free sessions: first, so that the noisy ones share them
        R.calibrate(snr_db=None)
        R.simulate(cfg.scenario(cfg.leg_press).with_overrides(snr_db=None))
    R.progress("calibration (eq. 28, subject relaxed)")
    cals = R.calibrate()
    recordings, estimates, metrics, display = {}, {}, {}, {}
    for ex, name in (("squat", cfg.squat), ("leg_press", cfg.leg_press)):
        R.progress(f"{ex}: simulate and estimate")
        rec, est = R.estimate(cfg.scenario(name), cals)
        recordings[ex], estimates[ex] = rec, est
        metrics[ex] = {m: compute_metrics(r.tau_int_hat, rec.tau_int, r.valid) for m, r in est.items()}
        for m, r in est.items():
            r.internals["display"] = _display(cfg, rec, r)
        display[ex] = {m: compute_metrics(r.internals["display"], rec.tau_int, r.valid) for m, r in est.items()}
    result = StudyResult(cfg, cals.online, cals.recording, recordings, estimates, metrics,
                         calibration_batch=cals.batch, display_metrics=display)
    if cals.batch_error:
        result.extra["calibration_batch_error"] = cals.batch_error
    if cfg.requirements:
        result.evidence = _requirement_evidence(cfg, R, result)
        result.requirements = evaluate_requirements(result.evidence)
    return result


def _requirement_evidence(cfg: StudyConfig, R: _Runner, S: StudyResult) -> dict:
    METHODS = list(S.estimates["squat"])  # the methods that ran (a calibrated method without a model did not)
    ev = {}
    for m in METHODS:
        spec = method_spec(m)
        ev[m] = {"inputs": "q, dq, tau_a", "needs_calibration": spec.needs_calibration,
                 "convergence": spec.convergence, "convergence_note": spec.convergence_note}
    cal = R.calibrate()
    sq, sq_est = S.recordings["squat"], S.estimates["squat"]
    t_step = 5.0
    for m in METHODS:
        jm = S.metrics["squat"][m]
        st = _step_metrics(sq_est[m], sq, t_step)
        std = [step_response(sq.time, np.nan_to_num(sq_est[m].internals["display"][:, j]), sq.tau_int[:, j], t_step)
               for j in (0, 1)]
        ev[m].update({
            "display_delay_s": [s.delay_s for s in std],
            "delay_s": [s.delay_s for s in st],
            "settling_time_s": [s.settling_time_s for s in st],
            "overshoot_pct": [s.overshoot_pct for s in st],
            "error_band_nm": _steady_band(sq_est[m], sq),
            "r2_hip_knee": _hk(jm.R2),
            "rmspe_hip_knee": _hk(jm.RMSPE),
            "squat_mape": _hk(jm.MAPE),
        })

    # 3: noise sensitivity (leg press, 20 %): RMSE(40 dB) - RMSE(no noise)
    R.progress("requirements 3-4: noise and BSIP sensitivity")
    lp = cfg.leg_press
    rmse = lambda res, rec: compute_metrics(res.tau_int_hat, rec.tau_int, res.valid).RMSE
    cal_clean = R.calibrate(snr_db=None)
    rec_n, est_n = S.recordings["leg_press"], S.estimates["leg_press"]
    rec_c, est_c = R.estimate(cfg.scenario(lp).with_overrides(snr_db=None), cal_clean)
    # 4: BSIP sensitivity (no noise): RMSE(20 %) - RMSE(true parameters)
    cal_true = R.calibrate(uncertainty=0.0, snr_db=None)
    rec_t, est_t = R.estimate(cfg.scenario(lp).with_overrides(snr_db=None, uncertainty=0.0), cal_true)
    for m in METHODS:
        if m not in est_c or m not in est_t:
            continue
        a, b, c = rmse(est_n[m], rec_n), rmse(est_c[m], rec_c), rmse(est_t[m], rec_t)
        ev[m]["noise_sensitivity_nm"] = float(np.mean([a[0] - b[0], a[1] - b[1]]))
        ev[m]["bsip_sensitivity_nm"] = float(np.mean([b[0] - c[0], b[1] - c[1]]))

    # 5: accurate model parameters (squat, 40 dB)
    R.progress("requirement 5: accurate model parameters")
    cal_acc = R.calibrate(uncertainty=0.0)
    rec5, est5 = R.estimate(cfg.scenario(cfg.squat).with_overrides(uncertainty=0.0), cal_acc)
    for m in METHODS:
        if m not in est5:
            continue
        ev[m]["accurate_model_mape"] = _mape_hk(est5[m], rec5)

    # 11: distal joint only (ankle +-15 deg at 0.1 Hz, 9.8 N m ankle step)
    R.progress("requirement 11: distal joint only")
    distal = cfg.scenario(cfg.squat, over={
        "name": "distal-only", "duration_s": 30.0,
        "trajectory": {"kind": "sum_of_sines", "offset_deg": (-90.0, 0.0, 90.0),
                       "amplitude_deg": [[0.0], [0.0], [15.0]], "frequency": [[0.1], [0.1], [0.1]],
                       "frequency_unit": "hz"},
        "interaction": [{"joint": "ankle", "t_start": 5.0, "value": 9.8}],
    })
    rec11, est11 = R.estimate(distal, cal)
    for m in METHODS:
        if m not in est11:
            continue
        ev[m]["distal_mape"] = _mape_hk(est11[m], rec11, joints=(2,))

    # 13: second session, new noise seed, first session's calibration
    R.progress("requirement 13: second session with the stored calibration")
    rec13, est13 = R.estimate(cfg.scenario(cfg.squat, seed_offset=1000), cal)
    for m in METHODS:
        if m not in est13:
            continue
        ev[m]["second_session_mape"] = _hk(compute_metrics(est13[m].tau_int_hat, rec13.tau_int, est13[m].valid).MAPE)

    # 14: ROM limits (hip flexion 0-115, knee flexion 0-130)
    R.progress("requirements 14-16: ROM limits, repetitions, force ranges")
    sq_sc = cfg.scenario(cfg.squat)
    hip_max = sq_sc.rom.hip_flexion_deg[1] - ROM_MARGIN_DEG - (sq_sc.trajectory.start_deg or (-90.0,))[0] - \
        sq_sc.backrest_deg
    knee_max = sq_sc.rom.knee_flexion_deg[1] - ROM_MARGIN_DEG
    rom_sc = cfg.scenario(cfg.squat, over={"name": "rom-limits", "trajectory": {
        "hip_deg": float(np.clip(hip_max, 1.0, 180.0)), "knee_deg": float(np.clip(knee_max, 1.0, 180.0)),
        "repetitions": 2}})
    rec14, est14 = R.estimate(rom_sc, cal)
    for m in METHODS:
        if m not in est14:
            continue
        ev[m]["rom_limits_mape"] = _mape_hk(est14[m], rec14)
    # 15: 1 and 25 repetitions
    worst15 = {m: 0.0 for m in METHODS}
    for reps in (1, 25):
        rec15, est15 = R.estimate(cfg.scenario(cfg.squat, over={"trajectory": {"repetitions": reps}}), cal)
        for m in METHODS:
            worst15[m] = max(worst15[m], _mape_hk(est15[m], rec15)) if m in est15 else float("inf")
    for m in METHODS:
        ev[m]["repetitions_mape"] = worst15[m]
    # 16: force ranges, leg press
    worst16 = {m: 0.0 for m in METHODS}
    full = np.array([15.0, 15.0, 10.0]) * KG_TO_NM
    for frac in (1 / 3, 2 / 3, 1.0):
        v = full * frac
        segs = [{"joint": j, "t_start": 5.0, "t_end": 20.0, "value": float(v[i])}
                for i, j in enumerate(("hip", "knee", "ankle"))]
        rec16, est16 = R.estimate(cfg.scenario(lp, over={"interaction": segs}), cal)
        for m in METHODS:
            worst16[m] = max(worst16[m], _mape_hk(est16[m], rec16, joints=(0, 1, 2))) if m in est16 else float("inf")
    for m in METHODS:
        ev[m]["force_range_mape"] = worst16[m]
    return ev
