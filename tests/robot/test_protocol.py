"""Robot protocol v1 on byte fixtures: round trips, CRC, version, sizes, and a fuzz."""

import struct
import zlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot import protocol as rp
from tracking.errors import RehabvrError

MESSAGES = [
    rp.StateMessage(rp.RobotState.MOVING, rp.Fault.NONE, True, True, (0.1, -0.2, 0.3), (1.0, 0.0, 0.0, 0.0),
                    (0.5, 0.0, -0.5), (10.0, 20.0, 30.0, 40.0, 1.0, 2.0, 3.0, 4.0), 99),
    rp.HapticsMessage(4.0, 1.5, 1000.0, (rp.Wall((1.0, 0.0, 0.0), 0.5),), (rp.Shelf(0.75, -0.5, 0.5, -0.25, 0.25),)),
    rp.HeartbeatMessage(12),
    rp.GoSafeMessage(rp.SafeReason.LINK_LOST),
    rp.ResetMessage(),
    rp.HandInputMessage(True, (0.0, 0.5, 1.0), 900.0),
]


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    raw = rp.encode(msg, seq=2**32 + 5, time_us=123456789)
    pkt = rp.decode(raw)
    assert pkt.seq == 5 and pkt.time_us == 123456789 and pkt.version == rp.VERSION
    assert type(pkt.message) is type(msg)
    assert rp.encode(pkt.message, 5, 123456789) == rp.encode(msg, 5, 123456789)


def test_header_layout_is_little_endian_with_crc32():
    raw = rp.encode(rp.HeartbeatMessage(7), seq=0x01020304, time_us=1)
    assert raw[:2] == (0x5652).to_bytes(2, "little")
    assert raw[2] == rp.VERSION and raw[3] == rp.MessageType.HEARTBEAT
    assert raw[4:8] == bytes([4, 3, 2, 1])
    assert struct.unpack("<I", raw[-4:])[0] == zlib.crc32(raw[:-4])


def test_bad_crc_wrong_version_and_sizes():
    raw = bytearray(rp.encode(MESSAGES[0], 1))
    raw[20] ^= 0x40
    with pytest.raises(rp.RobotPacketError, match="CRC"):
        rp.decode(bytes(raw))
    body = bytearray(rp.encode(rp.HeartbeatMessage(1), 1)[:-4])
    body[2] = 2
    with pytest.raises(rp.RobotPacketError, match="version 2"):
        rp.decode(bytes(body) + struct.pack("<I", zlib.crc32(bytes(body))))
    with pytest.raises(rp.RobotPacketError, match="shorter"):
        rp.decode(b"RV")
    with pytest.raises(rp.RobotPacketError, match="larger"):
        rp.decode(bytes(4000))
    body = rp.HEADER.pack(rp.MAGIC, 1, 0x77, 1, 0)
    with pytest.raises(rp.RobotPacketError, match="message type"):
        rp.decode(body + struct.pack("<I", zlib.crc32(body)))
    # a valid CRC over a truncated payload is still rejected by size
    body = rp.encode(MESSAGES[0], 1)[:-8]
    with pytest.raises(rp.RobotPacketError, match="payload"):
        rp.decode(body + struct.pack("<I", zlib.crc32(body)))


def test_non_unit_quaternion_and_nan_rejected():
    bad = rp.StateMessage(quaternion=(2.0, 0.0, 0.0, 0.0))
    with pytest.raises(rp.RobotPacketError, match="quaternion"):
        rp.decode(rp.encode(bad, 1))
    nan = rp.HapticsMessage(mass=float("nan"))
    with pytest.raises(rp.RobotPacketError, match="finite"):
        rp.decode(rp.encode(nan, 1))


def test_sequence_arithmetic_wraps():
    assert rp.seq_newer(1, 0) and not rp.seq_newer(0, 1) and not rp.seq_newer(5, 5)
    assert rp.seq_newer(0, 2**32 - 1) and not rp.seq_newer(2**32 - 1, 0)


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=200))
def test_fuzz_random_bytes(data):
    try:
        rp.decode(data)
    except RehabvrError:
        pass


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(MESSAGES), st.binary(min_size=0, max_size=60), st.integers(0, 200))
def test_fuzz_valid_crc_garbage_payload(msg, garbage, cut):
    """A well-framed datagram (right CRC) with any payload: decoded or a RobotPacketError, nothing else."""
    header = rp.encode(msg, 3)[:rp.HEADER_SIZE]
    body = header + garbage
    try:
        rp.decode(body + struct.pack("<I", zlib.crc32(body)))
    except rp.RobotPacketError:
        pass
