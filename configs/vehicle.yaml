# Controller for a real PX4 vehicle: output in NORMALIZED thrust 0..1 (what SET_ATTITUDE_TARGET
# takes). The attitude section is used only in simulation (on the vehicle PX4 closes the attitude loop).
#
# Position gains in PHYSICAL UNITS (gain_unit: acceleration): Lambda in (m/s^2) per metre of S,
# 1/rho2 and 1/rho1 in m/s^2 units; the controller converts them to normalized thrust with
# m_hat = hover_hat / g, hover_hat = -eps_hat[z] (started at MPC_THR_HOVER by the daemon, then
# learned) clamped to hover_thrust_range. No mass, no thrust model: the same gains mean the same
# loop on every airframe, and a payload that raises the hover thrust keeps the loop's bandwidth.
#
# Chosen with the margin check (companion margins) and offline flights (tests/sim/test_vehicle_config.py):
# the linearised loop (proportional term + eps_hat integrator, K2 lead; docs/paper.md "Margins")
# must keep phase >= 45 deg and gain >= 6 dB at the daemon's floors (150 ms inner-loop lag + 50 ms
# VO latency + the 100 Hz loop; z: 30 ms motors), which bounds the x/y crossover to ~2.2 rad/s.
# Within that: Lambda 1.4 (m/s^2)/m and K2 1.61 s (the lead: Lambda K2 = 2.25 (m/s^2)/(m/s)), a slow
# x/y integrator (Ki = Xi / rho2 = 0.1 /s^2 per m: a faster one costs phase, 0.7 would leave 35 deg);
# z: Lambda 5.5, K2 0.81, Ki 1.5 (the motors are faster than the attitude loop). Measured
# (`companion margins --config configs/vehicle.yaml [--inner-lag 0.15] [--vo-latency S]`, 2026-12-16):
#   floors (150 ms lag + 50 ms VO, 100 Hz):  x/y PM 45.5 deg, GM 16.2 dB, w_c 2.21 rad/s; z PM 45.9 deg, GM 11.9 dB
#   PX4 P + rate PID (default gains), VO 50 ms: x/y PM 45.4 deg, GM 9.5 dB, w_c 2.30 rad/s; step 0 %, 2.71 s to 10 %
#   same, VO 10 ms / 80 ms:                  x/y PM 50.7 / 41.4 deg, GM 11.4 / 8.3 dB; z PM 56.4 / 38.1 deg
# Offline flights, both airframes, VO 10-80 ms: 0.5 m jumps settle to 5 cm in 2.6-2.8 s without
# overshoot; with a 25 % off-centre payload and gusts no limit cycle, but the slow integrator leaves
# hold errors of several cm for tens of seconds (README "Robust gains", "Known limits").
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
  tilt_max_deg: 20.0       # 3.6 m/s^2 sideways; a 0.4 m step rings less at the limit than with 30
  torque_max_nm: [1.0, 1.0, 1.0]

position:
  gain_unit: acceleration  # Lambda in (m/s^2)/m, 1/rho in m/s^2 units (converted by m_hat = hover_hat / g)
  hover_thrust_range: [0.25, 0.85]   # clamp of hover_hat (normalized): m_hat is never 0 or absurd
  accel_feedforward: true  # deviation from eq (18): + m_hat * a_ref (the reference's acceleration)
  k1: [0.02, 0.02, 0.05]
  k2: [1.61, 1.61, 0.81]
  r1: 1.05
  r2: 1.02
  lambda: [1.4, 1.4, 5.5]  # (m/s^2) per metre of S
  m: [1.5, 1.5, 1.5]
  alpha: 10.0
  beta: 10.0
  rho1: 2000.0             # W_hat learns slowly: the switching term is a relay (see above)
  rho2: [16.0, 16.0, 0.54] # Ki = Xi / rho2: 0.1 (x, y: an integrator costs phase), 1.5 (z: learns the hover fast)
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
