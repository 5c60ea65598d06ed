# Daemon on the vehicle: Jetson on PX4's TELEM2 (/dev/ttyTHS1 at 921600), T265-like camera on UDP.
controller: ../vehicle.yaml

link:
  url: /dev/ttyTHS1:921600
  odometry_rate_hz: 30               # 30 Hz ODOMETRY is ~3 kB/s of a 92 kB/s link
  origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
  # MAVLink 2 signing (docs/daemon.md "Signing on a real vehicle"): uncomment once PX4 has the key
  # signing: {key_file: /etc/companion/mavlink.key, timestamp_file: /var/lib/companion/mavlink.daemon-ts}

vo:
  source: udp
  udp: {host: 127.0.0.1, port: 14660, clock: monotonic}   # `companion camera realsense` maps the T265's clock
  mount: {rpy_deg: [0, 0, 0], t_m: [0.08, 0, -0.03]}

loop:
  rate_hz: 100
  spin_s: 0.0                         # the timerfd wakes within ~0.1 ms (README "Speed"); a yield-spin before each deadline costs CPU

failsafe:
  geofence: {min_enu_m: [-3, -3, -0.5], max_enu_m: [3, 3, 2.5]}

recorder:
  dir: /var/log/companion

socket:
  unix: /run/companion/control.sock

live_view: {enabled: false}          # Foxglove live view (extra [live]); on the vehicle e.g. over an SSH tunnel (docs/daemon.md)

checkpoint:
  path: /var/lib/companion/adaptation.json
