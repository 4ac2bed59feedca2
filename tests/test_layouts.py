"""The packed arrays' layout tables (docs/conventions.md, "Packed arrays") tile their arrays: every field starts
where the previous one ends, the first at the table's base and the last at the array's size (no overlap, no gap);
and the plants behind llrr.simulation.plant.Plant import no private name of another module."""

import ast
from pathlib import Path

import pytest

from llrr import model
from llrr.dynamics import N3, N_BASE
from llrr.estimators import gmo, kernels, kf, momentum, sto
from llrr.model import HOLD_SIZE, SIGN_FILTER_SIZE
from llrr.simulation import closed_loop as cl

AF = momentum.AF_SIZE

# (name, module, [(field, width)] in order, base, size name or value)
TABLES = [
    ("closed-loop state", cl, [("S_Q", N3), ("S_DQ", N3), ("S_QM_PREV", N3), ("S_INT_E", N3), ("S_TAU_APP", N3),
                               ("S_LAG_STARTED", 1)], 0, cl.STATE_SIZE),
    ("record rows", cl, [(f, 1) for f in ("R_QT", "R_DQT", "R_QM", "R_DQM", "R_TAU", "R_INT", "R_QD", "R_DQD",
                                          "R_DDQD", "R_DDQ", "R_APP")], 0, cl.RECORD_ROWS),
    ("traj rows", cl, [(f, 1) for f in ("T_OFFSET", "T_AMP", "T_OMEGA", "T_PHASE")], 0, cl.TRAJ_ROWS),
    ("ctl rows", cl, [(f, 1) for f in ("C_SAT", "C_KP", "C_KD", "C_KI", "C_LAG")], 0, cl.CTL_ROWS),
    ("noise rows", cl, [("N_Q", 1), ("N_DQ", 1)], 0, cl.NOISE_ROWS),
    ("sens rows", cl, [(f, 1) for f in ("SN_SIGMA_Q", "SN_SIGMA_DQ", "SN_QUANT", "SN_OFFSET")], 0, cl.SENS_ROWS),
    ("controller scratch", cl, [("X_M", N3), ("X_H", 1), ("X_V", 1), ("X_FREE", 1), ("X_SIN", 1), ("X_COS", 1)], 0,
     cl.SCRATCH_ROWS),
    ("plant scratch", cl, [("P_M", N3), ("P_A", N3)] + [(f, 1) for f in (
        "P_H", "P_STUCK", "P_FC_DIR", "P_FREE", "P_DQS", "P_K1Q", "P_K1V", "P_K2Q", "P_K2V", "P_K3Q", "P_K3V",
        "P_K4Q", "P_K4V", "P_DQ0", "P_SIN", "P_COS", "P_SIN_STAGE", "P_COS_STAGE")], 0, cl.PLANT_SCRATCH),
    ("smooth plant stages", cl, [(f, 1) for f in ("B_SIN", "B_COS", "B_K1V", "B_K2V", "B_K3V", "B_K4V", "B_K2Q",
                                                   "B_K3Q", "B_SIN_STAGE", "B_COS_STAGE", "B_DQS")], 0, cl.B_ROWS),
    ("loop work", cl, [("W_CTL", cl.SCRATCH_ROWS), ("W_M", N3), ("W_H", 1), ("W_TMP", 1), ("W_Q", 1), ("W_DQ", 1),
                       ("W_PLANT", cl.PLANT_SCRATCH), ("W_B", cl.B_ROWS)], 0, cl.LOOP_WORK),
    ("Coulomb-sign filter", model, [("VF_V", N3), ("VF_STARTED", 1)], 0, SIGN_FILTER_SIZE),
    ("stiction stage", model, [("H_HELD", N3), ("H_STUCK", N3)], 0, HOLD_SIZE),
    ("biquad coefficients", kernels, [(f, 1) for f in ("BQ_B0", "BQ_B1", "BQ_B2", "BQ_A1", "BQ_A2")], 0,
     kernels.BQ_SIZE),
    ("biquad states", kernels, [("BQ_S1", 1), ("BQ_S2", 1)], 0, kernels.BQ_STATES),
    ("acc", kernels, [("A_DQ_PREV", N3), ("A_FILTER", kernels.BQ_STATES * N3), ("A_SEEN", 1)], 0, kernels.ACC_SIZE),
    ("NDO z", kernels, [("Z_Z", N3), ("Z_HOLD", HOLD_SIZE), ("Z_VF", SIGN_FILTER_SIZE)], 0, kernels.NDO_SIZE),
    ("cal", kernels, [("CAL_GAMMA", N3), ("CAL_CHI", N_BASE), ("CAL_P", N_BASE ** 2)], 0, kernels.CAL_SIZE),
    ("pair", kernels, [("PR_Q", N3), ("PR_DQ", N3), ("PR_TAU", N3), ("PR_SEEN", 1)], 0, kernels.PAIR_SIZE),
    ("fst", kernels, [("F_TAU", kernels.BQ_STATES * N3), ("F_W", kernels.BQ_STATES * N3 * N_BASE)], 0,
     kernels.FST_SIZE),
    ("cal_step r", kernels, [("CR_RES", N3), ("CR_STEP", N_BASE)], 0, kernels.CAL_R_SIZE),
    ("momentum state", momentum, [("M_QHAT", N3), ("M_PQ", N3), ("M_DQ_PREV", N3), ("M_STARTED", 1),
                                  ("M_VF", SIGN_FILTER_SIZE), ("M_HOLD", HOLD_SIZE)], 0, AF),
    ("momentum v", momentum, [("V_FREE", N3), ("V_P", N3), ("V_U", N3), ("V_QHAT", N3)], 0, momentum.V_SIZE),
    ("angle filter parameters", momentum, [("AP_R", N3), ("AP_Q", N3), ("AP_K_MIN", 1), ("AP_ON", 1)], 0,
     momentum.AF_PAR),
    ("input row", momentum, [("IN_M", N3 * N3), ("IN_V", momentum.V_SIZE)], 0, momentum.INPUT_SIZE),
    ("KF state", kf, [("KF_P", N3), ("KF_D", N3), ("KF_P00", N3), ("KF_P01", N3), ("KF_P11", N3),
                      ("KF_STARTED", 1)], AF, AF + kf.KF_STATE),
    ("KF parameters", kf, [("KP_QP", N3), ("KP_QD", N3), ("KP_SDQ2", N3), ("KP_PD0", 1)], 0, kf.KF_PAR),
    ("GMO state", gmo, [("G_S", N3), ("G_STARTED", 1)], AF, AF + gmo.GMO_STATE),
    ("STO state", sto, [("ST_P", N3), ("ST_TAU", N3), ("ST_STARTED", 1)], AF, AF + sto.STO_STATE),
    ("STO parameters", sto, [("SP_K1", N3), ("SP_K2", N3)], 0, sto.STO_PAR),
]


