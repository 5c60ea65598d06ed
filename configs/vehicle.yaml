# Controller for a real PX4 vehicle: output in NORMALIZED thrust 0..1 (what SET_ATTITUDE_TARGET
# takes). The attitude section is used only in simulation (on the vehicle PX4 closes the attitude loop).
#
# Position gains in PHYSICAL UNITS (gain_unit: acceleration): Lambda in (m/s^2) per metre of S,
# 1/rho2 and 1/rho1 in m/s^2 units; the controller converts them to normalized thrust with
# m_hat = hover_hat / g, hover_hat = -eps_hat[z] (started at MPC_THR_HOVER by the daemon, then
# learned) clamped to hover_thrust_range. No mass, no thrust model: the same gains mean the same
# loop on every airframe, and a payload that raises the hover thrust keeps the loop's bandwidth.
#
# Chosen on the linearised loop (scripts/tune_position.py; docs/paper.md "Margins", "Choosing the gains",
# "Acceleration feedback"), with the acceleration feedback K_a = 0.2 on x/y (below): minimise the loop's
# position RMSE after a steady 0.77 m/s^2 acceleration step (the e2e's 1 N wind on the laden light_quad)
# over s 10-15, plus over the last 5 s of a 30 s hold with two 0.38 m/s^2 1-cos gusts in it (PX4
# attitude-loop model, VO 60 ms), subject to
#   - phase >= 45 deg and gain >= 6 dB (high and low side) at the daemon's floors (150 ms inner-loop lag +
#     50 ms VO + the 100 Hz loop; z: 30 ms motors);
#   - phase >= 35 deg and gain >= 5 dB against the PX4 attitude loops (gains x0.7-1.3, motors 20-80 ms,
#     VO 10-80 ms) of 40 airframes of the robustness family drawn with seed 1 (`--family 40`; the sweep
#     judges seed 0). K_a lifts the phase at the crossover but also the loop gain above it, where PX4's
#     attitude loop with slow motors resonates (~9 rad/s): K_a 0.3 leaves <= 4.5 dB there, 0.2 keeps 5-6;
#   - a 0.5 m step with no more than 10 % overshoot, settled to 5 cm within 3 s, and within 1.2 cm RMS
#     4-6 s after it (the integrator's tail; tests/sim's 2 cm hold check) at VO 10 and 80 ms (PX4 model).
# Chosen: x/y Lambda 2.1 (m/s^2)/m, K2 1.25 s, rho2 2.6 (Ki = Xi / rho2 = 0.48 /s^2 per m), K_a 0.2 at 5 Hz
#   (was Lambda 1.1, K2 1.75, Ki 0.17, no K_a; PX4's defaults are MPC_XY_P 0.95, VEL_P/I/D_ACC 1.8/0.4/0.2):
#   RMSE 0.030 m over s 10-15 after the step (was 0.127; PX4 0.037), 0.053 m with gusts (was 0.104; PX4 0.069);
#   step overshoot 0.9 / 0.2 %, settled in 1.92 / 1.76 s at VO 10 / 80 ms (was 0 %, 2.82 / 2.68 s); family worst
#   35.9 deg / 5.4 dB. (First choice, Lambda 1.9, K2 1.2, rho2 3: 0.039 / 0.061 m, 6.1 dB; its e2e jump hold was
#   5.02-5.04 cm, just over the issue's 5 cm.) z unchanged (Lambda 5.5, K2 0.81, Ki 1.5, no K_a).
# Measured (`companion margins --config configs/vehicle.yaml [--inner-lag 0.15]`, 2026-12-16):
#   floors (150 ms lag + 50 ms VO, 100 Hz):  x/y PM 47.0 deg, GM 17.9 dB, low-side GM 21.0 dB, w_c 2.48 rad/s; z PM 45.9 deg, GM 11.9 dB
#   PX4 P + rate PID (default gains), VO 50 ms: x/y PM 47.4 deg, GM 8.7 dB, w_c 2.62 rad/s; step 0.5 %, 1.84 s to 10 %
# Offline flights (python -m tests.sim.flight) and end to end on light_quad: README "Robustness sweep".
# K1 small and r1, r2 near 1 keep the loop near-linear (r2 = 1.1 lost damping at small speeds).
# The switching gain |W^T Phi| sig^chi(S) is a relay near S = 0 (chi -> 0); any relay gain
# limit-cycles against the inner loop's lag (a 25 % off-centre payload with rho1 = 20 drove W_hat into
# a +-12 deg roll/pitch limit cycle at ~1.3 Hz), so W_hat starts at 0 and learns slowly (rho1 = 2000), with the
# leak varsigma/rho1 = 0.1 /s keeping it small.
# Deviation (switchable, docs/paper.md "Feed-forward"): accel_feedforward adds m_hat * a_ref to eq (18);
# on the circle r 0.9 m / 10 s it takes the tracking RMSE from ~0.2 m to ~0.03-0.05 m.
# Deviation (switchable per axis, docs/paper.md "Acceleration feedback"): accel_feedback K_a subtracts
# m_hat * K_a * a_f from eq (18), a_f the derivative of the estimated velocity low-passed at accel_lpf_hz
# (PX4's MPC_XY_VEL_D_ACC on its 5 Hz-filtered acceleration). Dimensionless: (m/s^2) of command per (m/s^2)
# measured, range [0, 2]; 0 = the paper (configs/sim.yaml). It buys the phase the faster integrator costs.
# The daemon restarts its filter on a VO reset, a VO dropout and a pause (companion/daemon/loop.py).
output:
  thrust_unit: normalized
  thrust_min: 0.05         # keep the motors spinning in flight
  thrust_max: 0.9
  tilt_max_deg: 35.0       # = the daemon's last guard (failsafe.tilt_max_deg 35), so the controller's own anti-windup
                           # acts at the limit; PX4's MPC_TILTMAX_AIR is 45. 20 deg lost 2 of 300 sweep cases (light
                           # airframes lurching ~2 m after a heavy off-centre payload pushed back too slowly, issue 9)
  torque_max_nm: [1.0, 1.0, 1.0]

