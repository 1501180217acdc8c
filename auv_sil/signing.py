"""MAVLink 2 signing from a key file, for every link of the stack.

The key file holds 32 random bytes as 64 hex characters, created by `auv-sil keygen FILE` with
mode 0600; a key readable by group or others is refused. The key is never logged. With signing
on, a receiver accepts only correctly signed frames with a fresh timestamp (pymavlink keeps the
last timestamp per (link id, system, component): a replayed frame is refused), except for the
few harmless message types in `UNSIGNED_OK` (heartbeats and stream requests from a ground station
that has no key, so it can still watch).

Signing and re-sending: a signed frame may be accepted once. A sender that re-sends something must
re-sign it (`resign`: a fresh timestamp, and with it a fresh signature) rather than re-send the old
bytes, which are a replay by definition. The sequence number is not part of signing's freshness:
`resign` keeps it, so a receiver that accounts for frames by sequence number (the lockstep link,
autopilot_bridge/link.py) still recognises a re-sent frame as the one it may have missed. A datagram
duplicated on the way carries the same timestamp as its original and is refused (`replayed`).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
import struct
from pathlib import Path

from auv_sil.config import ConfigError
from auv_sil.mav import mavlink

UNSIGNED_OK = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_REQUEST_DATA_STREAM})


def create_key(path: str | Path) -> Path:
    """Write a new key file readable only by its owner; refuses to overwrite."""
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(32) + "\n")
    return path


def load_key(path: str | Path, config_key: str) -> bytes:
    """The 32-byte secret of a key file; problems are ConfigErrors naming the config key."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
        text = path.read_text().strip()
    except FileNotFoundError:
        raise ConfigError(str(path), config_key, "signing key file not found (create one with auv-sil keygen)") from None
    except OSError as err:
        raise ConfigError(str(path), config_key, f"cannot read signing key file: {err.strerror}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(str(path), config_key, "signing key file is readable by others (chmod 600 it)")
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise ConfigError(str(path), config_key, "signing key file must hold 64 hex characters (32 bytes)")
    return key


def _allow_unsigned(mav: mavlink.MAVLink, msg_id: int) -> bool:
    return msg_id in UNSIGNED_OK


def _check_signature(mav: mavlink.MAVLink, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """pymavlink's check with the order fixed: verify the signature, then the timestamp.

    pymavlink 2.4.x stores a stream's timestamp before it verifies the signature, so anyone could
    send a wrongly signed frame with a future timestamp and lock the real sender out of its own
    stream (its frames then look like replays). Here only a verified frame moves the timestamp."""
    signing_state = mav.signing
    digest = hashlib.sha256(signing_state.secret_key + bytes(msgbuf[:-6])).digest()[:6]
    if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
        return False
    link_id = msgbuf[-13]
    timestamp = int.from_bytes(bytes(msgbuf[-12:-6]), "little")
    stream = (link_id, src_system, src_component)
    last = signing_state.stream_timestamps.get(stream)
    if last is not None and timestamp <= last:
        signing_state.replay_count += 1  # set by sign(), which installs this check
        return False  # a replay, or an old frame
    if last is None and timestamp + 6_000_000 < signing_state.timestamp:
        signing_state.replay_count += 1  # set by sign(), which installs this check
        return False  # a new stream more than a minute in the past
    signing_state.stream_timestamps[stream] = timestamp
    signing_state.timestamp = max(signing_state.timestamp, timestamp)
    return True


def sign(mav: mavlink.MAVLink, key: bytes, link_id: int, sign_outgoing: bool = True) -> None:
    """Turn on signing for one pymavlink MAVLink object (a connection's `.mav` or an encoder)."""
    import time
    import types

    mav.check_signature = types.MethodType(_check_signature, mav)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = sign_outgoing
    mav.signing.link_id = link_id
    mav.signing.allow_unsigned_callback = _allow_unsigned
    mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)  # 10 us units since 2015
    mav.signing.replay_count = 0


def resign(mav: mavlink.MAVLink, frame: bytes) -> bytes:
    """A signed MAVLink 2 frame packed earlier by `mav`, signed again with a fresh timestamp (the
    next of `mav`'s stream) and `mav`'s link id; header, sequence number, payload and CRC are kept.

    For a sender that re-sends a frame: the receiver refuses the old bytes as a replay (their
    timestamp is not newer than what it has accepted since), but takes the re-signed frame. An
    unsigned frame, or any frame when `mav` does not sign, is returned as it is."""
    s = mav.signing
    if not s.sign_outgoing or s.secret_key is None or len(frame) < mavlink.HEADER_LEN_V2 + 2 + 13:
        return frame
    if frame[0] != mavlink.PROTOCOL_MARKER_V2 or not frame[2] & mavlink.MAVLINK_IFLAG_SIGNED:
        return frame
    body = bytes(frame[:-13]) + struct.pack("<BQ", s.link_id, s.timestamp)[:7]
    s.timestamp += 1
    return body + hashlib.sha256(s.secret_key + body).digest()[:6]


def resign_all(mav: mavlink.MAVLink, frames: list[bytes]) -> list[bytes]:
    """`resign` each frame, in order (their timestamps increase in the same order)."""
    return [resign(mav, frame) for frame in frames]


def refusals(mav: mavlink.MAVLink) -> dict[str, int]:
    """What this parser's signing check did: frames refused (unsigned, wrong key or replayed),
    of them those with a bad or stale signature, of those the replayed ones (correctly signed but
    not newer than the stream's last accepted frame: a duplicate, a byte-identical re-send or a
    datagram overtaken on the way), and unsigned frames let through (UNSIGNED_OK; a replayed
    HEARTBEAT is also let through, and counted there)."""
    s = mav.signing
    return {"signing_refused": s.reject_count, "bad_signature": s.badsig_count,
            "replayed": getattr(s, "replay_count", 0), "unsigned_allowed": s.unsigned_count}
