"""The learner's station endpoint keeps bounded state however long a run is."""

from __future__ import annotations

import math
import time

from conftest import free_udp_port

from auv_sil import feedback
from auv_sil.config import load_config
from auv_sil.mav import connect, mavlink, pack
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

