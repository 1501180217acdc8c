"""Fuzzing: random and mutated datagrams into every UDP endpoint, and property tests of the two
parsers everything else trusts (the config loader and `auv_sil.mav.read_messages`).

The endpoints must not crash or hang, must count every bad frame they parse (the simulator:
counters / SYS_STATUS errors_count1) and must answer every command addressed to them (COMMAND_ACK).
The datagram generator is tests/fuzz_frames.py; benchmarks/fuzz_endpoints.py runs the same fuzz
at 1e5 datagrams.
"""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from auv_sil.config import ConfigError, load_config
from auv_sil.mav import MAV_CMD_SIM_RESET, encoder, mavlink
from auv_sil.sections import SECTIONS
from conftest import CONFIGS, free_udp_port
from fuzz_frames import CLASSES, FrameFuzzer, ReferenceConn, SimFuzz, reference_parse

FUZZ_COUNT = 5000


# --------------------------------------------------------------------------- the simulator
def test_simulator_survives_fuzz_counts_every_bad_frame_and_acks_every_command(tmp_path):
    report = SimFuzz(tmp_path).run(FrameFuzzer(seed=20261212), FUZZ_COUNT)
    assert report["still_answering"], report
    assert report["exit_code"] == 0 and not report["traceback"], report["stderr_tail"]
    assert min(report["kinds"].values()) > 0 and len(report["kinds"]) == 10  # every kind was sent
    assert report["expected_bad_frames"] > FUZZ_COUNT // 3
    assert report["counted_bad_frames"] == report["expected_bad_frames"]
    assert report["sys_status_errors_count1"] == report["expected_bad_frames"]
    assert report["acks"] == report["expected_acks"] and not report["acks_by_command_missing"]
    assert report["sys_status_errors_count2"] > 0  # refused inputs (foreign senders, bad values)
    assert report["bad_input_statustexts"] > 0


def _command(mav, command: int, *params: float) -> bytes:
    p = (list(params) + [0.0] * 7)[:7]
    return mavlink.MAVLink_command_long_message(1, 1, command, 0, *p).pack(mav)


def test_a_huge_message_interval_does_not_crash_the_simulator(tmp_path):
    fuzz = SimFuzz(tmp_path)
    mav = encoder(77, 1)  # not even the controller: SET/GET_MESSAGE_INTERVAL are open to anyone
    fuzz.send(0, _command(mav, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 1e12))
    fuzz.send(0, _command(mav, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE))
    answered = fuzz.sync(timeout_s=10)
    code, _, stderr = fuzz.stop()
    assert answered and code == 0, stderr[-1500:]


def test_manual_control_for_another_system_is_refused(tmp_path):
    fuzz = SimFuzz(tmp_path)
    mav = encoder(255, 190)
    msg = mavlink.MAVLink_manual_control_message(42, 0, 0, 0, 1000, 0)  # target 42, full starboard
    fuzz.send(0, msg.pack(mav))
    assert fuzz.sync(timeout_s=10)
    _, summary, _ = fuzz.stop()
    assert summary["counters"].get("wrong_target", 0) == 1


def test_more_than_65535_bad_frames_do_not_crash_the_simulator(tmp_path):
    fuzz = SimFuzz(tmp_path)
    junk = b"\xfe" + bytes(8)  # a zero-length MAVLink 1 HEARTBEAT with a wrong CRC, 13332 per datagram
    for i in range(6):
        fuzz.send(i % 2, junk * 6666)
    assert fuzz.expected_bad > 65535
    assert fuzz.sync(timeout_s=20)
    time.sleep(0.5)  # a counter report (sim.status_report_s 0.2) puts the count into SYS_STATUS
    fuzz.send(0, _command(encoder(255, 190), mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_SYS_STATUS))
    answered = fuzz.sync(timeout_s=10)
    code, _, stderr = fuzz.stop()
    assert answered and code == 0, stderr[-1500:]


