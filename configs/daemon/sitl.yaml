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
  vehicle_address: null              # HOST:PORT of the vehicle (udpin); null = pinned to the first address
                                     # target_sysid/compid speaks from; other addresses: counted, dropped, never sent to
  rx_budget: 64                      # read drain: at most this many frames ...
  rx_budget_ms: 2.0                  # ... or this long per event-loop turn, then the loop's deadlines run
  signing: {key_file: null, timestamp_file: null, link_id: 1, allow_unsigned: [RADIO_STATUS]}
                                     # MAVLink 2 signing, off while key_file is null (docs/daemon.md "Signing")

vo:
  source: udp                        # udp | mavlink | replay
  udp: {host: 127.0.0.1, port: 14660, clock: sender, sender: null, repin_after_s: 2.0}
                                     # clock: monotonic (default: the driver stamps this machine's CLOCK_MONOTONIC)
                                     # | sender (its own clock: mapped, as sitl_mock's camera); sender: HOST:PORT of the
                                     # camera (null = the first sender seen; others counted and dropped); a first-seen
                                     # pin moves after repin_after_s of silence, only on the ground
  mavlink: {url: null, sysid: null, compid: 197, timesync_hz: 10}   # url null = ODOMETRY on the vehicle link;
                                     # sysid null = the vehicle's; TIMESYNC to the VIO at timesync_hz (0 = one-way only)
  yaw_align: auto                    # auto (LOCAL_FRD ODOMETRY) | always | never: VO heading aligned to PX4's
  replay: {path: null}
  mount: {rpy_deg: [0, 0, 0], t_m: [0, 0, 0]}   # camera in the body frame (FLU)
  gate: {max_jump_m: 0.3, max_speed_m_s: 10,   # a jump without reset / any velocity beyond these: rejected
         reset_max_jump_m: 10, reset_min_interval_s: 1.0,   # a reset: at most this far, at most one per interval
         max_future_s: 0.005,        # a capture time further ahead of the arrival: rejected
         jump_dt_max_s: 0.05,        # after a jump rejection the allowance grows with at most this much time
         reacquire_after_s: 1.0}     # on the ground: jumped poses taken once they agree this long

loop:
  rate_hz: 100
  spin_s: 0.0                        # the timerfd wakes within ~0.1 ms (README "Speed"); a yield-spin before each deadline costs CPU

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
  deadline_miss_max_pct: 50         # more than this % of the control deadlines missed ...
  deadline_window_s: 1.0             # ... over this window (CPU starvation) -> deadline_action
  deadline_action: land

preflight:
  override: false                    # true: a failed preflight never blocks engage (an event records it)
  client_override: false             # true: a client may send engage with override_preflight: true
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

upload:                              # every uploaded reference is checked before it is flown (refused, with
  max_speed_m_s: 3.0                 # which limit and by how much): inside failsafe.geofence (required), and
  max_accel_m_s2: 5.0                # its speed, acceleration and steps (a jump, or the jump from where the
  max_step_m: 1.0                    # reference is now) below these

recorder:
  dir: runs/daemon
  rotate_mb: 256
  max_total_mb: 2048                 # this recorder's files in dir (earlier runs too): the oldest deleted beyond it
  flush_interval_s: 0.5                # a SIGKILL loses at most this; each flush ends a zstd chunk (README "Recording")
  queue: 4096
  rejections_per_s: 50               # /vo records of rejected samples written at most this often; the rest counted

socket:
  unix: runs/daemon/control.sock     # mode 0600 (0660 in group); peers checked by SO_PEERCRED: our uid or group
  group: null                        # a group name or gid whose members may use the socket
  tcp_port: null                     # 127.0.0.1 only; has no peer credentials (any local user):
  tcp_allow: false                   # ... so it opens only with tcp_allow: true

live_view:                           # Foxglove WebSocket of what the recorder writes (docs/daemon.md "Live view")
  enabled: false                     # true needs foxglove-sdk: pip install 'neural-fxsmc-companion[live]'
  host: 127.0.0.1                    # this machine only; another address (0.0.0.0) is logged as a warning
  port: 8765                         # 0: any free port (printed at start)
  backlog: 1024                      # messages queued per viewer; a slow one loses its oldest

checkpoint:
  path: runs/daemon/adaptation.json
  interval_s: 1.0

systemd:
  watchdog: true
