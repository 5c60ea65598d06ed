"""`companion signing keygen|check|provision`: the MAVLink 2 signing key (companion.signing).

- ``keygen FILE``: a new random key, 64 hex digits, mode 0600 (never overwrites a file).
- ``check FILE``: the key file is usable (mode, length); prints its fingerprint (SHA-256, 8 bytes).
- ``provision --key FILE --mavlink URL``: sends SETUP_SIGNING with the key to the vehicle (PX4
  stores it on its SD card, /mavlink/mavlink-signing-key.bin) and waits until the vehicle's
  HEARTBEAT arrives signed with it. When the vehicle already signs, ``--current-key`` signs the
  request (PX4 rejects an unsigned SETUP_SIGNING then, and any while armed).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import time


def register(subparsers) -> None:
    p = subparsers.add_parser("signing", help="MAVLink 2 signing key: keygen, check, provision a vehicle",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    k = sub.add_parser("keygen", help="write a new random key (mode 0600)")
    k.add_argument("file")
    k.set_defaults(func=keygen)
    c = sub.add_parser("check", help="check a key file and print its fingerprint")
    c.add_argument("file")
    c.set_defaults(func=check)
    v = sub.add_parser("provision", help="send SETUP_SIGNING to the vehicle and wait for its signed HEARTBEAT")
    v.add_argument("--key", required=True, metavar="FILE", help="the key to install")
    v.add_argument("--mavlink", required=True, metavar="URL",
                   help="pymavlink endpoint of the vehicle (udpin:0.0.0.0:14550, /dev/ttyACM0:57600, ...)")
    v.add_argument("--current-key", metavar="FILE", help="the key the vehicle signs with now (to sign the request)")
    v.add_argument("--target", default="1/1", metavar="SYS/COMP", help="the vehicle (default 1/1)")
    v.add_argument("--timeout", type=float, default=10.0, metavar="S", help="give up after this long (default 10 s)")
    v.set_defaults(func=provision)


def fingerprint(key: bytes) -> str:
    return hashlib.sha256(key).hexdigest()[:16]


def keygen(args) -> int:
    from companion.signing import SigningError, write_new_key

    try:
        key = write_new_key(args.file)
    except (SigningError, OSError) as exc:
        print(f"companion signing keygen: {exc}", file=sys.stderr)
        return 2
    print(f"{args.file}: new key, mode 0600, fingerprint {fingerprint(key)}")
    return 0


def check(args) -> int:
    from companion.signing import SigningError, read_key

    try:
        key = read_key(args.file)
    except SigningError as exc:
        print(f"companion signing check: {exc}", file=sys.stderr)
        return 2
    print(f"{args.file}: ok, fingerprint {fingerprint(key)}")
    return 0


def provision(args) -> int:
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    from companion.daemon.link import parse_endpoint
    from companion.signing import Signing, SigningError, message_ids, now_timestamp, read_key

    try:
        key = read_key(args.key)
        current = read_key(args.current_key) if args.current_key else None
        device, baud = parse_endpoint(args.mavlink)
        tsys, tcomp = (int(x) for x in args.target.split("/"))
    except (SigningError, ValueError) as exc:
        print(f"companion signing provision: {exc}", file=sys.stderr)
        return 2
    conn = mavutil.mavlink_connection(device, source_system=255, source_component=190, dialect="common",
                                      **({"baud": baud} if baud else {}))
    try:
        if current is not None:  # sign the request; HEARTBEATs (then signed with the new key) still parse
            Signing(current, link_id=0, allow_unsigned=message_ids(["HEARTBEAT"])).attach(conn.mav)
        checker = Signing(key, link_id=0)
        deadline = time.monotonic() + args.timeout
        sent = 0
        while time.monotonic() < deadline:
            hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if hb is not None and hb.get_srcSystem() == tsys and hb.get_srcComponent() == tcomp:
                buf = hb.get_msgbuf()
                if buf[0] == 0xFD and buf[2] & 1 and checker.state.verify(buf, tsys, tcomp):
                    print(f"provisioned: {tsys}/{tcomp} signs with key {fingerprint(key)}")
                    return 0
                if sent < 3:  # the vehicle is heard (so udpin knows where it is): send the key
                    conn.mav.setup_signing_send(tsys, tcomp, list(key), now_timestamp())
                    sent += 1
        print(f"companion signing provision: no HEARTBEAT from {tsys}/{tcomp} signed with the key within "
              f"{args.timeout:g} s (armed? signing already on: --current-key)", file=sys.stderr)
        return 1
    finally:
        conn.close()