def test_simulator_keeps_answering_after_logging_more_than_a_pipe_buffer(tmp_path):
    """The one-simulator 1e5 fuzz run stopped answering after ~35 s of simulator life whatever was
    sent: SimFuzz gave the simulator stderr=PIPE and read it only at the end, so once the log (a
    counter report every 0.2 s) filled the pipe's 64 KiB the simulator blocked in write(2).
    Each refused SIM_RESET logs a line: 2000 of them are ~200 kB of log in a few seconds."""
    fuzz = SimFuzz(tmp_path)
    mav = encoder(255, 190)
    count, answered = 2000, True
    for i in range(count):
        fuzz.send(i % 2, _command(mav, MAV_CMD_SIM_RESET, 1e7, 0.0, 0.0, 0.0, i + 1))  # north out of range
        fuzz.drain()
        if (i + 1) % 100 == 0 and not (answered := fuzz.sync(timeout_s=5)):
            break
    blocked_in = None if answered else fuzz.kernel_wait()
    code, summary, stderr = fuzz.stop()
    assert answered, f"the simulator stopped answering after {i + 1} SIM_RESETs, asleep in {blocked_in}"
    assert fuzz.observed.acks[MAV_CMD_SIM_RESET] == count
    assert summary["counters"]["out_of_range"] == count
    assert len(stderr) > 2 * 65536  # the log really outgrew a pipe buffer
    assert code == 0 and "Traceback" not in stderr


# --------------------------------------------------------------------------- the learner's station endpoint
def station_link(tmp_path: Path):
    from learner.station_link import StationLink

    cfg = load_config(str(CONFIGS / "line.yaml"), []).trainer
    port = free_udp_port()
    return StationLink(cfg, f"udpin:127.0.0.1:{port}", 255, 191, tmp_path / "feedback.jsonl"), port