@pytest.mark.parametrize("name, module, fields, base, size", TABLES, ids=[t[0] for t in TABLES])
def test_each_layout_table_tiles_its_array(name, module, fields, base, size):
    at = base
    for field, width in fields:
        assert getattr(module, field) == at, f"{name}: {field} = {getattr(module, field)}, expected {at}"
        at += width
    assert at == size, f"{name}: the fields end at {at}, the array has {size}"


def test_the_sizes_the_estimators_allocate_are_their_tables():
    from llrr.estimators import DisturbanceObserver, OnlineCalibrator
    from llrr.parameters import Parameters

    m = model.RobotModel.from_parameters(Parameters.table2())
    assert OnlineCalibrator(m).state.shape == (kernels.CAL_SIZE,)
    assert DisturbanceObserver(m).z.shape == (kernels.NDO_SIZE,)
    assert kf.MomentumKalmanFilter(m).state.shape == (AF + kf.KF_STATE,)
    assert kf.MomentumKalmanFilter(m).par.shape == (kf.KF_PAR,)
    assert gmo.GeneralizedMomentumObserver(m).state.shape == (AF + gmo.GMO_STATE,)
    assert sto.SuperTwistingObserver(m).state.shape == (AF + sto.STO_STATE,)
    assert sto.SuperTwistingObserver(m).par.shape == (sto.STO_PAR,)
    assert kf.MomentumKalmanFilter(m).af.shape == (momentum.AF_PAR,)


SIMULATION = Path(__file__).resolve().parents[1] / "src" / "llrr" / "simulation"
#: the three-joint loop and its two plants
PLANT_MODULES = ("closed_loop.py", "plant.py", "simulate.py", "mujoco_plant.py")


@pytest.mark.parametrize("name", PLANT_MODULES)
def test_the_plants_import_no_private_name_of_another_module(name):
    path = SIMULATION / name
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level and node.module:
            private = [a.name for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
            assert not private, f"{path.name} imports {private} from .{node.module}"
