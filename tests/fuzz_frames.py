"""Fuzzing helpers shared by tests/test_fuzz.py and benchmarks/fuzz_endpoints.py.

`FrameFuzzer(seed).datagram()` makes one datagram of a random kind:

  valid      one MAVLink 2 frame of a random common.xml message with random field values
             (pymavlink's message classes; extreme ints, NaN/inf/huge floats, random bytes in
             char fields), often one of the messages the simulator acts on, from random ids
  valid_v1   the same as a MAVLink 1 frame (message ids < 256)
  several    2-6 valid frames in one datagram (v1 and v2 mixed)
  truncated  a valid frame cut short
  bad_crc    a valid frame with its checksum changed
  bit_flip   a valid frame with one byte changed (header, payload or checksum)
  bad_length a valid frame whose length byte lies
  oversized  a valid frame followed by junk, up to 60 kB
  garbage    random bytes (sometimes starting with a MAVLink magic byte)
  empty      a zero-length datagram

`reference_parse(parser_conn, datagram)` parses a datagram exactly as the endpoints do
(`auv_sil.mav.read_messages`), giving the bad-frame count an endpoint must report and the messages
it must act on. `SimFuzz` drives `auv-sil sim` over its UDP endpoints with such datagrams and
checks its counters, its acks and that it still answers.
"""

from __future__ import annotations

import math
import os
import random
import signal
import socket
import struct
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from auv_sil.mav import (MAV_CMD_SIM_RESET, MAV_CMD_SIM_STEP, encoder, mavlink,  # noqa: E402
                         mavutil, read_messages)

REPO = Path(__file__).resolve().parents[1]
KINDS = {"valid": 30, "valid_v1": 10, "several": 8, "truncated": 10, "bad_crc": 10, "bit_flip": 10,
         "bad_length": 6, "oversized": 5, "garbage": 10, "empty": 1}
INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-2**15, 2**15 - 1),
              "uint16_t": (0, 2**16 - 1), "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
              "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1), "uint8_t_mavlink_version": (0, 255)}
SPECIAL_FLOATS = [0.0, -0.0, 1.0, -1.0, 0.5, 2.0, -1.0001, 1.0001, math.nan, math.inf, -math.inf,
                  3.4e38, -3.4e38, 1e-45, 1e6, -1e6, 2**24, 2**24 + 2, 1500.0, 1100.0, 1900.0, 800.0, 2200.0]
# What the simulator acts on, and values that reach its branches.
ACTED_ON = ["COMMAND_LONG", "COMMAND_INT", "RC_CHANNELS_OVERRIDE", "MANUAL_CONTROL", "HEARTBEAT"]
COMMANDS = [mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_SERVO, mavlink.MAV_CMD_DO_SET_ACTUATOR,
            MAV_CMD_SIM_STEP, MAV_CMD_SIM_RESET, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_MESSAGE]
COMMAND_MESSAGES = ("COMMAND_LONG", "COMMAND_INT")
SYNC_COMMAND = mavlink.MAV_CMD_REQUEST_MESSAGE
SYNC_MESSAGE = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
# At most this much kernel memory of fuzz queued at one simulator socket between two syncs. The
# simulator's sockets keep Linux's default receive buffer (net.core.rmem_default, 212992 bytes), and
# a queued datagram costs more than its payload: measured 832 bytes for 40, 1280 for 600, 8448 for
# 4000, 60832 for 60000, so `queued_cost` (2 x payload + 1 kB) bounds it from above.
SYNC_QUEUED = 150_000


def queued_cost(datagram: bytes) -> int:
    """An upper bound of what a datagram queued at a Linux UDP socket counts against its rcvbuf."""
    return 2 * len(datagram) + 1024


def udp_drops(ports: set[int]) -> int:
    """Datagrams the kernel dropped at the UDP sockets bound to these local ports (Linux
    /proc/net/udp, last column): a full receive buffer, not the receiver, lost them."""
    drops = 0
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return 0
    for line in lines:
        fields = line.split()
        if int(fields[1].rsplit(":", 1)[1], 16) in ports:
            drops += int(fields[-1])
    return drops


def _classes() -> dict[str, type]:
    return {cls.msgname: cls for cls in mavlink.mavlink_map.values()}


CLASSES = _classes()
V1_NAMES = sorted(n for n, c in CLASSES.items() if c.id < 256)