def fuzz_station(tmp_path: Path, count: int, seed: int):
    """Fuzz datagrams into a StationLink (the learner's udpin endpoint, trainer.learner_endpoint)."""
    from auv_sil import feedback

    station, port = station_link(tmp_path)
    fuzzer = FrameFuzzer(seed)
    ref = ReferenceConn(255, 191)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    expected = {"bad": 0, "rewards_from_others": 0, "rewards": 0}
    good_station = encoder(255, 190)
    acks = 0
    try:
        for i in range(count):
            if i % 10 == 0:  # a real reward now and then, from the station's ids
                value = (0.8, -0.8, 0.5, -0.5, 0.3, math.nan)[i // 10 % 6]
                datagram = mavlink.MAVLink_named_value_float_message(
                    i, feedback.HUMAN_REWARD.encode(), value).pack(good_station)
            elif i % 10 == 5:  # a reward from someone else
                datagram = mavlink.MAVLink_named_value_float_message(
                    i, feedback.HUMAN_REWARD.encode(), 0.8).pack(encoder(fuzzer.rng.randint(1, 254), 1))
            else:
                _, datagram = fuzzer.datagram()
            msgs, bad = reference_parse(ref, datagram)
            expected["bad"] += bad
            for m in msgs:
                if m.get_type() == "NAMED_VALUE_FLOAT" and feedback.name_of(m) == feedback.HUMAN_REWARD:
                    if (m.get_srcSystem(), m.get_srcComponent()) != (255, 190):
                        expected["rewards_from_others"] += 1
                    else:
                        expected["rewards"] += 1
            sock.sendto(datagram, ("127.0.0.1", port))
            station.poll(0.0)
            while True:
                try:
                    sock.recvfrom(65535)
                    acks += 1
                except BlockingIOError:
                    break
            if i % 200 == 0:
                time.sleep(0.01)
        deadline = time.monotonic() + 2
        while time.monotonic() < deadline:
            station.poll(0.05)
        return station, expected
    finally:
        sock.close()
        station.close()


def test_station_endpoint_survives_fuzz_and_refuses_rewards_from_others(tmp_path):
    station, expected = fuzz_station(tmp_path, FUZZ_COUNT, seed=7)
    assert expected["bad"] > FUZZ_COUNT // 4
    # every HUMAN_REWARD from a foreign sender is refused (and acked as refused)
    assert station.refused >= expected["rewards_from_others"] > 0
    # the station's own rewards: the valid ones wait for the learner, the rest are refused
    assert 0 < len(station.pending) <= expected["rewards"]
    assert all(r.sender == (255, 190) and r.value in (0.8, -0.8, 0.5, -0.5) for r in station.pending)
    log = [json.loads(line) for line in (tmp_path / "feedback.jsonl").read_text().splitlines()]
    assert log and all(r["result"] < 0 for r in log)  # only refusals are resolved without the learner


def test_station_endpoint_counts_bad_frames(tmp_path):
    station, expected = fuzz_station(tmp_path, 500, seed=8)
    assert getattr(station, "bad_frames", None) == expected["bad"]


def fuzz_ground_station(count: int, seed: int):
    """Fuzz datagrams into a ground station's endpoint (`auv-sil station`'s link to the
    learner, whose port is the one its first heartbeat went out from); (station, bad frames sent)."""
    from ground_station.station import Station

    station = Station(f"udpout:127.0.0.1:{free_udp_port()}")  # nobody listens there: only the fuzz talks
    station.poll(0.0)  # its first heartbeat binds the socket
    port = station.conn.port.getsockname()[1]
    fuzzer, ref, bad = FrameFuzzer(seed), ReferenceConn(255, 190), 0
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            for i in range(count):
                datagram = fuzzer.datagram()[1]
                bad += reference_parse(ref, datagram)[1]
                sock.sendto(datagram, ("127.0.0.1", port))
                if i % 4 == 3:
                    station.poll(0.0)
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline:
                station.poll(0.05)
        return station, bad
    finally:
        station.close()


def test_ground_station_endpoint_survives_fuzz_and_counts_every_bad_frame():
    station, bad = fuzz_ground_station(FUZZ_COUNT, seed=12)
    assert bad > FUZZ_COUNT // 4
    assert station.summary()["bad_frames"] == bad


def test_learner_process_survives_fuzz_on_its_station_endpoint(tmp_path):
    """`auv-sil learn` with a station endpoint that receives garbage the whole run."""
    sim_port, station_port = free_udp_port(), free_udp_port()
    with open(tmp_path / "sim.log", "w") as sim_log:  # a file: an unread pipe blocks the simulator once full
        sim = subprocess.Popen([sys.executable, "-m", "auv_sil", "sim", "--config", str(CONFIGS / "line.yaml"),
                                "--lockstep", "--out", f"udpout:127.0.0.1:{sim_port}", "--tlog", ""],
                               cwd=tmp_path, stdout=sim_log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    stop = threading.Event()
    sent = [0]

    def blast() -> None:
        fuzzer = FrameFuzzer(seed=9)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while not stop.is_set() and sent[0] < 20000:
                s.sendto(fuzzer.datagram()[1], ("127.0.0.1", station_port))
                sent[0] += 1
                time.sleep(0.0005)

    thread = threading.Thread(target=blast, daemon=True)
    thread.start()
    try:
        done = subprocess.run(
            [sys.executable, "-m", "auv_sil", "learn", "--config", str(CONFIGS / "line.yaml"), "--agent", "dqnh",
             "--episodes", "1", "--master", f"udpin:127.0.0.1:{sim_port}", "--station",
             f"udpin:127.0.0.1:{station_port}", "--run-dir", str(tmp_path / "run"),
             "--set", "trainer.kind=simulated", "--set", "trainer.connect_timeout_s=1",
             "--set", "trainer.sync_timeout_s=0.005", "--set", "path.length_m=15"],
            cwd=tmp_path, capture_output=True, text=True, timeout=240)
    finally:
        stop.set()
        thread.join()
        sim.send_signal(2)
        sim.wait(timeout=20)
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr[-3000:]
    assert sent[0] > 500
    assert json.loads(done.stdout.strip().splitlines()[-1])["episodes_done"] == 1


def test_learner_process_survives_fuzz_on_its_vehicle_endpoint_and_counts_every_bad_frame(tmp_path):
    """`auv-sil learn` whose vehicle endpoint (--master udpin) receives garbage from a third
    address beside the real simulator's telemetry the whole run: it trains its episode, and its
    link's bad-frame counter equals the bad frames in what was sent (a reference parse)."""
    learner_port = free_udp_port()
    with open(tmp_path / "sim.log", "w") as sim_log:
        sim = subprocess.Popen([sys.executable, "-m", "auv_sil", "sim", "--config", str(CONFIGS / "line.yaml"),
                                "--lockstep", "--out", f"udpout:127.0.0.1:{learner_port}", "--tlog", ""],
                               cwd=tmp_path, stdout=sim_log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    stop = threading.Event()
    sent, episodes_at_blast_end, kernel_drops, drops_before = [0], [None], [None], [0]
    bad_per_datagram: list[int] = []  # bad frames in each datagram sent, by a reference parse

    def rows(path: Path) -> int:
        return max(len(path.read_text().splitlines()) - 1, 0) if path.exists() else 0

    def blast() -> None:
        fuzzer, ref = FrameFuzzer(seed=11), ReferenceConn()
        drops_before[0] = udp_socket(learner_port).drops
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while not stop.is_set() and sent[0] < 1000:
                # flow control: send only while the learner's receive queue has room, so the kernel
                # never drops a datagram however long the learner is descheduled (a loaded machine)
                if udp_socket(learner_port).queued_bytes > QUEUE_HIGH_WATER_BYTES:
                    time.sleep(0.001)
                    continue
                datagram = fuzzer.datagram()[1]
                bad_per_datagram.append(reference_parse(ref, datagram)[1])
                s.sendto(datagram, ("127.0.0.1", learner_port))
                sent[0] += 1
        episodes_at_blast_end[0] = rows(tmp_path / "run" / "metrics.csv")
        kernel_drops[0] = udp_socket(learner_port).drops - drops_before[0]

    thread = threading.Thread(target=blast, daemon=True)
    try:
        learner = subprocess.Popen(
            [sys.executable, "-m", "auv_sil", "learn", "--config", str(CONFIGS / "line.yaml"), "--agent", "dqne",
             "--episodes", "10", "--master", f"udpin:127.0.0.1:{learner_port}", "--run-dir", str(tmp_path / "run"),
             "--log-level", "INFO"],
            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60  # start once it trains (its port is bound, the link is up)
        while not (tmp_path / "run" / "learner.tlog").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(0.5)
        thread.start()
        out, err = learner.communicate(timeout=240)
    finally:
        stop.set()
        if thread.is_alive():
            thread.join()
        sim.send_signal(2)
        sim.wait(timeout=20)
    assert learner.returncode == 0 and "Traceback" not in err, err[-3000:]
    assert json.loads(out.strip().splitlines()[-1])["episodes_done"] == 10
    # a whole episode ran after the last datagram: it polled its socket empty many times since
    bad = sum(bad_per_datagram)
    assert sent[0] == 1000 and bad > 1000 and episodes_at_blast_end[0] < 9
    link = json.loads(err.split("link summary: ", 1)[1].splitlines()[0])
    # the flow control above kept every datagram in the kernel's queue: every bad frame sent
    # reached the learner's socket, and each one is counted
    assert kernel_drops[0] == 0
    assert link["bad_data"] == bad


QUEUE_HIGH_WATER_BYTES = 32 * 1024
"""The fuzzer waits while the learner's socket holds more than this (Linux's default receive
buffer is 208 KiB, counted in the kernel's per-datagram allocation, a few KiB each)."""


@dataclass
class UdpSocketState:
    queued_bytes: int  # the receive queue (rx_queue of /proc/net/udp)
    drops: int  # datagrams dropped at it since it was bound: a full receive buffer


def udp_socket(port: int) -> UdpSocketState:
    """The kernel's view of the one IPv4 UDP socket bound to `port` (/proc/net/udp)."""
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        fields = line.split()
        if int(fields[1].split(":")[1], 16) == port:
            return UdpSocketState(queued_bytes=int(fields[4].split(":")[1], 16), drops=int(fields[-1]))
    raise AssertionError(f"no UDP socket is bound to port {port}")


# --------------------------------------------------------------------------- read_messages properties
def parse(*datagrams: bytes) -> list[tuple[list, int]]:
    conn = ReferenceConn()
    return [reference_parse(conn, d) for d in datagrams]


frames = st.builds(lambda seed, v1: FrameFuzzer(seed).frame(v1=v1), st.integers(0, 2**32), st.booleans())


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=3000))
def test_read_messages_never_raises_on_any_bytes(data):
    (msgs, bad), = parse(data)
    assert bad >= 0 and all(m.get_type() != "BAD_DATA" for m in msgs)


@settings(max_examples=200, deadline=None)
@given(frames)
def test_a_valid_frame_parses_to_one_message_and_no_bad_frame(frame):
    (msgs, bad), = parse(frame)
    assert bad == 0 and len(msgs) == 1 and msgs[0].get_type() in CLASSES


@settings(max_examples=200, deadline=None)
@given(frames, st.data())
def test_a_truncated_frame_is_one_bad_frame_and_the_next_datagram_is_unaffected(frame, data):
    cut = data.draw(st.integers(1, len(frame) - 1))
    (msgs, bad), (after, after_bad) = parse(frame[:cut], frame)
    assert msgs == [] and bad >= 1
    assert after_bad == 0 and len(after) == 1


@settings(max_examples=200, deadline=None)
@given(frames, st.integers(1, 255), st.booleans())
def test_a_frame_with_a_bad_checksum_is_counted_not_returned(frame, xor, high_byte):
    bad_frame = bytearray(frame)
    bad_frame[-1 if high_byte else -2] ^= xor
    (msgs, bad), = parse(bytes(bad_frame))
    assert bad >= 1 and not any(m.get_msgbuf() == bytes(bad_frame) for m in msgs)


@settings(max_examples=100, deadline=None)
@given(st.lists(frames, min_size=2, max_size=8))
def test_frames_sharing_a_datagram_all_parse(batch):
    (msgs, bad), = parse(b"".join(batch))
    assert bad == 0 and len(msgs) == len(batch)


@settings(max_examples=100, deadline=None)
@given(frames, st.binary(min_size=1, max_size=2000))
def test_garbage_after_a_frame_is_counted_and_does_not_hide_the_frame(frame, junk):
    (msgs, bad), = parse(frame + junk)
    assert msgs and msgs[0].get_msgbuf() == frame
    assert bad >= 1 or all(m.get_type().startswith("UNKNOWN_") for m in msgs[1:]) or len(msgs) > 1


INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-2**15, 2**15 - 1), "uint16_t": (0, 2**16 - 1),
              "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
              "uint64_t": (0, 2**64 - 1)}


