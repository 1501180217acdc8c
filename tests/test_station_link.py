"""The learner's station endpoint keeps bounded state however long a run is."""

from __future__ import annotations

import math
import time

from conftest import free_udp_port

from auv_sil import feedback
from auv_sil.config import load_config
from auv_sil.mav import connect, mavlink, mavutil, pack
from learner.station_link import SEEN_KEPT, StationLink


def test_answered_rewards_are_remembered_for_retries_but_only_the_latest_seen_kept(tmp_path):
    port = free_udp_port()
    link = StationLink(load_config(None).trainer, f"udpin:127.0.0.1:{port}", 255, 191, tmp_path / "feedback.jsonl")
    station = connect(f"udpout:127.0.0.1:{port}", 255, 190)
    try:
        def send(stamp_ms: int) -> None:
            station.write(pack(station.mav, mavlink.MAVLink_named_value_float_message(
                stamp_ms, feedback.HUMAN_REWARD.encode(), 0.5)))

        send(1)  # the first reward arrives over UDP and is credited (ack value 7: a transition id)
        deadline = time.monotonic() + 5
        while not link.pending and time.monotonic() < deadline:
            link.poll(0.1)
        link.resolve(link.pending.pop(), 7, [(7, 1.0)])
        for stamp in range(2, SEEN_KEPT + 102):  # then a long run's worth of answered rewards
            link.resolve(feedback_reward(stamp), 8, [(8, 1.0)])
        assert len(link.seen) == SEEN_KEPT
        newest = SEEN_KEPT + 101
        while station.recv_match(blocking=True, timeout=0.2) is not None:
            pass  # the acks of those (most overflowed the socket buffer): not what is tested
        send(newest)  # a retry of a recent one: answered from memory, not queued again
        acks = []
        deadline = time.monotonic() + 5
        while not acks and time.monotonic() < deadline:
            link.poll(0.05)
            msg = station.recv_match(type="NAMED_VALUE_INT", blocking=True, timeout=0.05)
            while msg is not None:
                if msg.time_boot_ms == newest:
                    acks.append(msg.value)
                msg = station.recv_match(type="NAMED_VALUE_INT", blocking=False)
        assert acks == [8] and link.pending == []
    finally:
        link.close()
        station.close()


def feedback_reward(stamp_ms: int):
    from learner.station_link import HumanReward

    return HumanReward(stamp_ms, 0.5, (255, 190))


def test_the_status_frames_are_pymavlinks_byte_for_byte_and_signed_when_signing_is_on():
    """pack_named_floats is the learner's fast path for its per-step status: the same bytes as
    pymavlink's pack of each NAMED_VALUE_FLOAT (sequence numbers, trimmed payloads, CRC), and
    pymavlink's own signed frames when signing is on."""
    import random

    from auv_sil.mav import mavlink, pack, pack_named_floats
    from auv_sil.signing import sign

    rng = random.Random(1)
    for _ in range(500):
        ours, theirs = (mavlink.MAVLink(None, srcSystem=rng.randrange(1, 256), srcComponent=rng.randrange(256))
                        for _ in range(2))
        theirs.srcSystem, theirs.srcComponent = ours.srcSystem, ours.srcComponent
        ours.seq = theirs.seq = rng.randrange(256)
        values = {"".join(rng.choice("ABCDEFGHIJ_") for _ in range(rng.randrange(1, 11))):
                  rng.choice([0.0, -0.0, 1.5, rng.uniform(-1e6, 1e6), math.nan, math.inf, rng.randrange(-5, 5)])
                  for _ in range(rng.randrange(1, 14))}
        stamp = rng.randrange(2**32)
        expected = b"".join(pack(theirs, mavlink.MAVLink_named_value_float_message(stamp, k.encode(), float(v)))
                            for k, v in values.items())
        assert pack_named_floats(ours, stamp, values) == expected and ours.seq == theirs.seq
    key = bytes(range(32))
    signer, reader = mavlink.MAVLink(None, 255, 191), mavlink.MAVLink(None)
    sign(signer, key, link_id=1)
    sign(reader, key, link_id=1, sign_outgoing=False)
    frames = pack_named_floats(signer, 1234, {"D": 2.5, "RUDDER": -0.1})
    parsed = reader.parse_buffer(frames)
    assert [(m.name, round(m.value, 3)) for m in parsed] == [("D", 2.5), ("RUDDER", -0.1)]
    assert all(m._signed for m in parsed)


class Datagram(mavutil.mavudp):
    """A UDP connection (no socket) as read_messages sees one: a parser and one datagram."""
    def __init__(self, data: bytes, parser):  # noqa: D107 (no super: no socket)
        self.data, self.mav = data, parser

    def recv(self, n=None):
        data, self.data = self.data, b""
        return data


def test_a_status_datagram_parses_into_the_messages_pymavlink_gives_and_anything_else_goes_to_pymavlink():
    """read_messages' fast path for datagrams of NAMED_VALUE_FLOAT frames: every attribute as
    pymavlink's parser sets it (fields, header, buffers), and a datagram with a bad CRC, another
    message or a truncated frame is pymavlink's, counted as it counts it."""
    import random

    from auv_sil.mav import _unpack_named_floats, encoder, mavlink, pack, pack_named_floats, read_messages

    def attributes(msg):
        fields = dict(vars(msg))
        return fields, vars(fields.pop("_header"))

    rng = random.Random(2)
    for _ in range(300):
        sender = encoder(rng.randrange(1, 256), rng.randrange(256))
        sender.seq = rng.randrange(256)
        values = {"".join(rng.choice("ABCDEFGHIJ_") for _ in range(rng.randrange(1, 11))):
                  rng.choice([0.0, 1.5, rng.uniform(-1e6, 1e6), math.inf, rng.randrange(-5, 5)])
                  for _ in range(rng.randrange(1, 14))}
        data = pack_named_floats(sender, rng.randrange(2**32), values)
        assert _unpack_named_floats(data) is not None  # the fast path takes it
        ours, bad, more = read_messages(Datagram(data, encoder(255, 190)))
        theirs = encoder(255, 190).parse_buffer(data)
        assert (bad, more) == (0, True) and [attributes(m) for m in ours] == [attributes(m) for m in theirs]
    sender = encoder(1, 191)
    status = pack_named_floats(sender, 1000, {"D": 2.5, "RUDDER": -0.1})
    corrupt = status[:-3] + bytes([status[-3] ^ 1]) + status[-2:]  # the last frame's payload
    heartbeat = pack(sender, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    for data, kinds, bad in ((corrupt, ["NAMED_VALUE_FLOAT"], 1), (status + heartbeat, ["NAMED_VALUE_FLOAT"] * 2 + ["HEARTBEAT"], 0),
                             (status[:-1], ["NAMED_VALUE_FLOAT"], 1)):
        msgs, bad_frames, _ = read_messages(Datagram(data, encoder(255, 190)))
        assert [m.get_type() for m in msgs] == kinds and bad_frames == bad