class FrameFuzzer:
    """A seeded source of fuzz datagrams (see the module docstring)."""

    def __init__(self, seed: int, known_bugs_avoided: bool = True):
        self.rng = random.Random(seed)
        self.kinds = list(KINDS)
        self.weights = [KINDS[k] for k in self.kinds]
        self.avoid = known_bugs_avoided
        self.counts: Counter[str] = Counter()

    # -------------------------------------------------------------- values
    def _int(self, ftype: str) -> int:
        lo, hi = INT_RANGES[ftype]
        r = self.rng.random()
        if r < 0.3:
            return self.rng.choice([lo, hi, 0, 1, lo + 1, hi - 1])
        if r < 0.5:
            return self.rng.randint(max(lo, -3000), min(hi, 3000))
        return self.rng.randint(lo, hi)

    def _float(self, ftype: str) -> float:
        r = self.rng.random()
        if r < 0.35:
            value = self.rng.choice(SPECIAL_FLOATS)
        elif r < 0.7:
            value = self.rng.uniform(-10, 10)
        else:
            value = struct.unpack("<f", self.rng.getrandbits(32).to_bytes(4, "little"))[0]
        if ftype == "float" and math.isfinite(value) and abs(value) > 3.4e38:
            value = math.copysign(3.4e38, value)
        return value

    def _value(self, ftype: str, length: int) -> Any:
        if ftype == "char":
            n = self.rng.randint(0, length or 1)
            return bytes(self.rng.getrandbits(8) for _ in range(n))
        one = self._float if ftype in ("float", "double") else self._int
        if length:
            return [one(ftype) for _ in range(length)]
        return one(ftype)

    def message(self, name: str | None = None) -> Any:
        """A message object of a random (or the given) type with random fields."""
        if name is None:
            name = self.rng.choice(ACTED_ON) if self.rng.random() < 0.5 else self.rng.choice(sorted(CLASSES))
        cls = CLASSES[name]
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
        values = [self._value(t, lengths[f]) for f, t in zip(cls.fieldnames, cls.fieldtypes)]
        msg = cls(*values)
        if name in COMMAND_MESSAGES:
            self._shape_command(msg)
        if name in ("COMMAND_LONG", "COMMAND_INT", "RC_CHANNELS_OVERRIDE", "MANUAL_CONTROL"):
            setattr(msg, "target" if name == "MANUAL_CONTROL" else "target_system",
                    self.rng.choice([0, 1, 1, 1, self._int("uint8_t")]))
        return msg

    def _shape_command(self, msg: Any) -> None:
        if self.rng.random() < 0.8:
            msg.command = self.rng.choice(COMMANDS)
        if self.rng.random() < 0.5:
            msg.param1 = float(self.rng.choice([-1, 0, 1, 2, 30, 33, 32, 36, 1, 2, 108, 148, 242, 999]))
        if self.avoid and msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL and math.isfinite(msg.param2) \
                and abs(msg.param2) > 2**31 - 1:
            # Known simulator bug (reported): an interval beyond int32 is accepted and a later
            # GET_MESSAGE_INTERVAL crashes the simulator packing MESSAGE_INTERVAL. Tested apart.
            msg.param2 = float(self.rng.randint(-1, 2**31 - 1))

    def frame(self, v1: bool = False) -> bytes:
        name = self.rng.choice(V1_NAMES) if v1 and self.rng.random() < 0.5 else None
        if v1 and name is None:
            name = self.rng.choice([n for n in ACTED_ON if CLASSES[n].id < 256])
        msg = self.message(name)
        mav = encoder(self.rng.choice([255, 255, 255, self._int("uint8_t")]), self._int("uint8_t"))
        mav.seq = self.rng.randint(0, 255)
        return msg.pack(mav, force_mavlink1=v1)

    # -------------------------------------------------------------- datagrams
    def datagram(self) -> tuple[str, bytes]:
        kind = self.rng.choices(self.kinds, self.weights)[0]
        self.counts[kind] += 1
        rng = self.rng
        if kind == "valid":
            return kind, self.frame()
        if kind == "valid_v1":
            return kind, self.frame(v1=True)
        if kind == "several":
            return kind, b"".join(self.frame(v1=rng.random() < 0.3) for _ in range(rng.randint(2, 6)))
        frame = bytearray(self.frame(v1=rng.random() < 0.3))
        if kind == "truncated":
            return kind, bytes(frame[:rng.randint(1, len(frame) - 1)])
        if kind == "bad_crc":
            frame[-1 - rng.randint(0, 1)] ^= rng.randint(1, 255)
            return kind, bytes(frame)
        if kind == "bit_flip":
            frame[rng.randrange(len(frame))] ^= 1 << rng.randint(0, 7)
            return kind, bytes(frame)
        if kind == "bad_length":
            frame[1] = (frame[1] + rng.randint(1, 255)) % 256
            return kind, bytes(frame)
        if kind == "oversized":
            junk = rng.randbytes(rng.choice([300, 1000, 4000, 60000]))
            return kind, bytes(frame) + junk
        if kind == "garbage":
            data = rng.randbytes(rng.randint(1, 600))
            if rng.random() < 0.5:
                data = bytes([rng.choice([0xFD, 0xFE])]) + data
            return kind, data
        return kind, b""