def random_message(cls, rng):
    """An instance of a pymavlink message class with random field values (no NaN: it is not
    equal to itself), strings of any length up to the field's, trailing zeros included."""
    sizes = [cls.array_lengths[wire] for wire in cls.orders]
    values = []
    for kind, size in zip(cls.fieldtypes, sizes):
        if kind == "char":
            values.append("".join(rng.choice("ABCxyz_09 ") for _ in range(rng.randrange(size + 1))).encode())
        elif kind in ("float", "double"):
            values.append(rng.choice([0.0, -1.5, rng.uniform(-1e6, 1e6), math.inf]))
        else:
            low, high = INT_RANGES[kind]
            values.append(rng.choice([0, low, high, rng.randint(low, high)]))
    return cls(*values)


def test_every_array_free_message_packs_and_parses_as_pymavlink_does_it():
    """auv_sil.mav packs unsigned MAVLink 2 frames of array-free messages by hand (pack), and
    read_messages unpacks datagrams of them by hand (_unpack_frames): the bytes must be
    pymavlink's, and what comes out must be what pymavlink's parser gives, every attribute of
    every message (fields, strings, header, buffers, flags), one frame or several a datagram, in
    any order, from any sender."""
    import random

    from auv_sil.mav import _layouts, _unpack_frames, pack

    def attributes(msg):
        fields = dict(vars(msg))
        return type(msg), fields, vars(fields.pop("_header"))

    rng = random.Random(3)
    classes = [layout.cls for layout in _layouts(mavlink).values()]
    assert {"NAMED_VALUE_FLOAT", "SIM_STATE", "ATTITUDE", "SERVO_OUTPUT_RAW", "COMMAND_LONG", "COMMAND_ACK",
            "STATUSTEXT", "HEARTBEAT"} <= {cls.msgname for cls in classes}  # the lockstep loop's, and more
    for round_ in range(20):
        for cls in classes:
            sender = encoder(rng.randrange(1, 256), rng.randrange(256))
            sender.seq = rng.randrange(256)
            batch = [random_message(rng.choice(classes) if round_ % 2 else cls, rng) for _ in range(rng.randrange(1, 5))]
            reference = encoder(sender.srcSystem, sender.srcComponent)
            reference.seq = sender.seq
            datagram = b"".join(pack(sender, m) for m in batch)
            expected = []
            for m in batch:
                expected.append(m.pack(reference))
                reference.seq = (reference.seq + 1) % 256
            assert datagram == b"".join(expected), cls.msgname
            assert _unpack_frames(encoder(255, 190), datagram) is not None, cls.msgname  # the fast path takes it
            (ours, bad), = parse(datagram)
            theirs = ReferenceConn().mav.parse_buffer(datagram)
            assert bad == 0 and [attributes(m) for m in ours] == [attributes(m) for m in theirs], cls.msgname


