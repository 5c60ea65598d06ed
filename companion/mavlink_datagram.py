"""One UDP datagram through pymavlink's parser, as MAVLink over UDP is framed: whole frames per datagram.

pymavlink's ``MAVLink.parse_buffer`` keeps the bytes of a frame cut short by the end of its input in
the parser's buffer, to be continued by the next call. Over a stream (serial, TCP) that is right;
over UDP a frame never continues in the next datagram, so the kept bytes swallow the start of the
next datagram and cost its first good frame (found by tests/fuzz/test_fuzz_link_datagram.py). Here
the partial frame is dropped at the datagram's end and reported, so the caller counts it.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as _mavlink


def parse_datagram(mav, data: bytes) -> tuple[list, bool]:
    """The messages of one datagram and whether a frame was cut short at its end (dropped).

    ``mav``: a pymavlink ``MAVLink`` parser (its signing and counters are used as they are);
    raises what ``parse_buffer`` raises (``MAVError``) for the caller to count.
    """
    msgs = mav.parse_buffer(data) or []
    cut = mav.buf_len() > 0
    if cut:
        mav.buf, mav.buf_index, mav.expected_length = bytearray(), 0, _mavlink.HEADER_LEN_V1 + 2
        mav.total_receive_errors += 1
    return msgs, cut
