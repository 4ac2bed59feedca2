"""Print the numbers quoted in docs/paper-errata.md (run: python examples/errata_numbers.py)."""

import numpy as np

import llrr
from llrr.design import inertia_norm_bound, mdot_norm_bound, observer_lmi, stacked_condition_number
from llrr.estimators import OnlineCalibrator, make_estimator
from llrr.simulation import load_scenario, simulate
from llrr.simulation.trajectories import RangeOfMotion, eq28

CHI_29 = np.array([10.0418, 148.1905, 3.8831, 3.2052, 74.6331, 0.5343, 0.7208, 0.6976, 16.2432])
CHI_30 = np.array([12.83, 189.216, 5.0249, 4.0885, 95.2003, 0.7621, 1.0379, 1.0045, 23.3902])

p = llrr.Parameters.table2()
chi = llrr.base_parameters(p)
chi0 = llrr.base_parameters(p.with_bsip_uncertainty(0.2))
fv = p.viscous_friction
print("E2/E4  max |chi/eq29 - 1| = %.3f %%, max |chi0/eq30 - 1| = %.3f %%"
      % (100 * np.abs(chi / CHI_29 - 1).max(), 100 * np.abs(chi0 / CHI_30 - 1).max()))
b3_label = 0.4214 * 0.2301
alt = llrr.base_parameters(p.replace(com=(0.1622, 0.193, b3_label), inertia=(1.047, 0.6171, 11.9975 * (2 * b3_label) ** 2 / 3)))
print("E2     with b3 = 42.14 %% l3 = %.4f m: max |chi/eq29 - 1| = %.1f %%" % (b3_label, 100 * np.abs(alt / CHI_29 - 1).max()))
print("E4     eq. 30 base-parameter errors: %.0f %% to %.0f %%" % (100 * (CHI_30 / CHI_29 - 1).min(), 100 * (CHI_30 / CHI_29 - 1).max()))

# E6: the literal eqs. 2 / 21 subtract tau_a twice
rec = simulate(load_scenario("leg_press").with_overrides(snr_db=None, uncertainty=0.0))
ok = make_estimator("ID", llrr.RobotModel.from_parameters(p)).run(rec)
literal = ok.tau_int_hat - rec.tau_a - 2 * fv * rec.dq  # tau_d - tau_a - tau_fri with tau_d = M ddq + C + G - tau_a
print("E6     true model, no noise, leg press: MAE consistent form %.3f N m, literal eq. 2 %.1f N m (hip)"
      % (np.abs(ok.tau_int_hat - rec.tau_int).mean(axis=0)[0], np.abs(literal - rec.tau_int).mean(axis=0)[0]))

# E8/E12b/E12c: calibration variants on eq. 28
clean = simulate(load_scenario("calibration").with_overrides(snr_db=None))
noisy = simulate(load_scenario("calibration"))
for name, rec_, kw in [("no noise, backward difference, raw", clean, dict(filter_hz=None, pairing="backward")),
                       ("no noise, midpoint pairing (default)", clean, dict(filter_hz=None)),
                       ("40 dB, raw backward difference (literal)", noisy, dict(filter_hz=None, pairing="backward")),
                       ("40 dB, default (2 Hz filter, midpoint)", noisy, dict())]:
    r = OnlineCalibrator(llrr.RobotModel.from_parameters(p.with_bsip_uncertainty(0.2)), **kw).run(rec_)
    print("E12    calibration %-42s errors %% %s ; all within 2 %% after %s s"
          % (name, np.round(100 * r.relative_error, 2),
             np.round(np.max(r.convergence_time_s), 1) if np.all(np.isfinite(r.convergence_time_s)) else "never"))

# E9: zeta and the LMI
rom = RangeOfMotion.normal().limits()
print("E9     max ||M_hat|| over the ROM = %.2f (eq. 32's 30); zeta = max ||dM/dt|| (|dq| <= 2 rad/s) = %.2f"
      % (inertia_norm_bound(chi0, rom), mdot_norm_bound(chi0, rom)))
d = observer_lmi(mdot_norm_bound(chi0, rom), Y=1 / 0.0028)
print("E9     X = 0.0028 I: largest Gamma = %.5f I (paper 0.9542e-3 I)" % d.Gamma[0, 0])
Q = np.array([[0.0, a, b] for a in np.linspace(-np.pi, np.pi, 73) for b in np.linspace(-np.pi, np.pi, 73)])
lam = 1e-3 / 0.0028 / np.linalg.eigvalsh(llrr.inertia_matrix(chi, Q)).min(axis=1)
Qr = np.array([[0.0, -np.radians(a), np.radians(b) + np.pi / 2] for a in np.linspace(0, 135, 28) for b in np.linspace(-50, 20, 15)])
lam_r = 1e-3 / 0.0028 / np.linalg.eigvalsh(llrr.inertia_matrix(chi, Qr)).min(axis=1)
print("E10    fastest NDO mode x Ts with the (calibrated ~ true) model, Y = 357 I: %.2f inside the normal ROM, "
      "%.2f over all postures (forward Euler is unstable above 2)" % (lam_r.max(), lam.max()))

# E11: eq. 28 readings
for u in ("hz", "rad_s"):
    q, _, _ = eq28(u).evaluate(np.arange(0, 30, 1e-3))
    ang = np.degrees(llrr.simulation.trajectories.anatomical_angles(q, np.radians(90)))
    print("E11    eq. 28 in %-5s: kappa (20 Hz samples, 30 s) = %.2f; hip flexion %.0f..%.0f, knee %.0f..%.0f, ankle %.0f..%.0f deg"
          % (u, stacked_condition_number(eq28(u)), ang[:, 0].min(), ang[:, 0].max(), ang[:, 1].min(), ang[:, 1].max(),
             ang[:, 2].min(), ang[:, 2].max()))