def test_datagrams_the_fast_path_does_not_take_are_pymavlinks():
    """A signed frame, a MAVLink 1 frame, a message with arrays, a bad CRC or a truncated frame
    anywhere in a datagram: the whole datagram goes to pymavlink, counted as it counts it."""
    from auv_sil.mav import _unpack_frames
    from auv_sil.signing import sign

    sender = encoder(1, 191)
    status = b"".join(mavlink.MAVLink_named_value_float_message(1000, name, 2.5).pack(sender) for name in (b"D", b"RUDDER"))
    corrupt = status[:-3] + bytes([status[-3] ^ 1]) + status[-2:]  # the last frame's payload
    arrays = mavlink.MAVLink_attitude_quaternion_message(1, 1, 0, 0, 0, 0, 0, 0, [0.0] * 4).pack(sender)
    v1 = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(sender, force_mavlink1=True)
    signer = encoder(1, 191)
    sign(signer, bytes(range(32)), link_id=1)
    signed = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(signer)
    for datagram, kinds, bad in ((corrupt, ["NAMED_VALUE_FLOAT"], 1), (status + arrays, ["NAMED_VALUE_FLOAT"] * 2 + ["ATTITUDE_QUATERNION"], 0),
                                 (v1 + status, ["HEARTBEAT"] + ["NAMED_VALUE_FLOAT"] * 2, 0), (status[:-1], ["NAMED_VALUE_FLOAT"], 1),
                                 (status + signed, ["NAMED_VALUE_FLOAT"] * 2 + ["HEARTBEAT"], 0)):
        assert _unpack_frames(encoder(255, 190), datagram) is None
        (msgs, bad_frames), = parse(datagram)
        assert [m.get_type() for m in msgs] == kinds and bad_frames == bad


