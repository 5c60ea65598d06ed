"""PX4's TIMESYNC offset estimator on the vehicle's side (src/lib/timesync/Timesync.{hpp,cpp}).

The vehicle answers a remote's request (tc1 == 0) with ``tc1 = now_ns`` (vehicle clock) and the
remote's ``ts1``; it also sends its own requests (the ONBOARD link streams TIMESYNC at 10 Hz,
src/modules/mavlink/mavlink_main.cpp ``configure_streams_to_default``) and filters the offset
from the answers. ``sync_stamp`` converts a remote time to the vehicle's clock only once the
filter has *converged* (500 samples, i.e. about 50 s at 10 Hz); before that PX4 stamps the
message with its arrival time, exactly as here.

The filter itself is the companion's port of the same PX4 code (companion.daemon.vo_clock.TimesyncFilter,
which maps a VIO sender's clock the same way): one implementation for both ends of the link.
"""

from __future__ import annotations

from companion.daemon.vo_clock import TimesyncFilter


class Timesync(TimesyncFilter):
    """Offset (local - remote, PX4's sign convention) in microseconds; times are integers in us/ns."""

    def sync_stamp(self, remote_us: int, now_us: int) -> int:
        """Remote time -> vehicle time, or the arrival time ``now_us`` until converged."""
        # Timesync.cpp: "Only return synchronised stamp if we have converged to a good value".
        if self.converged:
            return int(remote_us + self.offset_us)
        return now_us
