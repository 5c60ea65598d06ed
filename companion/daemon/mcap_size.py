"""Where an MCAP file's bytes go: ``python -m companion.daemon.mcap_size FILE...`` prints the file's
bytes per ``/loop`` message (the figure of issue 14) and, per channel, the messages and their mean
payload bytes before compression, from the file's own records (read by mcap_read's checked walk)."""

from __future__ import annotations

import argparse
import json
import os
from collections import Counter

from mcap.reader import make_reader


def size_report(path: str) -> dict:
    """``{"file", "bytes", "loops", "bytes_per_loop", "vo_samples", "q_d_written", "channels": {topic:
    [messages, mean payload B]}}`` (``vo_samples``: all, those inside /loop records included, wire
    version 3; ``q_d_written``: /loop records whose q_d is written, not derived from their angles,
    companion.daemon.q_command; None before version 3)."""
    from companion.daemon.recorder import read_mcap
    from companion.daemon.ros1_codec import decoder_from_schema

    contents = read_mcap(path)
    loops, vo = len(contents.messages.get("/loop", [])), len(contents.messages.get("/vo", []))
    n, raw = Counter(), Counter()
    q_d_written, decoders = None, {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            n[channel.topic] += 1
            raw[channel.topic] += len(message.data)
            if channel.topic == "/loop" and schema is not None and b"companion/QuatWxyz[] q_d_ned_frd" in schema.data:
                if schema.id not in decoders:
                    decoders[schema.id] = decoder_from_schema(schema.data.decode(), schema.name)
                q_d_written = (q_d_written or 0) + bool(decoders[schema.id](message.data)["q_d_ned_frd"])
    size = os.path.getsize(path)
    return {"file": str(path), "bytes": size, "loops": loops, "bytes_per_loop": size / loops if loops else None,
            "vo_samples": vo, "q_d_written": q_d_written, "channels": {t: [n[t], raw[t] / n[t]] for t in sorted(n)}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m companion.daemon.mcap_size", description=__doc__.split("\n\n")[0])
    p.add_argument("files", nargs="+")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    for path in args.files:
        r = size_report(path)
        if args.json:
            print(json.dumps(r))
            continue
        per = "n/a" if r["bytes_per_loop"] is None else f"{r['bytes_per_loop']:.1f}"
        print(f"{path}: {r['bytes']} B / {r['loops']} /loop messages = {per} B per loop")
        alone = r["channels"].get("/vo", [0])[0]
        print(f"  VO samples {r['vo_samples']}: {r['vo_samples'] - alone} inside /loop records, {alone} as /vo messages")
        if r["q_d_written"] is not None:
            print(f"  q_d written in {r['q_d_written']} of {r['loops']} /loop records (the rest derived from rpy_d)")
        for topic, (count, mean) in r["channels"].items():
            print(f"  {topic:<36} {count:>7} messages  {mean:7.1f} B each before compression")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
