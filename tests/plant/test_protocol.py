"""The I/O-box protocol: layouts round-trip, anything else is refused (to be counted)."""

from __future__ import annotations

import pytest

from server.plant.protocol import (
    COMMAND,
    HELLO,
    STATUS,
    Command,
    Hello,
    ProtocolError,
    Status,
    choose_version,
    decode,
    seq_newer,
)


def test_packets_round_trip_at_their_documented_sizes():
    cmd = Command(7, 123_456_789, (100, -32767, 32767, 0), flags=3)
    st = Status(2**32 - 1, 7, 9_999, (-(2**31), 2**31 - 1, 0, 5), -2048, flags=6)
    hello = Hello(1, 1, 3, 50)
    assert (len(cmd.pack()), len(st.pack()), len(hello.pack())) == (28, 44, 12)
    assert (COMMAND.size, STATUS.size, HELLO.size) == (28, 44, 12)
    assert decode(cmd.pack()) == cmd
    assert decode(st.pack()) == st
    assert decode(hello.pack()) == hello


def test_layout_is_little_endian_as_documented():
    raw = Command(1, 2, (3, 4, 5, 6), flags=1).pack()
    assert raw[:4] == b"TRPC" and raw[4] == 1 and raw[5] == 1
    assert raw[8:12] == (1).to_bytes(4, "little")
    assert raw[12:20] == (2).to_bytes(8, "little")
    assert raw[20:22] == (3).to_bytes(2, "little")


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"hello world",
        b"TRPS" + b"\0" * 10,  # right magic, wrong size
        b"XXXX" + Status(1, 1, 1, (0, 0, 0, 0), 0).pack()[4:],  # foreign magic
        Status(1, 1, 1, (0, 0, 0, 0), 0).pack()[:4] + b"\x09" + b"\0" * 39,  # version 9
    ],
)
def test_malformed_or_foreign_datagrams_raise(data):
    with pytest.raises(ProtocolError):
        decode(data)


def test_sequence_numbers_wrap():
    assert seq_newer(1, 0) and not seq_newer(0, 1) and not seq_newer(5, 5)
    assert seq_newer(0, 0xFFFFFFFF) and seq_newer(3, 0xFFFFFFF0)


def test_version_negotiation_picks_the_highest_common_or_none():
    assert choose_version(1, 5) == 1
    assert choose_version(2, 5) == 0
