"""Seeded control-socket requests: random JSON, wrong types, huge numbers, deep nesting, lines
that are not JSON (``random.Random(seed)``; the same lines in the same order each run).

Never ``engage``: a request that is valid by chance must not start a flight (the commands'
own checks are tests/daemon/test_control_socket*); every other command appears, with its
arguments of random types.
"""

from __future__ import annotations

import json
import random

COMMANDS = ("status", "upload", "hold", "abort", "land", "shadow", "preflight", "", "ENGAGE ", "nope", "status\x00")
_NUMBERS = (0, -0.0, 1, -1, 1e308, -1e308, 10**400, -(10**40), 2**63, 3.5, float("nan"), float("inf"), float("-inf"))


def _scalar(rng: random.Random):
    k = rng.randrange(5)
    if k == 0:
        return rng.choice(_NUMBERS)
    if k == 1:
        return "".join(chr(rng.choice((rng.randrange(32, 127), rng.randrange(0x80, 0x10FFFF)))) for _ in range(rng.randrange(12)))
    if k == 2:
        return rng.choice((True, False, None))
    if k == 3:
        return rng.uniform(-1e9, 1e9)
    return rng.randint(-(2**70), 2**70)


def random_json(rng: random.Random, depth: int = 0):
    if depth > 4 or rng.random() < 0.4:
        return _scalar(rng)
    if rng.random() < 0.5:
        return [random_json(rng, depth + 1) for _ in range(rng.randrange(5))]
    return {str(_scalar(rng)): random_json(rng, depth + 1) for _ in range(rng.randrange(5))}


def _trajectory(rng: random.Random):
    kind = rng.choice(("setpoint", "circle", "helix", "jumps", "sequence", "clelia", "warp", 7, None))
    spec = {"type": kind}
    for key in rng.sample(("p_enu_m", "center_enu_m", "radius_m", "period_s", "yaw_enu_rad", "points_enu_m",
                           "hold_s", "segments", "takeoff_s", "c", "climb_m"), rng.randrange(5)):
        spec[key] = rng.choice((random_json(rng), [rng.choice(_NUMBERS) for _ in range(3)], rng.choice(_NUMBERS)))
    return spec if rng.random() < 0.9 else random_json(rng)


def _dump(obj) -> bytes:
    return json.dumps(obj).encode()  # NaN / Infinity as Python writes them (not strict JSON)


def request_line(rng: random.Random) -> bytes:
    """One line (without its newline) a client might send."""
    k = rng.randrange(10)
    if k <= 3:  # a command with arguments of random types
        req = {"cmd": rng.choice(COMMANDS)}
        if req["cmd"] == "upload" or rng.random() < 0.2:
            req["trajectory"] = _trajectory(rng)
        for key in rng.sample(("on", "id", "takeoff", "override_preflight", "x"), rng.randrange(3)):
            req[key] = random_json(rng)
        return _dump(req)
    if k == 4:  # the cmd itself of a wrong type
        return _dump({"cmd": random_json(rng), "id": random_json(rng)})
    if k == 5:  # any JSON value, object or not
        return _dump(random_json(rng))
    if k == 6:  # not JSON: random bytes (no newline), invalid UTF-8 included
        return bytes(rng.choice([b for b in range(256) if b != 10]) for _ in range(rng.randrange(1, 200)))
    if k == 7:  # truncated JSON
        text = _dump({"cmd": "status", "id": random_json(rng)})
        return text[:rng.randrange(1, len(text))]
    if k == 8:  # a huge number or a long string
        return rng.choice((b'{"cmd": "status", "id": 1' + b"0" * 5000 + b"}", b'{"cmd": "' + b"x" * 20000 + b'"}',
                           b'{"cmd": "status", "id": 1e999999}'))
    return b"[" * rng.choice((10, 1000, 60000))  # deep nesting (json's recursion limit)


def lines(seed: int, n: int) -> list[bytes]:
    rng = random.Random(seed)
    return [request_line(rng) for _ in range(n)]
