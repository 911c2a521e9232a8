"""LinkCodec's fast decode gives exactly what pymavlink's own decode gives, for every message
type of the dialect, trimmed payloads, text fields and bad frames alike."""
from __future__ import annotations

import random
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink

from octo_core.sim_link_messages import LinkCodec, encode, new_codec

INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-2**15, 2**15 - 1),
              "uint16_t": (0, 2**16 - 1), "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
              "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1)}


def _value(rng: random.Random, ftype: str, n: int, zeros: bool):
    """A random field value (n > 0: an array of n); with `zeros`, mostly zero so that payloads trim."""
    def one():
        if zeros and rng.random() < 0.7:
            return 0.0 if ftype in ("float", "double") else 0
        if ftype == "float":
            return struct.unpack("<f", struct.pack("<f", rng.uniform(-1e4, 1e4)))[0]
        if ftype == "double":
            return rng.uniform(-1e9, 1e9)
        lo, hi = INT_RANGES[ftype]
        return rng.randint(lo, hi)
    if ftype == "char":
        size = max(n, 1)
        text = "".join(rng.choice("abcXYZ_019") for _ in range(rng.randint(0, size)))
        return text.encode()
    return [one() for _ in range(n)] if n else one()


def _random_message(rng: random.Random, msg_class: type, zeros: bool) -> mavlink.MAVLink_message:
    # fieldtypes follow the constructor's order; array_lengths the wire order (`orders` maps one to the other)
    args = [_value(rng, t, msg_class.array_lengths[order], zeros)
            for t, order in zip(msg_class.fieldtypes, msg_class.orders)]
    return msg_class(*args)


def _as_comparable(m: mavlink.MAVLink_message) -> tuple:
    h = m.get_header()
    fields = tuple(getattr(m, name) for name in m.get_fieldnames())
    return (type(m), fields, bytes(m.get_msgbuf()), bytes(m.get_payload()), m.get_crc(), m.get_signed(),
            (h.msgId, h.incompat_flags, h.compat_flags, h.mlen, h.seq, h.srcSystem, h.srcComponent))


@pytest.mark.parametrize("zeros", [False, True], ids=["full", "trimmed"])
def test_every_message_type_decodes_as_pymavlink_decodes_it(zeros: bool) -> None:
    if mavlink.mcrf4xx is None:
        pytest.skip("pymavlink without fastcrc (its dependency): LinkCodec hands every frame to pymavlink's "
                    "decode, so there is no fast path to compare")
    rng = random.Random(7)
    tx = new_codec(3, 42)
    reference = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    fast = LinkCodec(None, srcSystem=1, srcComponent=1)
    n = 0
    for _, msg_class in sorted(mavlink.mavlink_map.items()):
        for _ in range(3):
            frame = bytearray(encode(tx, _random_message(rng, msg_class, zeros)))
            expected = reference.decode(bytearray(frame))
            got = fast.decode(bytearray(frame))
            assert _as_comparable(got) == _as_comparable(expected), msg_class.msgname
            n += 1
    assert n >= 3 * 200  # the whole common dialect, ESC_STATUS included
    assert set(mavlink.mavlink_map) <= set(LinkCodec._plans)  # every type went through the fast path


def test_bad_frames_raise_pymavlink_errors() -> None:
    tx = new_codec(3, 42)
    frame = bytearray(encode(tx, mavlink.MAVLink_heartbeat_message(2, 3, 4, 5, 6, 3)))
    fast = LinkCodec(None, 1, 1)
    bad_crc = bytearray(frame)
    bad_crc[-1] ^= 0xFF
    with pytest.raises(mavlink.MAVError, match="CRC"):
        fast.decode(bad_crc)
    short = bytearray(frame[:-3]) + frame[-2:]
    with pytest.raises(mavlink.MAVError, match="length"):
        fast.decode(short)


def test_stream_parsing_counts_the_same_with_both_codecs() -> None:
    """Garbage, a bad CRC and good frames in one stream: the same messages, the same bad data."""
    tx = new_codec(3, 42)
    good = [encode(tx, mavlink.MAVLink_odometry_message(
        i, 1, 12, 0.1 * i, 0.2, -0.3, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        [float("nan")] + [0.0] * 20, [float("nan")] + [0.0] * 20, 0, 6, 100)) for i in range(3)]
    corrupt = bytearray(good[1])
    corrupt[20] ^= 0x55
    stream = b"\x01\x02garbage" + good[0] + bytes(corrupt) + good[2]
    decoded = []
    for codec in (mavlink.MAVLink(None, 1, 1), new_codec(1, 1)):
        codec.robust_parsing = True
        decoded.append([(m.get_type(), getattr(m, "time_usec", None), getattr(m, "reason", None))
                        for m in codec.parse_buffer(stream) or []])
    assert decoded[0] == decoded[1]
    assert [t for t, _, _ in decoded[1]].count("ODOMETRY") == 2