class ReferenceConn(mavutil.mavudp):
    """A stand-in UDP connection that hands read_messages one given datagram (no socket).

    It parses with the dialect of mavutil's connections (pymavlink's default, `all`), as the
    endpoints do; `auv_sil.mav.encoder` packs with common.xml, which knows fewer message ids."""

    def __init__(self, system_id: int = 1, component_id: int = 1):  # noqa: D107 (no super: no socket)
        self.mav = mavutil.mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.pending: list[bytes] = []

    def recv(self, n: int | None = None) -> bytes:
        return self.pending.pop(0) if self.pending else b""

    def close(self) -> None:
        pass


def reference_parse(conn: ReferenceConn, datagram: bytes) -> tuple[list, int]:
    """(messages, bad frames) of one datagram, as an endpoint's read_messages sees it."""
    if not datagram:
        return [], 0
    conn.pending = [datagram]
    msgs, bad, _ = read_messages(conn)
    return msgs, bad


def expected_acks(msgs: list, system_id: int = 1) -> Counter:
    """COMMAND_ACKs the simulator owes for these messages: one per command addressed to it."""
    out: Counter[int] = Counter()
    for m in msgs:
        if m.get_type() in COMMAND_MESSAGES and m.target_system in (0, system_id):
            out[m.command] += 1
    return out


@dataclass
class Observed:
    acks: Counter = field(default_factory=Counter)
    statustext: list = field(default_factory=list)
    sys_status: Any = None
    datagrams: int = 0


