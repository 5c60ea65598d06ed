# Daemon for sitl_mock in vision-only mode on this machine (the tests override ports with --set).
# Every key is shown with its default; meanings in docs/daemon.md.
controller: ../vehicle.yaml          # controller gains: not copied here (normalized thrust required)

link:
  url: udpin:127.0.0.1:14540         # PX4 SITL's offboard-API link (the vehicle sends to 14540)
  sysid: 1
  compid: 191                        # MAV_COMP_ID_ONBOARD_COMPUTER
  target_sysid: 1
  target_compid: 1
  odometry_rate_hz: 40               # ODOMETRY forwarded to EKF2 (30-50 Hz), from boot
  origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}   # SET_GPS_GLOBAL_ORIGIN once fused
  signing: {key_file: null, timestamp_file: null, link_id: 1, allow_unsigned: [RADIO_STATUS]}
                                     # MAVLink 2 signing, off while key_file is null (docs/daemon.md "Signing")

vo:
  source: udp                        # udp | mavlink | replay
  udp: {host: 127.0.0.1, port: 14660, clock: sender}   # clock: monotonic (default: the driver stamps this
                                     # machine's CLOCK_MONOTONIC) | sender (its own clock: mapped, as sitl_mock's camera)
  mavlink: {url: null, sysid: null, compid: 197, timesync_hz: 10}   # url null = ODOMETRY on the vehicle link;
                                     # sysid null = the vehicle's; TIMESYNC to the VIO at timesync_hz (0 = one-way only)
  yaw_align: auto                    # auto (LOCAL_FRD ODOMETRY) | always | never: VO heading aligned to PX4's
  replay: {path: null}
  mount: {rpy_deg: [0, 0, 0], t_m: [0, 0, 0]}   # camera in the body frame (FLU)
  gate: {max_jump_m: 0.3, max_speed_m_s: 10}

loop:
  rate_hz: 100
  spin_s: 0.0                        # yield-spin this long before each deadline (epoll wakes up to 1 ms late); costs CPU

failsafe:
  vo_stale_s: 0.2                    # VO older than this: hold the last estimate ...
  vo_grace_s: 0.5                    # ... for this long, then vo_action
  vo_action: land
  nan_action: land
  geofence: {min_enu_m: [-5, -5, -1], max_enu_m: [5, 5, 4]}
  geofence_action: land
  thrust_max_norm: 0.9
  tilt_max_deg: 35
  heartbeat_timeout_s: 3

preflight:
  override: false
  yaw_tolerance_deg: 5
  min_vo_rate_hz: 30
  min_link_rate_hz: 10
  max_link_loss_pct: 5

margins:                             # floors of the position loop's stability margins (`companion margins`):
  phase_min_deg: 45                  # `companion run` / `preflight` refuse a controller below them
  gain_min_db: 6
  inner_lag_s: 0.15                  # ... checked against a 150 ms first-order x/y inner loop
  vo_latency_s: 0.05                 # ... + 50 ms of VO latency + the loop period (ZOH + one step)
  motor_lag_s: 0.03                  # z channel: the motors

mode: normal                         # normal | shadow

engage:
  stream_s: 1.0                      # setpoints streamed this long before OFFBOARD is requested
  takeoff_alt_m: 1.0

recorder:
  dir: runs/daemon
  rotate_mb: 256
  flush_interval_s: 0.25
  queue: 4096

socket:
  unix: runs/daemon/control.sock
  tcp_port: null

checkpoint:
  path: runs/daemon/adaptation.json
  interval_s: 1.0

systemd:
  watchdog: true
