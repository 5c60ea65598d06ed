# Controller for a real PX4 vehicle: output in NORMALIZED thrust 0..1 (what SET_ATTITUDE_TARGET
# takes). The attitude section is used only in simulation (on the vehicle PX4 closes the attitude loop).
#
# Position gains in PHYSICAL UNITS (gain_unit: acceleration): Lambda in (m/s^2) per metre of S,
# 1/rho2 and 1/rho1 in m/s^2 units; the controller converts them to normalized thrust with
# m_hat = hover_hat / g, hover_hat = -eps_hat[z] (started at MPC_THR_HOVER by the daemon, then
# learned) clamped to hover_thrust_range. No mass, no thrust model: the same gains mean the same
# loop on every airframe, and a payload that raises the hover thrust keeps the loop's bandwidth.
#
# Chosen by optimisation (scripts/tune_position.py; docs/paper.md "Margins", "Choosing the gains"):
# minimise the linearised loop's position RMSE after a steady 0.77 m/s^2 acceleration step (the
# e2e's 1 N wind on the laden light_quad) over s 10-15, plus over the last 5 s of a 30 s hold with
# two 0.38 m/s^2 1-cos gusts in it (PX4 attitude-loop model, VO 60 ms), subject to phase >= 45 deg
# and gain >= 6 dB (high and low side) at the daemon's floors (150 ms inner-loop lag + 50 ms VO +
# the 100 Hz loop; z: 30 ms motors) and a 0.5 m step with no more than 10 % overshoot, settled to
# 5 cm within 3 s at VO 10 and 80 ms (PX4 model). The floors bound the x/y crossover to ~2 rad/s;
# the step spec bounds the integrator (with the lead K2, a faster Ki leaves a slow tail). The
# optimum lies on both constraints (PM 45.0 deg, settling 3.0 s: Lambda 0.98, K2 1.88, rho2 9.53,
# RMSE 0.096 / 0.100 m); chosen a rounded point with 0.18 s of settling in hand:
#   x/y Lambda 1.1 (m/s^2)/m, K2 1.75 s, rho2 10 (Ki = Xi / rho2 = 0.17 /s^2 per m; was Lambda 1.4,
#   K2 1.61, Ki 0.10): RMSE 0.127 m over s 10-15 after the step (was 0.246), 0.104 m with gusts (was 0.165);
#   z unchanged (Lambda 5.5, K2 0.81, Ki 1.5: 0.006 / 0.022 m; the z optimum, 0.001 / 0.017 m, doubles
#   the settling time to ~2.7 s). K1 (c1) adds no freedom to the linear loop: C = Lambda (c1 + K2 s)(1 + Ki/(Lambda s))
#   has three (gain, lead zero c1/K2, integrator zero Ki/Lambda), all reached by Lambda, K2, rho2.
# Measured (`companion margins --config configs/vehicle.yaml [--inner-lag 0.15] [--vo-latency S]`, 2026-12-16):
#   floors (150 ms lag + 50 ms VO, 100 Hz):  x/y PM 45.1 deg, GM 17.5 dB, low-side GM 22.2 dB, w_c 1.92 rad/s; z PM 45.9 deg, GM 11.9 dB
#   PX4 P + rate PID (default gains), VO 50 ms: x/y PM 45.3 deg, GM 10.8 dB, w_c 1.98 rad/s; step 0 %, 2.74 s to 10 %
#   same, VO 10 ms / 80 ms:                  x/y PM 49.9 / 41.9 deg, GM 12.7 / 9.7 dB; z PM 56.4 / 38.1 deg
# Offline flights (python -m tests.sim.flight), both airframes, VO 10-80 ms: 0.5 m jumps settle to 5 cm
# in 2.63-2.86 s without overshoot. End to end on light_quad (tests/daemon/test_airframe_e2e.py) a 25 %
# off-centre payload and 1 N wind + 0.5 N gusts are integrated out within the hold (README "Robust gains").
# K1 small and r1, r2 near 1 keep the loop near-linear (r2 = 1.1 lost damping at small speeds).
# The switching gain |W^T Phi| sig^chi(S) is a relay near S = 0 (chi -> 0); any relay gain
# limit-cycles against the inner loop's lag (a 25 % off-centre payload with rho1 = 20 drove W_hat into
# a +-12 deg roll/pitch limit cycle at ~1.3 Hz), so W_hat starts at 0 and learns slowly (rho1 = 2000), with the
# leak varsigma/rho1 = 0.1 /s keeping it small.
# Deviation (switchable, docs/paper.md "Feed-forward"): accel_feedforward adds m_hat * a_ref to eq (18);
# on the circle r 0.9 m / 10 s it takes the tracking RMSE from ~0.2 m to ~0.03-0.05 m.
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
  k1: [0.02, 0.02, 0.05]
  k2: [1.75, 1.75, 0.81]
  r1: 1.05
  r2: 1.02
  lambda: [1.1, 1.1, 5.5]  # (m/s^2) per metre of S
  m: [1.5, 1.5, 1.5]
  alpha: 10.0
  beta: 10.0
  rho1: 2000.0             # W_hat learns slowly: the switching term is a relay (see above)
  rho2: [10.0, 10.0, 0.54] # Ki = Xi / rho2: 0.17 (x, y: the optimum within the 45 deg floor and the 3 s settling), 1.5 (z)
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
