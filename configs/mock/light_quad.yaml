# A second airframe (issue 9, item 5; FIELD-REPORTS.md's vehicle): not the paper's Sec IV F450
# (2.3 kg, linear thrust, hover 0.40, no motor lag) but a lighter quad with stronger motors per
# kilogram of inertia, a nonlinear thrust curve, motor lag and more drag. Vision-only, as
# configs/mock/vision.yaml. Why each value: docs/sitl_mock.md, "Airframes".
#
#   hover thrust: 0.6 u^2 + 0.4 u = 1.35 * 9.8 / 27  ->  u = 0.630 (PX4's THR_MDL_FAC curve; the
#   mock's PX4 does not linearise it, as a PX4 whose THR_MDL_FAC was left at 0 on such motors)
#   local thrust slope at hover: 27 * (0.4 + 1.2 * 0.630) = 31.2 N per unit, 1.47x the secant
#   13.23 N / 0.630 = 21.0: a loop tuned in normalised thrust is 47 % stiffer than it looks
position_source: vision
attitude_controller: px4
links:
  api: {listen_port: 14580, remote_port: 14540, mode: onboard}
  gcs: {listen_port: 18570, remote_port: 14550, mode: normal}
mag: {declination_deg: 3.0}
camera:
  enabled: true
  port: 14660
  rate_hz: 200
  latency_s: 0.005
  pos_noise_m: 0.002
  att_noise_rad: 0.002
  vel_noise_m_s: 0.01
  dropout_prob: 0.0
  mount_rpy_deg: [0, 0, 0]
  t_body_cam_m: [0, 0, 0]
control_port: 14670
airframe:
  name: light_quad
  mass_kg: 1.35                            # 330 mm frame, 4S, T265 (Sec IV: 2.3)
  inertia_kg_m2: [0.0075, 0.0085, 0.014]   # pitch > roll (a longer body); Sec IV: 0.0168, 0.0168, 0.0231
  max_thrust_n: 27.0                       # four rotors at full throttle; thrust/weight 2.04
  thrust_model_factor: 0.6                 # THR_MDL_FAC: T = T_max (0.4 u + 0.6 u^2)
  motor_tau_s: 0.055                       # first-order rotor thrust lag (ESC + 5" props)
  max_torque_nm: 0.6
  arm_length_m: 0.165
  drag_to_thrust_m: 0.013
  rotor_speed_max_rad_s: 1600.0
  rotor_inertia_kg_m2: 6.0e-6
  drag_xyz_n_s_m: [0.15, 0.15, 0.25]       # 3x / 5x Sec IV's 0.05, on 0.59x the mass
  drag_pqr_nm_s_rad: [0.003, 0.003, 0.004]
params:
  EKF2_GPS_CTRL: 0
  EKF2_EV_CTRL: 15
  EKF2_HGT_REF: 3
  EKF2_EV_DELAY: 0
  MPC_THR_HOVER: 0.5   # PX4's default, not this airframe's 0.63: a user who has not tuned it