class SimFuzz:
    """`auv-sil sim --lockstep` serving two UDP endpoints; fuzz datagrams into both."""

    def __init__(self, cwd: Path, sim_args: tuple[str, ...] = ()):
        self.socks = []
        for _ in range(2):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            s.setblocking(False)
            self.socks.append(s)
        outs = [a for s in self.socks for a in ("--out", f"udpout:127.0.0.1:{s.getsockname()[1]}")]
        # The simulator's stdout/stderr go to files, not pipes: nothing reads a pipe while the fuzz
        # runs, and once the simulator's log (a counter report every 0.2 s, a line per refused
        # SIM_RESET...) fills a pipe's 64 KiB the simulator blocks in write(2) and stops answering
        # (what ended the one-simulator 1e5 run after ~35 s of simulator life, whatever was sent).
        self.out_path, self.err_path = Path(cwd) / "sim.stdout", Path(cwd) / "sim.stderr"
        with open(self.out_path, "w") as out, open(self.err_path, "w") as err:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "auv_sil", "sim", "--config", str(REPO / "configs" / "line.yaml"),
                 "--lockstep", *outs, "--tlog", "", "--set", "sim.status_report_s=0.2", *sim_args],
                cwd=cwd, stdout=out, stderr=err, stdin=subprocess.DEVNULL, text=True)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.observed = Observed()
        self.sim_addr: list[tuple[str, int] | None] = [None, None]
        self.refs = [ReferenceConn(), ReferenceConn()]
        self.expected_acks: Counter[int] = Counter()
        self.expected_bad = 0
        self.clean = encoder(255, 190)
        deadline = time.monotonic() + 30
        while None in self.sim_addr:
            self.drain()
            if time.monotonic() > deadline or self.proc.poll() is not None:
                raise RuntimeError(f"simulator did not come up: {self.err_path.read_text()[-2000:]}")
            time.sleep(0.01)

    def drain(self) -> None:
        for i, s in enumerate(self.socks):
            while True:
                try:
                    data, addr = s.recvfrom(65535)
                except BlockingIOError:
                    break
                self.sim_addr[i] = addr
                if i != 0:  # the simulator sends everything on every link: read link 0's copy
                    continue
                self.observed.datagrams += 1
                for msg in self.parser.parse_buffer(data) or []:
                    kind = msg.get_type()
                    if kind == "COMMAND_ACK":
                        self.observed.acks[msg.command] += 1
                    elif kind == "STATUSTEXT":
                        self.observed.statustext.append(msg.text)
                    elif kind == "SYS_STATUS":
                        self.observed.sys_status = msg

    def send(self, endpoint: int, datagram: bytes) -> None:
        msgs, bad = reference_parse(self.refs[endpoint], datagram)
        self.expected_bad += bad
        self.expected_acks += expected_acks(msgs)
        self.socks[endpoint].sendto(datagram, self.sim_addr[endpoint])

    def sync(self, timeout_s: float = 20.0) -> bool:
        """Ask each endpoint for AUTOPILOT_VERSION and wait until every owed ack came back."""
        for endpoint in (0, 1):
            msg = mavlink.MAVLink_command_long_message(1, 1, SYNC_COMMAND, 0, SYNC_MESSAGE, 0, 0, 0, 0, 0, 0)
            self.send(endpoint, msg.pack(self.clean))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.drain()
            if self.observed.acks[SYNC_COMMAND] >= self.expected_acks[SYNC_COMMAND]:
                return True
            if self.proc.poll() is not None:
                return False
            time.sleep(0.002)
        return False

    def run(self, fuzzer: FrameFuzzer, count: int, sync_every: int = 250) -> dict:
        started = time.monotonic()
        answered = True
        sent = 0
        queued = [0, 0]
        for i in range(count):
            _, datagram = fuzzer.datagram()
            endpoint = i % 2
            # Sync every `sync_every` datagrams, and before a simulator socket's receive buffer
            # could overflow while the simulator is not scheduled (a few 60 kB datagrams fill one):
            # a datagram the kernel drops is neither counted nor answered, and the accounting here
            # would be off (`kernel_drops` in the report says whether that happened anyway).
            if queued[endpoint] + queued_cost(datagram) > SYNC_QUEUED:
                queued = [0, 0]
                answered = self.sync()
                if not answered:
                    break
            self.send(endpoint, datagram)
            sent += 1
            queued[endpoint] += queued_cost(datagram)
            self.drain()
            if (i + 1) % sync_every == 0:
                queued = [0, 0]
                answered = self.sync()
                if not answered:
                    break
        if answered:
            answered = self.sync()
        time.sleep(0.5)  # let a counter report (sim.status_report_s) go out
        status = None
        if answered:
            before = self.observed.sys_status
            msg = mavlink.MAVLink_command_long_message(1, 1, SYNC_COMMAND, 0, mavlink.MAVLINK_MSG_ID_SYS_STATUS,
                                                       0, 0, 0, 0, 0, 0)
            self.send(0, msg.pack(self.clean))
            deadline = time.monotonic() + 10
            while self.observed.sys_status is before and time.monotonic() < deadline:
                self.drain()
                time.sleep(0.005)
            status = self.observed.sys_status
        fuzz_s = time.monotonic() - started
        stalled_in = None if answered else self.kernel_wait()
        sim_ports = {addr[1] for addr in self.sim_addr if addr}
        kernel_drops = {"simulator": udp_drops(sim_ports),
                        "harness": udp_drops({s.getsockname()[1] for s in self.socks})}
        code, summary, stderr = self.stop()
        counters = (summary or {}).get("counters", {})
        return {
            "datagrams": count, "datagrams_sent": sent, "kinds": dict(fuzzer.counts),
            "fuzz_wall_s": round(fuzz_s, 2),
            "still_answering": answered, "stalled_in": stalled_in, "exit_code": code, "traceback": "Traceback" in stderr,
            "stderr_tail": stderr[-1500:] if code != 0 or "Traceback" in stderr else "",
            "kernel_drops": kernel_drops,
            "expected_bad_frames": self.expected_bad,
            "counted_bad_frames": counters.get("bad_datagram", 0) + counters.get("parser_error", 0) if summary else None,
            "sys_status_errors_count1": status.errors_count1 if status is not None else None,
            "sys_status_errors_count2": status.errors_count2 if status is not None else None,
            "expected_acks": sum(self.expected_acks.values()), "acks": sum(self.observed.acks.values()),
            "acks_by_command_missing": {c: n - self.observed.acks[c] for c, n in self.expected_acks.items()
                                        if self.observed.acks[c] != n},
            "bad_input_statustexts": sum("bad input" in t for t in self.observed.statustext),
            "sim_counters": counters,
        }

    def kernel_wait(self) -> str | None:
        """Where the simulator sleeps in the kernel (Linux /proc wchan), recorded when it stops
        answering: "anon_pipe_write" is a full output pipe (blocked writing its log),
        "poll_schedule_timeout" is its select() (idle: it got nothing it would answer)."""
        try:
            return Path(f"/proc/{self.proc.pid}/wchan").read_text().strip() or None
        except OSError:
            return None

    def stop(self) -> tuple[int, dict | None, str]:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for s in self.socks:
            s.close()
        out, err = self.out_path.read_text(), self.err_path.read_text()
        import json
        lines = [ln for ln in out.splitlines() if ln.startswith("{")]
        return self.proc.returncode, (json.loads(lines[-1]) if lines else None), err
