"""MAVLink 2 signing: only correctly signed, fresh commands move the vehicle or reach the learner."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time

from auv_sil import feedback, signing
from auv_sil.config import load_config
from auv_sil.mav import MAV_CMD_SIM_RESET, MAV_CMD_SIM_STEP, connect, mavlink, mavutil
from auv_sil.signing import create_key
from conftest import CONFIGS, Proc, client, command, free_udp_port, wait_for


def signed_client(port: int, key: bytes):
    conn = client(port)
    signing.sign(conn.mav, key, link_id=7)
    return conn


def test_forged_unsigned_wrong_key_and_replayed_commands_are_all_refused(tmp_path):
    key_file, other_file = create_key(tmp_path / "vehicle.key"), create_key(tmp_path / "other.key")
    key = signing.load_key(key_file, "sim.signing_key_file")
    port = free_udp_port()
    good = signed_client(port, key)
    sim = Proc(["sim", "--config", str(CONFIGS / "line.yaml"), "--lockstep", "--tlog", "",
                "--out", f"udpout:127.0.0.1:{port}", "--set", f"sim.signing_key_file={key_file}"], cwd=tmp_path)
    try:
        wait_for(good, "HEARTBEAT", 20)
        sim_addr = next(iter(good.clients))
        # a correctly signed reset is taken; keep its bytes to replay them
        reset = mavlink.MAVLink_command_long_message(1, 1, MAV_CMD_SIM_RESET, 0, 5, 5, 0, 1.5, 1, 0, 0)
        frame = reset.pack(good.mav)
        good.port.sendto(frame, sim_addr)
        ack = wait_for(good, "COMMAND_ACK", 5, lambda m: m.command == MAV_CMD_SIM_RESET)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        unsigned = mavutil.mavlink.MAVLink(None, srcSystem=255, srcComponent=191)
        # the wrong-key sender uses the good client's own stream (link 7, 255/191): pymavlink alone
        # would let its frames push the stream's timestamp ahead and lock the good client out
        wrong = mavutil.mavlink.MAVLink(None, srcSystem=255, srcComponent=191)
        signing.sign(wrong, signing.load_key(other_file, "x"), link_id=7)
        arm = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        forger = mavutil.mavudp("127.0.0.1:0", input=False)  # another socket: a different sender
        step = command(good, MAV_CMD_SIM_STEP, -1, math.nan).result_param2
        forged_acks: list = []
        for i in range(10_000):
            kind = i % 3
            data = arm.pack(unsigned) if kind == 0 else arm.pack(wrong) if kind == 1 else frame
            forger.port.sendto(data, sim_addr)
            if i % 50 == 49:  # flow control: the simulator reads its socket in order, so once a
                step += 1    # signed step after a burst is acked, the whole burst has been handled
                good.mav.command_long_send(1, 1, MAV_CMD_SIM_STEP, 0, step, 0.0, 0, 0, 0, 0, 0)
                while True:
                    ack = wait_for(good, "COMMAND_ACK", 10)
                    if ack.command == MAV_CMD_SIM_STEP:
                        break
                    forged_acks.append(ack)  # an answer to a forged command: it was taken
                assert ack.result == mavlink.MAV_RESULT_ACCEPTED and ack.result_param2 == step
        acks = []
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline:
            msg = good.recv_match(type=["COMMAND_ACK", "HEARTBEAT"], blocking=True, timeout=0.2)
            if msg is not None and msg.get_type() == "COMMAND_ACK":
                acks.append(msg)
            if msg is not None and msg.get_type() == "HEARTBEAT":
                assert not msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert acks == [] and forged_acks == []
    finally:
        sim.stop()
        good.close()
    summary = sim.summary()
    assert summary["counters"]["reset"] == 1  # the replays were not taken
    assert summary["counters"]["signing_refused"] == 10_000, summary["counters"]


def test_a_resent_frame_must_be_resigned_the_old_bytes_are_a_replay(tmp_path):
    """What the lockstep resend relies on: the same frame (sequence number, payload) with a fresh
    signature timestamp is taken once; the old bytes, or a duplicate of either, are replays."""
    key = signing.load_key(create_key(tmp_path / "k.key"), "k")
    sender = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    receiver = mavutil.mavlink.MAVLink(None, srcSystem=255, srcComponent=191)
    receiver.robust_parsing = True
    signing.sign(sender, key, link_id=0)
    signing.sign(receiver, key, link_id=1, sign_outgoing=False)

    def attitude(t_ms):
        frame = mavlink.MAVLink_attitude_message(t_ms, 0.1, 0.2, 0.3, 0, 0, 0).pack(sender)
        sender.seq = (sender.seq + 1) % 256
        return frame

    def taken(frame):
        msgs = receiver.parse_buffer(frame) or []
        return [m for m in msgs if m.get_type() == "ATTITUDE"]

    first, second = attitude(100), attitude(200)
    assert taken(first) and taken(second)
    assert not taken(first)  # re-sent byte for byte after a newer frame: a replay
    again = signing.resign(sender, first)
    assert again != first and again[:-13] == first[:-13]  # same header (seq), payload and CRC
    (msg,) = taken(again)
    assert msg.time_boot_ms == 100 and msg.get_seq() == first[4]
    assert not taken(again)  # a duplicated datagram of the re-signed frame: a replay too
    wrong = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signing.sign(wrong, signing.load_key(create_key(tmp_path / "other.key"), "k"), link_id=0)
    assert not taken(signing.resign(wrong, first))  # re-signing needs the key
    counts = signing.refusals(receiver)
    assert counts["replayed"] == 2 and counts["bad_signature"] == 3 and counts["signing_refused"] == 3, counts
    unsigned = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    plain = mavlink.MAVLink_attitude_message(1, 0, 0, 0, 0, 0, 0).pack(unsigned)
    assert signing.resign(unsigned, plain) == plain and signing.resign(sender, plain) == plain
    assert signing.resign_all(unsigned, [first, second]) == [first, second]


def test_a_signing_key_readable_by_others_is_a_config_error(tmp_path):
    key_file = create_key(tmp_path / "k.key")
    os.chmod(key_file, 0o644)
    done = subprocess.run([sys.executable, "-m", "auv_sil", "sim", "--config", str(CONFIGS / "line.yaml"),
                           "--set", f"sim.signing_key_file={key_file}", "--max-steps", "1"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "sim.signing_key_file" in done.stderr and "chmod 600" in done.stderr
    assert "Traceback" not in done.stderr


def test_the_learner_takes_human_reward_only_when_signed_with_its_key(tmp_path):
    from learner.station_link import StationLink

    key_file = create_key(tmp_path / "station.key")
    port = free_udp_port()
    cfg = load_config(None, [f"trainer.signing_key_file={key_file}"]).trainer
    link = StationLink(cfg, f"udpin:127.0.0.1:{port}", 255, 191, tmp_path / "feedback.jsonl")
    signed = connect(f"udpout:127.0.0.1:{port}", 255, 190)
    signing.sign(signed.mav, signing.load_key(key_file, "k"), link_id=3)
    unsigned = connect(f"udpout:127.0.0.1:{port}", 255, 190)
    try:
        for stamp, conn in ((1000, unsigned), (2000, signed), (3000, unsigned)):
            conn.write(mavlink.MAVLink_named_value_float_message(
                stamp, feedback.HUMAN_REWARD.encode(), 0.8).pack(conn.mav))
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline and not link.pending:
            link.poll(0.1)
        time.sleep(0.2)
        link.poll(0.1)
        assert [p.stamp_ms for p in link.pending] == [2000]
        assert signing.refusals(link.mav)["signing_refused"] == 2
    finally:
        link.close()
        signed.close()
        unsigned.close()