position:
  gain_unit: acceleration  # Lambda in (m/s^2)/m, 1/rho in m/s^2 units (converted by m_hat = hover_hat / g)
  hover_thrust_range: [0.25, 0.85]   # clamp of hover_hat (normalized): m_hat is never 0 or absurd
  accel_feedforward: true  # deviation from eq (18): + m_hat * a_ref (the reference's acceleration)
  accel_feedback: [0.2, 0.2, 0.0]  # deviation from eq (18): - m_hat * K_a * a_f, K_a in (m/s^2)/(m/s^2), ENU x, y, z
  accel_lpf_hz: 5.0        # low-pass of a_f (the derivative of the estimated velocity), Hz (PX4: 5)
  k1: [0.02, 0.02, 0.05]
  k2: [1.25, 1.25, 0.81]
  r1: 1.05
  r2: 1.02
  lambda: [2.1, 2.1, 5.5]  # (m/s^2) per metre of S
  m: [1.5, 1.5, 1.5]
  alpha: 10.0
  beta: 10.0
  rho1: 2000.0             # W_hat learns slowly: the switching term is a relay (see above)
  rho2: [2.6, 2.6, 0.54]   # Ki = Xi / rho2: 0.48 (x, y: with K_a 0.2, within the floors, the family's PX4 loops and the step spec), 1.5 (z)
  varsigma: 200.0          # leak varsigma/rho1 = 0.1 /s: W_hat (the switching gain) decays at rest
  xi_floor: 0.8            # deviation (update laws only): Xi = 0 on the ground; ~K2_z so z learns there as in flight
  rbf:
    neurons: 70
    width: 1.0
    weight_init: 0.0       # the switching gain starts at 0 (any initial relay limit-cycles, see above)
    centre_half_range: 0.5
    seed: 1
    input_scale: {e: 2.0, e_dot: 2.0, ref: 5.0}

attitude:
  k1: [0.2, 0.2, 0.2]
  k2: [0.25, 0.25, 0.25]
  r1: 1.4
  r2: 1.1
  lambda: [0.6, 0.6, 0.6]
  m: [1.5, 1.5, 1.5]
  alpha: 10.0
  beta: 10.0
  rho1: 10.0
  rho2: 1.0
  varsigma: 5.0
  xi_floor: 0.0
  rbf:
    neurons: 70
    width: 1.0
    weight_init: 0.01
    centre_half_range: 0.5
    seed: 2
    input_scale: {e: 0.5, e_dot: 2.0, ref: 1.0}