def test_a_frame_with_a_corrupted_message_id_is_counted():
    frame = bytearray(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(encoder(255, 190)))
    frame[8] = 0x7F  # bytes 7-9 are the message id: 0 -> 0x7F00, which common.xml does not define
    (msgs, bad), = parse(bytes(frame))
    assert bad == 1 and msgs == []


# --------------------------------------------------------------------------- config loader properties
scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**20, 10**20), st.floats(allow_nan=True),
                    st.text(max_size=20))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(st.text(max_size=8), inner, max_size=3)),
                      max_leaves=8)
known_keys = {name: sorted(cls.__dataclass_fields__) for name, cls in SECTIONS.items()}


@st.composite
def section_mappings(draw):
    names = draw(st.lists(st.one_of(st.sampled_from(sorted(SECTIONS)), st.text(max_size=8), st.integers()),
                          max_size=4))
    out = {}
    for name in names:
        if draw(st.integers(0, 9)) == 0:
            out[name] = draw(values)  # not a mapping
            continue
        keys = known_keys.get(name, []) if isinstance(name, str) else []
        key_strategy = st.sampled_from(keys) if keys else st.text(max_size=8)
        out[name] = draw(st.dictionaries(st.one_of(key_strategy, st.text(max_size=8)), values, max_size=4))
    return out


def load_yaml_text(text: str) -> None:
    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as f:
        f.write(text)
    try:
        load_config(f.name, [])
    except ConfigError as err:
        assert f.name in str(err)
    finally:
        Path(f.name).unlink()


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(section_mappings())
def test_config_loader_raises_only_config_error_on_random_mappings(data):
    try:
        text = yaml.safe_dump(data, allow_unicode=True)
    except yaml.YAMLError:
        return
    load_yaml_text(text)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(sorted(SECTIONS)), st.data())
def test_config_loader_raises_only_config_error_on_random_values_of_known_keys(section, data):
    keys = known_keys[section]
    mapping = data.draw(st.dictionaries(st.sampled_from(keys), values, min_size=1, max_size=3))
    load_yaml_text(yaml.safe_dump({section: mapping}))


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=200))
def test_config_loader_raises_only_config_error_on_random_text(text):
    load_yaml_text(text)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(
    st.builds(lambda s, k, v: f"{s}.{k}={v}", st.sampled_from(sorted(SECTIONS)), st.text(max_size=12),
              st.text(max_size=12)),
    st.builds(lambda s, v: f"{s[0]}.{s[1]}={v}",
              st.sampled_from([(n, k) for n, ks in known_keys.items() for k in ks]),
              st.one_of(st.text(max_size=12), st.sampled_from(["nan", "inf", "-1", "0", "[1, 2]", "{a: 1}",
                                                                "1e400", "[]", "null", "'x'", "[[1,2]]"]))),
    st.text(max_size=20)), max_size=4))
def test_config_overrides_raise_only_config_error(overrides):
    try:
        load_config(str(CONFIGS / "line.yaml"), overrides)
    except ConfigError:
        pass
