"""MAVLink 2 signing as PX4 does it: src/modules/mavlink/mavlink_sign_control.cpp (PX4 main, 2026).

- **The key lives on the SD card** (``signing.key_file``, PX4's ``/mavlink/mavlink-signing-key.bin``):
  32 key bytes then the 64-bit little-endian timestamp (PX4's original 40-byte record, which PX4
  main still reads; it writes a 52-byte record with a magic, a version and a CRC). No file, or an
  all-zero key with a zero timestamp: signing is off, everything is accepted, nothing is signed.
  No ``key_file`` configured: no SD card, SETUP_SIGNING cannot be stored (a STATUSTEXT says so).
- **Signing on**: every link signs what it sends (link id = the instance's index) and accepts
  only frames signed with the key and newer than their stream's last; the streams are shared by
  all links (PX4's ``global_mavlink_signing_streams``), so a frame cannot be replayed on another
  link. Accepted unsigned, on every link: HEARTBEAT and RADIO_STATUS (``unsigned_messages``;
  ADSB_VEHICLE and COLLISION only on a traffic link, which the mock has not).
- **SETUP_SIGNING** (``check_for_signing``): a key installs it (stored, then active); an all-zero
  key and timestamp turns signing off, and while signing is on only a signed request does (an
  unsigned one never gets past the parser: SETUP_SIGNING is not in the unsigned list, so a key
  change is signed with the current key too). PX4 refuses any change while armed.
- **The timestamp** is written back at stop (PX4 stores the key and timestamp when a mavlink
  instance stops). PX4 keeps no stream timestamps: after a reboot a signed frame recorded within a
  minute of the stored timestamp is accepted again as a "new stream" (MAVLink's one-minute rule).
  The router and the daemon persist their streams (`companion.signing.TimestampStore`) and reject it.

Counters (the control endpoint's ``status`` -> ``signing``): accepted, bad signature, replayed,
unsigned rejected, unsigned accepted; SETUP_SIGNING requests by outcome.
"""

from __future__ import annotations

import os
import pathlib
import struct

from companion.signing import KEY_LEN, PX4_UNSIGNED, Signing, message_ids

RECORD_LEN = KEY_LEN + 8


class SignControl:
    def __init__(self, key_file: str, statustext=lambda severity, text: None) -> None:
        self.path = pathlib.Path(key_file) if key_file else None
        self.statustext = statustext
        self.links: list = []
        self.signing: Signing | None = None
        self.requests = {"accepted": 0, "disabled": 0, "rejected_armed": 0, "no_storage": 0, "storage_error": 0}
        self.storage_error = ""
        key, ts = self._read()
        if key is not None and (ts or any(key)):
            self._activate(key, ts)

    # ------------------------------------------------------------------ storage (the SD card)
    def _read(self) -> tuple[bytes | None, int]:
        if self.path is None or not self.path.exists():
            return None, 0
        data = self.path.read_bytes()
        if len(data) not in (RECORD_LEN, RECORD_LEN + 12):  # PX4 main appends magic, version, reserved, CRC32
            self.storage_error = f"{self.path}: {len(data)} bytes, not a key record"
            return None, 0
        return data[:KEY_LEN], struct.unpack("<Q", data[KEY_LEN:RECORD_LEN])[0]

    def _write(self, key: bytes, ts: int) -> bool:
        if self.path is None:
            return False
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "wb") as fh:
                fh.write(key + struct.pack("<Q", ts))
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self.path)
        except OSError as exc:
            self.storage_error = f"{self.path}: {exc}"
            return False
        return True

    # ------------------------------------------------------------------ state
    @property
    def active(self) -> bool:
        return self.signing is not None

    def _activate(self, key: bytes, ts: int) -> None:
        self._deactivate()
        self.signing = Signing(key, None, allow_unsigned=message_ids(PX4_UNSIGNED))
        self.signing.state.timestamp = ts  # PX4 starts from the stored timestamp, not from a clock
        for i, link in enumerate(self.links):
            self.signing.attach(link.mav, link_id=i)
            link.mav.signing.timestamp = ts

    def _deactivate(self) -> None:
        if self.signing is not None:
            self.signing.detach()
        self.signing = None

    def attach_links(self, links: list) -> None:
        """The vehicle's mavlink instances, once open (signing follows the key from then on)."""
        self.links = list(links)
        if self.signing is not None:
            key, ts = self.signing.key, self.signing.state.timestamp
            self._activate(key, ts)

    def setup_signing(self, msg, armed: bool) -> str:
        """SETUP_SIGNING (check_for_signing): returns what happened (also counted)."""
        if armed:
            self.statustext(4, "SETUP_SIGNING rejected: vehicle is armed")
            return self._count("rejected_armed")
        key = bytes(msg.secret_key)
        ts = int(msg.initial_timestamp)
        if self.path is None:
            self.statustext(3, "SETUP_SIGNING: no storage for the signing key (no SD card)")
            return self._count("no_storage")
        blank = ts == 0 and not any(key)
        if not self._write(bytes(KEY_LEN) if blank else key, 0 if blank else ts):
            self.statustext(3, f"failed storing MAVLink signing key: {self.storage_error}")
            return self._count("storage_error")
        if blank:
            self._deactivate()
            self.statustext(6, "MAVLink signing disabled")
            return self._count("disabled")
        self._activate(key, ts)
        self.statustext(6, "MAVLink signing key accepted")
        return self._count("accepted")

    def _count(self, what: str) -> str:
        self.requests[what] += 1
        return what

    def stop(self) -> None:
        """Store the key and timestamp (PX4 does at stop)."""
        if self.signing is not None:
            self._write(self.signing.key, self.signing.timestamp())

    def status(self) -> dict:
        out = {"active": self.active, "requests": dict(self.requests), "storage_error": self.storage_error or None}
        if self.signing is not None:
            out.update(self.signing.snapshot())
            out["timestamp"] = self.signing.timestamp()
        return out
