"""Issue 11's acceptance on the whole study: llrr's best method (KF) across subjects and on MuJoCo."""

import numpy as np
import pytest

from llrr.estimators import BatchCalibrator
from llrr.estimators.estimators import calibrated_model, noise_options
from llrr.estimators.registry import make_estimator
from llrr.evaluation.metrics import compute_metrics
from llrr.experiments.study import StudyConfig, run_study
from llrr.model import RobotModel
from llrr.simulation import load_scenario, simulate


@pytest.mark.slow
@pytest.mark.parametrize("height, mass, uncertainty", [(1.60, 55.0, 0.2), (1.85, 85.0, -0.2)],
                         ids=["1.60m-55kg+20%", "1.85m-85kg-20%"])
def test_kf_meets_17_requirements_for_other_subjects(height, mass, uncertainty):
    res = run_study(StudyConfig(height_m=height, mass_kg=mass, uncertainty=uncertainty))
    passed = [i for i, r in res.requirements["KF"].items() if r.passed]
    assert len(passed) >= 17, {i: r.to_dict() for i, r in res.requirements["KF"].items() if not r.passed}
    for ex in ("squat", "leg_press"):
        assert max(res.metrics[ex]["KF"].MAE[:2]) <= 0.2, (ex, res.metrics[ex]["KF"].MAE)


@pytest.mark.slow
def test_kf_on_the_mujoco_plant_with_coulomb_friction():
    pytest.importorskip("mujoco")
    plant = {"engine": "mujoco", "coulomb_nm": (15.4, 7.4, 2.1)}  # 2 % of the actuator limits
    cal_sc = load_scenario("calibration").with_overrides(plant=plant)
    sq_sc = load_scenario("squat").with_overrides(plant=plant, duration=60.0)
    cal_rec, sq = simulate(cal_sc), simulate(sq_sc)
    b = sq_sc.build()
    nominal = RobotModel.from_parameters(b.nominal_params).replace(viscous=b.true_params.viscous_friction)
    cal = BatchCalibrator(nominal, cal_rec.sample_period).run(cal_rec)  # llrr calibrate's default
    est = make_estimator("KF", calibrated_model(cal, nominal), sq.sample_period, **noise_options(cal)).run(sq)
    mae = compute_metrics(est.tau_int_hat, sq.tau_int, est.valid).MAE
    assert max(mae[:2]) <= 0.5, mae
