"""MAVLink v2 signing: keys from files, accept the right key, reject the rest."""

import pytest

from link.encoder import Encoder
from link.errors import LinkError
from link.parser import FrameParser
from link.signing import SignatureVerifier, SigningKey, load_key

KEY = SigningKey(bytes(range(32)), link_id=3)
OTHER_KEY = SigningKey(bytes(range(1, 33)), link_id=3)
T0 = 1_767_225_600 * 10**9


def signed_frames(key: SigningKey, n: int = 5, clock=lambda: T0):
    encoder = Encoder(1, 191, key, clock)
    return [encoder.encode(encoder.mav.statefly_subject_pose_encode(
        i, 1.0, 0.0, 0.5, 0.1, 0.0, i, 20800, 4, 1)) for i in range(n)]


def strict_parser(key=KEY):
    return FrameParser(SignatureVerifier(key), require_signed=True)


def test_accepts_frames_signed_with_the_right_key():
    frames = signed_frames(KEY)
    parser = strict_parser()
    accepted = parser.feed(b"".join(frames))
    assert [f.raw for f in accepted] == frames
    assert all(f.signed and f.link_id == 3 for f in accepted)
    assert parser.stats.signature_rejects == 0


def test_timestamps_are_monotonic_even_with_a_frozen_clock():
    frames = signed_frames(KEY, 4)
    stamps = [int.from_bytes(f[-12:-6], "little") for f in frames]
    assert stamps == sorted(set(stamps))


def test_rejects_unsigned_frames_when_signing_is_required():
    encoder = Encoder(1, 1)
    unsigned = encoder.encode(encoder.mav.heartbeat_encode(1, 2, 3, 4, 5))
    parser = strict_parser()
    assert parser.feed(unsigned) == []
    assert parser.stats.signature_rejects == 1


def test_rejects_frames_signed_with_another_key():
    parser = strict_parser()
    assert parser.feed(b"".join(signed_frames(OTHER_KEY))) == []
    assert parser.stats.signature_rejects == 5


def test_rejects_tampered_frames_even_with_a_fixed_crc():
    from fastcrc.crc16 import mcrf4xx

    from link.dialect import statefly
    frame = bytearray(signed_frames(KEY, 1)[0])
    frame[12] ^= 0x40  # change the payload...
    crc_at = 10 + frame[1]
    extra = bytes([statefly.MAVLink_statefly_subject_pose_message.crc_extra])
    frame[crc_at:crc_at + 2] = mcrf4xx(extra, mcrf4xx(bytes(frame[1:crc_at]))).to_bytes(2, "little")
    parser = strict_parser()  # ...and repair the CRC: only the signature can tell
    assert parser.feed(bytes(frame)) == []
    assert parser.stats.signature_rejects == 1 and parser.stats.crc_errors == 0


def test_rejects_replayed_frames():
    frames = signed_frames(KEY, 3)
    parser = strict_parser()
    assert len(parser.feed(b"".join(frames))) == 3
    assert parser.feed(frames[1]) == []
    assert parser.feed(frames[2]) == []
    assert parser.stats.signature_rejects == 2


def test_rejects_a_new_stream_more_than_a_minute_old():
    parser = strict_parser()
    assert len(parser.feed(b"".join(signed_frames(KEY, 1)))) == 1
    stale = Encoder(1, 1, KEY, lambda: T0 - 61 * 10**9)  # another component, 61 s behind
    old = stale.encode(stale.mav.heartbeat_encode(1, 2, 3, 4, 5))
    assert parser.feed(old) == []


def test_a_forged_frame_does_not_advance_the_stream_timestamp():
    # pymavlink records the timestamp before checking the signature; we must not.
    good = signed_frames(KEY, 1, clock=lambda: T0)[0]
    forged = signed_frames(OTHER_KEY, 1, clock=lambda: T0 + 10**9)[0]
    parser = strict_parser()
    assert parser.feed(forged) == []
    assert len(parser.feed(good)) == 1


def test_key_file_raw_and_hex(tmp_path):
    raw = tmp_path / "key.bin"
    raw.write_bytes(bytes(range(32)))
    hexfile = tmp_path / "key.hex"
    hexfile.write_text(bytes(range(32)).hex()[:40] + "\n" + bytes(range(32)).hex()[40:] + "\n")
    assert load_key(raw).secret == load_key(hexfile).secret == bytes(range(32))


@pytest.mark.parametrize("content, message", [
    (b"\x01" * 31, "31 bytes"),
    (b"zz" * 32, "64 bytes"),
    (b"ab" * 30, "30 bytes of hex"),
])
def test_key_file_of_the_wrong_size_is_a_clear_error(tmp_path, content, message):
    path = tmp_path / "key"
    path.write_bytes(content)
    with pytest.raises(LinkError, match=message):
        load_key(path)


def test_missing_key_file_is_a_clear_error(tmp_path):
    with pytest.raises(LinkError, match="not found"):
        load_key(tmp_path / "absent")


def test_key_never_shows_in_repr():
    assert bytes(range(32)).hex() not in repr(KEY)
    assert repr(bytes(range(32))) not in repr(KEY)
