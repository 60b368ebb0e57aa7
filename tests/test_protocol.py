"""The framing codec: exact encodings, and the two properties the issue asks for (hypothesis):
any split of a byte stream decodes the same, and any single corrupted byte is detected."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.devices.protocol import (
    MAX_LINE,
    Decoder,
    Frame,
    Garbled,
    decode_all,
    encode_frame,
    next_seq,
    parse_line,
)
from rig.errors import FormatError

TOKEN = st.text(
    alphabet=st.characters(min_codepoint=0x21, max_codepoint=0x7E, blacklist_characters="*"),
    min_size=1,
    max_size=8,
)
WORD = st.from_regex(r"[A-Z][A-Z0-9?_]{0,6}", fullmatch=True)
FRAME = st.builds(
    Frame,
    st.one_of(st.none(), st.integers(1, 9999)),
    WORD,
    st.lists(TOKEN, max_size=5).map(tuple),
)


def test_exact_encoding():
    assert encode_frame(12, "MOVE", "45.000") == b"12 MOVE 45.000*FEA3\n"
    assert encode_frame(None, "NAK") == b"! NAK*4559\n"
    assert parse_line(b"12 MOVE 45.000*FEA3") == Frame(12, "MOVE", ("45.000",))
    assert parse_line(b"12 MOVE 45.000*FEA3\r") == Frame(12, "MOVE", ("45.000",))


@pytest.mark.parametrize(
    ("line", "reason"),
    [
        (b"12 MOVE 45.000*fea3", "malformed checksum"),  # lower case is not canonical
        (b"12 MOVE 45.000*FEA4", "checksum mismatch"),
        (b"12 MOVE 45.000", "no checksum"),
        (b"12  MOVE 45.000*" + b"%04X" % 0, "checksum mismatch"),
        (b"012 MOVE*0000", "checksum mismatch"),
    ],
)
def test_bad_lines_are_garbled(line, reason):
    out = parse_line(line)
    assert isinstance(out, Garbled) and out.reason == reason


def test_non_canonical_tokens_are_garbled_even_with_a_right_crc():
    from rig.devices.protocol import crc16

    for body in (b"12  MOVE 45", b"012 MOVE 45", b"12 move 45", b"0 MOVE"):
        line = body + b"*" + b"%04X" % crc16(body)
        assert isinstance(parse_line(line), Garbled), body


def test_encode_refuses_what_the_syntax_cannot_carry():
    with pytest.raises(FormatError, match=r"outside 1\.\.9999"):
        encode_frame(0, "PING")
    with pytest.raises(FormatError, match="space"):
        encode_frame(1, "SET", "a b")
    with pytest.raises(FormatError, match="exceeds"):
        encode_frame(1, "SET", *(["x" * 9] * 30))


def test_sequence_numbers_wrap_to_one():
    assert next_seq(1) == 2 and next_seq(9999) == 1


def test_overlong_input_is_one_garbled_item_then_resync():
    dec = Decoder()
    out = dec.feed(b"x" * (3 * MAX_LINE)) + dec.feed(b"tail\n" + encode_frame(3, "PING"))
    assert [type(o) for o in out] == [Garbled, Frame]
    assert out[1] == Frame(3, "PING")


@settings(max_examples=150, deadline=None)
@given(frames=st.lists(FRAME, min_size=1, max_size=6), data=st.data())
def test_any_split_of_the_stream_decodes_the_same(frames, data):
    stream = b"".join(f.encode() for f in frames)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    dec = Decoder()
    out = []
    prev = 0
    for c in [*cuts, len(stream)]:
        out += dec.feed(stream[prev:c])
        prev = c
    assert out == frames
    assert dec.pending == b""


@settings(max_examples=300, deadline=None)
@given(frames=st.lists(FRAME, min_size=1, max_size=4), data=st.data())
def test_any_single_corrupted_byte_is_detected(frames, data):
    stream = b"".join(f.encode() for f in frames)
    i = data.draw(st.integers(0, len(stream) - 1))
    mask = data.draw(st.integers(1, 255))
    bad = bytearray(stream)
    bad[i] ^= mask
    out = decode_all(bytes(bad))
    valid = [o for o in out if isinstance(o, Frame)]
    # the damaged line never decodes to a frame: it is reported garbled
    assert any(isinstance(o, Garbled) for o in out)
    assert len(valid) < len(frames)
    # and no frame that was not sent appears
    for f in valid:
        assert f in frames


@settings(max_examples=100, deadline=None)
@given(frame=FRAME)
def test_round_trip(frame):
    assert decode_all(frame.encode()) == [frame]


def test_every_example_line_in_the_protocol_document_is_valid():
    import re
    from pathlib import Path

    doc = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"
    lines = re.findall(r"^[<>] (\S.*?\*[0-9A-F]{4})(?:\s|$)", doc.read_text(), re.M)
    assert len(lines) > 30
    for text in lines:
        assert isinstance(parse_line(text.encode()), Frame), text
