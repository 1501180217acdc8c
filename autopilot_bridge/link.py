"""The companion computer's MAVLink link to one vehicle.

Opens any pymavlink connection string, waits for the vehicle's heartbeat, sends our own
heartbeat (MAV_TYPE_ONBOARD_CONTROLLER) at 1 Hz, requests stream rates, sends commands with
acknowledgement and retry, detects link loss and recovery, and drives the simulator's lockstep
(`step`), which is exactly-once under loss, duplication and reordering: each SIM_STEP frame names
the step it asks for and is resent until its COMMAND_ACK names that step.

Exactly-once stepping is not enough for a run to be reproducible over a faulty link: the step's
telemetry must also arrive complete, once, and in the order it was sent, or the estimator sees
another history. When the vehicle numbers its MAVLink frames (detected from the first frames),
`step` holds the vehicle's frames while it waits and accounts for them by sequence number:

- The simulator packs a step's telemetry as a contiguous run of sequence numbers right below the
  step's first COMMAND_ACK; a repeated SIM_STEP for that step re-sends those frames byte for byte
  (same sequence numbers) and a new ack. The run never holds a HEARTBEAT, COMMAND_ACK or
  MESSAGE_INTERVAL, so it starts above the highest such frame below the lowest telemetry received
  and ends below the lowest ack: every number in between must arrive, or the step is repeated.
- After the first gap the link "fences" each step: one datagram [GET_MESSAGE_INTERVAL, SIM_STEP,
  GET_MESSAGE_INTERVAL]. The vehicle handles a datagram's frames in order, so the answers to the
  fences (an ack and a MESSAGE_INTERVAL each) sit right below and right above the step's frames
  and its first ack, which pins both ends even when the first ack or a heartbeat just before the
  step was lost.
- A missing number that may lie outside the run (both fence answers lost) is presumed to be a
  non-telemetry frame once `SETTLE_REPLAYS` repeats came back without it: at a loss rate q the
  chance that it was telemetry after all is q ** (SETTLE_REPLAYS + 1).
- Then the listeners get the held frames in sequence order, each once; duplicates and frames
  older than the step are dropped (`LinkStats.duplicates`, `stale`). Resends use an adaptive
  timeout (smoothed round-trip time, Karn's rule), at most `link.step_timeout_s`.

A vehicle that sends every frame with the same sequence number gets the plain protocol: the step
is done when its ack arrives (a warning says so).

With MAVLink 2 signing (`link.signing_key_file`) each SIM_STEP, and each resend of it, is packed
anew: a new sequence number and a fresh signature timestamp, so the vehicle takes a resend, and
refuses a datagram duplicated or overtaken on the way as a replay (to the link, a lost datagram).
The vehicle's repeat of a step's frames must be re-signed the same way (auv_sil/signing.py
`resign`: same bytes and sequence numbers, fresh timestamps); the old bytes would be refused here
as replays once anything newer from the vehicle has been accepted, and the step's telemetry could
then never be completed. `summary()` (logged on close) counts what the signing check refused.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import select
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from auv_sil.errors import RuntimeFailure
from auv_sil.mav import (CONSOLE_TEXT, MAV_CMD_SIM_RESET, MAV_CMD_SIM_STEP, companion_heartbeat, connect,
                         mavlink, pack, read_messages)
from auv_sil.sections.link import LinkConfig
from auv_sil import signing
from auv_sil.signing import load_key
from auv_sil.tlog import TlogWriter

log = logging.getLogger("autopilot_bridge.link")

SETTLE_REPLAYS = 8  # repeats without a missing frame before it is presumed not to be telemetry
RTO_MIN_S = 0.002  # floor of the adaptive SIM_STEP resend timeout
SEQ_MEMORY = 512  # how many recent vehicle sequence numbers are remembered for de-duplication
NOT_IN_A_STEP = ("HEARTBEAT", "COMMAND_ACK", "MESSAGE_INTERVAL")  # never sent inside a step
FENCE_COMMAND = mavlink.MAV_CMD_GET_MESSAGE_INTERVAL  # answered by an ack + MESSAGE_INTERVAL, no side effect


class LinkError(RuntimeFailure):
    """The vehicle did not answer (no heartbeat, no ack): the link may come back."""


class VehicleRefused(RuntimeFailure):
    """The vehicle answers but will not do what we need (arm, mode, parameters, it does not move):
    trying again as it is will not help; the message says why, in the vehicle's words."""


@dataclass
class LinkStats:
    received: int = 0
    bad_data: int = 0  # malformed frames
    unknown: collections.Counter = field(default_factory=collections.Counter)  # ids our dialect lacks, console text
    step_resends: int = 0
    step_replays: int = 0  # repeats asked for because the step's telemetry had a gap
    presumed_gaps: int = 0  # missing sequence numbers presumed to be non-telemetry frames
    duplicates: int = 0  # vehicle frames seen twice (dropped)
    stale: int = 0  # vehicle frames older than the last completed step (dropped)
    command_retries: int = 0
    link_losses: int = 0
    events: list[str] = field(default_factory=list)


def result_name(result: int) -> str:
    """MAV_RESULT_DENIED etc. for a COMMAND_ACK result."""
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT {result}"


class VehicleLink:
    """One MAVLink connection to a vehicle, seen from the companion computer."""

    def __init__(self, cfg: LinkConfig, master: str | None = None, tlog: TlogWriter | None = None,
                 dialect: str = "common"):
        self.cfg = cfg
        self.connection = master or cfg.master
        self.conn = connect(self.connection, cfg.system_id, cfg.component_id, dialect)
        self.stats = LinkStats()
        # A peer of a larger dialect sends ids we do not know: not errors. To a common.xml peer
        # (our simulator) an unknown id is a corrupted frame, counted as bad.
        self._unknown = self.stats.unknown if dialect != "common" else None
        if cfg.signing_key_file:
            signing.sign(self.conn.mav, load_key(cfg.signing_key_file, "link.signing_key_file"), link_id=1)
        self.mav = self.conn.mav
        self.tlog = tlog or TlogWriter(None)
        self.target_system = 0
        self.target_component = 0
        self.vehicle_type: int | None = None
        self.vehicle_autopilot: int | None = None
        self.vehicle_mode: int | None = None  # HEARTBEAT custom_mode
        self.vehicle_armed: bool | None = None
        self.statustexts: collections.deque[tuple[float, str]] = collections.deque(maxlen=50)
        self.last_vehicle_heartbeat: float | None = None
        self.link_up = False
        self.frame = 0  # the last lockstep step the vehicle confirmed
        self._next_heartbeat = 0.0
        self.listeners: list[Callable[[Any], None]] = []
        # Lockstep bookkeeping of the vehicle's MAVLink sequence numbers (unwrapped to ints).
        self._seq_high: int | None = None  # the highest vehicle sequence number received
        self._seq_seen: set[int] = set()
        self._settled: int | None = None  # frames up to here belong to completed steps
        self._held: dict[int, Any] | None = None  # frames held while a step completes
        self._stepped = False
        self._numbered: bool | None = None  # does the vehicle number its frames? (decided on the fly)
        self._seq_probe: list[int] = []
        self._fenced = False  # frame each SIM_STEP with fences (after the first gap was seen)
        self._srtt: float | None = None
        self._rttvar = 0.0

    # ----------------------------------------------------------------- I/O
    def send(self, msg: Any) -> None:
        frame = pack(self.mav, msg)
        self.conn.write(frame)
        self.tlog.write(frame)

    def heartbeat_if_due(self) -> None:
        now = time.monotonic()
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0
            self.send(companion_heartbeat())

    def poll(self, timeout_s: float = 0.0) -> list[Any]:
        """Every message that arrives within timeout_s (returns early once something came)."""
        self.heartbeat_if_due()
        msgs: list[Any] = []
        fd = self.conn.fd
        if fd is not None:
            try:
                readable, _, _ = select.select([fd], [], [], max(0.0, timeout_s))
            except InterruptedError:
                readable = []
            if not readable:
                self._check_link()
                return msgs
        for _ in range(10000):
            try:
                batch, bad, more = read_messages(self.conn, self._unknown)
            except Exception as err:  # a parser error must not stop the companion
                self.stats.bad_data += 1
                log.debug("parser error: %r", err)
                continue
            self.stats.bad_data += bad
            for msg in batch:
                self._note(msg)
                msgs.append(msg)
            if not more:
                break
        self._check_link()
        return msgs

    def _note(self, msg: Any) -> None:
        self.stats.received += 1
        self.tlog.write(msg.get_msgbuf())
        if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == (self.target_component or 1) \
                and msg.type != mavlink.MAV_TYPE_GCS and msg.get_srcSystem() != self.cfg.system_id:
            if self.target_system in (0, msg.get_srcSystem()):
                self.target_system = msg.get_srcSystem()
                self.target_component = msg.get_srcComponent()
                self.vehicle_type = msg.type
                self.vehicle_autopilot = msg.autopilot
                self.vehicle_mode = msg.custom_mode
                self.vehicle_armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                self.last_vehicle_heartbeat = time.monotonic()
                if not self.link_up:
                    self.link_up = True
                    self._event(f"link up: vehicle {self.target_system} type {msg.type}")
        elif msg.get_type() == "STATUSTEXT" and msg.get_srcSystem() == self.target_system:
            text = msg.text.rstrip("\x00").strip()
            self.statustexts.append((time.monotonic(), text))
            log.info("vehicle says: %s", text)
        if not self._track_vehicle_frame(msg):
            return
        for listener in self.listeners:
            listener(msg)

    def _track_vehicle_frame(self, msg: Any) -> bool:
        """Sequence bookkeeping of the vehicle's frames; False: do not pass this one on (yet).

        Once lockstep stepping started (and the vehicle numbers its frames), duplicates and frames
        of completed steps are dropped, and a step's frames are held until it completes."""
        if (msg.get_srcSystem(), msg.get_srcComponent()) != (self.target_system, self.target_component):
            return True
        raw = msg.get_seq()
        if self._numbered is None:
            self._seq_probe.append(raw)
            if len(set(self._seq_probe)) > 1:
                self._numbered = True
            elif len(self._seq_probe) >= 16:
                self._numbered = False
                log.warning("vehicle %d sends every frame with MAVLink sequence number %d: lockstep "
                            "telemetry cannot be checked for completeness", self.target_system, raw)
        seq = self._unwrap(raw)
        if not (self._stepped and self._numbered):
            return True
        if seq in self._seq_seen:
            self.stats.duplicates += 1
            return False
        if self._settled is not None and seq <= self._settled:
            self.stats.stale += 1
            return False
        self._seq_seen.add(seq)
        if len(self._seq_seen) > 2 * SEQ_MEMORY:
            floor = self._seq_high - SEQ_MEMORY
            self._seq_seen = {s for s in self._seq_seen if s > floor}
        if self._held is not None:
            self._held[seq] = msg
            return False
        return True

    def _unwrap(self, raw: int) -> int:
        """The 8-bit sequence number as an int that keeps counting (nearest to the highest seen)."""
        if self._seq_high is None:
            self._seq_high = raw
            return raw
        seq = self._seq_high + ((raw - self._seq_high + 128) % 256) - 128
        self._seq_high = max(self._seq_high, seq)
        return seq

    def _check_link(self) -> None:
        if self.link_up and self.last_vehicle_heartbeat is not None and \
                time.monotonic() - self.last_vehicle_heartbeat > self.cfg.heartbeat_timeout_s:
            self.link_up = False
            self.stats.link_losses += 1
            self._event(f"link lost: no heartbeat for {self.cfg.heartbeat_timeout_s:g}s")

    def _event(self, text: str) -> None:
        log.warning(text) if "lost" in text else log.info(text)
        self.stats.events.append(text)

    def wait_vehicle(self, timeout_s: float | None = None) -> None:
        """Block until the vehicle's heartbeat arrives (fills target ids)."""
        deadline = time.monotonic() + (timeout_s or self.cfg.connect_timeout_s)
        while not self.link_up:
            if time.monotonic() > deadline:
                raise LinkError(f"no vehicle heartbeat on {self.connection} within "
                                f"{timeout_s or self.cfg.connect_timeout_s:g}s")
            self.poll(0.1)

    # ----------------------------------------------------------------- commands
    def command(self, command: int, params: list[float], timeout_s: float = 0.5,
                retries: int = 9, on_message: Callable[[Any], None] | None = None) -> Any:
        """COMMAND_LONG with retries until its COMMAND_ACK; returns the ack."""
        params = (list(params) + [0.0] * 7)[:7]
        for attempt in range(retries + 1):
            self.send(mavlink.MAVLink_command_long_message(
                self.target_system, self.target_component, command, attempt, *params))
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                for msg in self.poll(deadline - time.monotonic()):
                    if msg.get_type() == "COMMAND_ACK" and msg.command == command:
                        return msg
                    if on_message is not None:
                        on_message(msg)
            self.stats.command_retries += 1
        raise LinkError(f"no COMMAND_ACK for command {command} after {retries + 1} tries")

    def command_ok(self, command: int, params: list[float], what: str) -> Any:
        since = time.monotonic()
        ack = self.command(command, params)
        if ack.result != mavlink.MAV_RESULT_ACCEPTED:
            self.poll(0.2)  # the reason (STATUSTEXT) may follow the ack
            raise VehicleRefused(f"{what} refused by the vehicle ({result_name(ack.result)})"
                                 + self.reason_since(since))
        return ack

    def texts_since(self, since: float) -> list[str]:
        """The vehicle's STATUSTEXT messages since monotonic time `since`, oldest first."""
        return [text for at, text in self.statustexts if at >= since]

    def reason_since(self, since: float) -> str:
        """': <the vehicle's latest words>' since `since`, or '' when it said nothing."""
        texts = self.texts_since(since)
        return f": {texts[-1]}" if texts else ""

    def read_parameters(self, names: tuple[str, ...], timeout_s: float = 3.0) -> dict[str, float]:
        """PARAM_REQUEST_READ each name (re-asked every 0.5 s); the ones the vehicle has, by name.
        A name the vehicle does not know stays unanswered and is left out after timeout_s."""
        wanted = set(names)
        found: dict[str, float] = {}
        deadline = time.monotonic() + timeout_s
        next_ask = 0.0
        while wanted - found.keys() and time.monotonic() < deadline:
            if time.monotonic() >= next_ask:
                for name in sorted(wanted - found.keys()):
                    self.send(mavlink.MAVLink_param_request_read_message(
                        self.target_system, self.target_component, name.encode(), -1))
                next_ask = time.monotonic() + 0.5
            for msg in self.poll(0.1):
                if msg.get_type() == "PARAM_VALUE":
                    name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id
                    if name in wanted:
                        found[name] = float(msg.param_value)
        return found

    def set_message_interval(self, msg_id: int, rate_hz: float, required: bool = True) -> Any:
        """Ask for a stream; a refusal raises when `required`, else is returned (the ack)."""
        params = [msg_id, -1 if rate_hz <= 0 else 1e6 / rate_hz]
        if required:
            return self.command_ok(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, params, f"SET_MESSAGE_INTERVAL({msg_id})")
        return self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, params)

    def request_streams(self, optional: tuple[tuple[int, float], ...] = ()) -> None:
        """Ask for the streams the bridge needs at the configured rates; then for the optional
        ones ((message id, Hz): ground truth, which only a simulator has, and what a real
        vehicle's readiness is read from), which a vehicle may refuse."""
        cfg = self.cfg
        for msg_id, hz in ((mavlink.MAVLINK_MSG_ID_ATTITUDE, cfg.attitude_hz),
                           (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, cfg.position_hz),
                           (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, cfg.position_hz)):
            self.set_message_interval(msg_id, hz)
        for msg_id, hz in ((mavlink.MAVLINK_MSG_ID_SIM_STATE, cfg.sim_state_hz),) + optional:
            ack = self.set_message_interval(msg_id, hz, required=False)
            if ack.result != mavlink.MAV_RESULT_ACCEPTED:
                log.info("the vehicle does not stream message %d (%s)", msg_id, result_name(ack.result))

    def arm(self, armed: bool = True) -> None:
        self.command_ok(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0 if armed else 0.0],
                        "arm" if armed else "disarm")

    # ----------------------------------------------------------------- lockstep
    def sync_frame(self) -> int:
        """Learn the simulator's step number (a SIM_STEP for frame -1 is refused with it)."""
        ack = self.command(MAV_CMD_SIM_STEP, [-1.0, math.nan])
        self.frame = ack.result_param2
        return self.frame

    def reset(self, north: float, east: float, heading_rad: float, speed: float, reset_id: int) -> None:
        """Place the simulated vehicle (simulation only; refused by a real autopilot)."""
        self.command_ok(MAV_CMD_SIM_RESET, [north, east, math.degrees(heading_rad), speed,
                                            float(reset_id), 0.0], "SIM_RESET")

    def step(self, rudder_normalised: float) -> list[Any]:
        """Advance the simulator exactly one step with this rudder; returns its telemetry.

        Returns once the step's COMMAND_ACK has come and, if the vehicle numbers its frames, its
        telemetry is complete (see the module docstring); the listeners then get the step's
        frames in the order the vehicle sent them."""
        target = self.frame + 1
        request = mavlink.MAVLink_command_long_message(
            self.target_system, self.target_component, MAV_CMD_SIM_STEP, 0,
            float(target), float(rudder_normalised), 0, 0, 0, 0, 0)
        self._stepped = True
        if not self._numbered:
            return self._step_unchecked(target, request)
        base = self._seq_high  # every frame of this step has a higher sequence number
        self._settled = base  # what was sent before and is still missing is stale from now on
        self._held = {}
        acks: list[int] = []  # sequence numbers of the accepted acks of this step
        sent_at = time.monotonic()
        give_up = sent_at + self.cfg.heartbeat_timeout_s * 10
        try:
            self._send_step(request, fenced=self._fenced)
            sends = 1
            deadline = sent_at + self._rto()
            settle_after = 0.0
            while True:
                now = time.monotonic()
                new_acks = self._step_acks(target, acks)
                if new_acks and len(acks) == new_acks and sends == 1:  # Karn: no resend, clean sample
                    self._note_rtt(now - sent_at)
                if acks:
                    gaps = self._step_gaps(base, min(acks))
                    if not gaps:
                        break
                    if not self._fenced:
                        self._fenced = True
                        log.info("lockstep: telemetry of step %d incomplete at its ack; fencing steps "
                                 "from now on", target)
                    if new_acks:
                        settle_after = max(settle_after, now + 2 * (self._srtt or RTO_MIN_S))
                    if len(acks) > SETTLE_REPLAYS and now >= settle_after:
                        self.stats.presumed_gaps += len(gaps)
                        log.debug("step %d: presumed not telemetry: seq %s", target, gaps)
                        break
                if now >= deadline or new_acks:  # no ack in time, or an ack with a gap: ask again
                    if now > give_up:
                        raise LinkError(f"lockstep: no complete answer to SIM_STEP {target}")
                    if acks:  # the vehicle stepped: a repeat re-sends the step's frames
                        self.stats.step_replays += 1
                        self._send_step(request, fenced=False)
                    else:
                        self.stats.step_resends += 1
                        self._send_step(request, fenced=self._fenced)
                    sends += 1
                    deadline = now + self._rto()
                wait = deadline if not acks else min(deadline, max(settle_after, now))
                self.poll(max(0.0, wait - now))
        finally:
            held, self._held = self._held, None
            self._settled = self._seq_high
        self.frame = target
        received = []
        for seq in sorted(held):
            msg = held[seq]
            for listener in self.listeners:
                listener(msg)
            if not (msg.get_type() == "COMMAND_ACK" and msg.command == MAV_CMD_SIM_STEP):
                received.append(msg)
        return received

    def _send_step(self, request: Any, fenced: bool) -> None:
        """One datagram: the SIM_STEP, or [fence, SIM_STEP, fence] so that the vehicle's answers to
        the fences sit right below and right above the step's frames in sequence numbers."""
        if not fenced:
            self.send(request)
            return
        fence = mavlink.MAVLink_command_long_message(
            self.target_system, self.target_component, FENCE_COMMAND, 0,
            float(mavlink.MAVLINK_MSG_ID_ATTITUDE), 0, 0, 0, 0, 0, 0)
        frames = [pack(self.mav, msg) for msg in (fence, request, fence)]
        self.conn.write(b"".join(frames))
        for frame in frames:
            self.tlog.write(frame)

    def _step_unchecked(self, target: int, request: Any) -> list[Any]:
        """The step of a vehicle that does not number its frames: done when the ack names it.

        Its frames cannot be de-duplicated, so resends keep the fixed `link.step_timeout_s`
        (a spurious resend would hand the listeners the step's frames twice)."""
        sent_at = time.monotonic()
        self.send(request)
        timeout = self.cfg.step_timeout_s
        deadline = sent_at + timeout
        give_up = sent_at + self.cfg.heartbeat_timeout_s * 10
        received: list[Any] = []
        while True:
            now = time.monotonic()
            if now >= deadline:
                if now > give_up:
                    raise LinkError(f"lockstep: no answer to SIM_STEP {target}")
                self.stats.step_resends += 1
                self.send(request)
                deadline = now + timeout
            for msg in self.poll(deadline - now):
                if msg.get_type() == "COMMAND_ACK" and msg.command == MAV_CMD_SIM_STEP:
                    if msg.result == mavlink.MAV_RESULT_ACCEPTED and msg.result_param2 == target:
                        self.frame = target
                        return received
                    if msg.result == mavlink.MAV_RESULT_DENIED and msg.result_param2 not in (target, target - 1):
                        raise LinkError(f"lockstep: simulator is at step {msg.result_param2}, "
                                        f"we asked for {target} (another controller?)")
                    continue  # a stale ack of an earlier frame
                received.append(msg)

    def _step_acks(self, target: int, acks: list[int]) -> int:
        """Add the sequence numbers of newly held accepted acks of `target`; returns how many."""
        assert self._held is not None
        added = 0
        known = set(acks)
        for seq, msg in self._held.items():
            if seq in known or msg.get_type() != "COMMAND_ACK" or msg.command != MAV_CMD_SIM_STEP:
                continue
            if msg.result == mavlink.MAV_RESULT_ACCEPTED and msg.result_param2 == target:
                acks.append(seq)
                added += 1
            elif msg.result == mavlink.MAV_RESULT_DENIED and msg.result_param2 not in (target, target - 1):
                raise LinkError(f"lockstep: simulator is at step {msg.result_param2}, "
                                f"we asked for {target} (another controller?)")
        return added

    def _step_gaps(self, base: int | None, first_ack: int) -> list[int]:
        """Missing sequence numbers that may be this step's telemetry; [] when it is complete.

        The step's frames are a contiguous run ending right below its first ack, which is at or
        below `first_ack` (the lowest ack received). The run holds no HEARTBEAT, COMMAND_ACK or
        MESSAGE_INTERVAL, so it starts above the highest such frame below the lowest telemetry
        frame received; a fence's ack and MESSAGE_INTERVAL sit right above the first ack, which
        bounds the run from above when that ack was lost. Every sequence number in between must
        have arrived. The window is never narrower than the run, so a gap is never missed."""
        assert self._held is not None
        if base is None:
            return []
        held = self._held
        window = [(seq, msg) for seq, msg in held.items() if base < seq]
        telemetry = [seq for seq, msg in window if seq < first_ack and msg.get_type() not in NOT_IN_A_STEP]
        if not telemetry:  # all lost, or a step without telemetry: only repeats can tell
            return [first_ack - 1]
        lo, hi = min(telemetry), max(telemetry)
        lower = base  # exclusive
        upper = first_ack  # exclusive
        for seq, msg in window:
            kind = msg.get_type()
            if kind not in NOT_IN_A_STEP:
                continue
            fence_ack = kind == "COMMAND_ACK" and msg.command == FENCE_COMMAND
            if seq < lo:
                lower = max(lower, seq + 1 if fence_ack and msg.result == mavlink.MAV_RESULT_ACCEPTED else seq)
            elif seq > hi and fence_ack:
                upper = min(upper, seq - 1)  # a fence's ack follows the step's first ack
            elif seq > hi and kind == "MESSAGE_INTERVAL":
                upper = min(upper, seq - 2)  # ... and its MESSAGE_INTERVAL follows that ack
        return [seq for seq in range(lower + 1, max(lower + 1, upper)) if seq not in held][:256]

    def _note_rtt(self, sample: float) -> None:
        if self._srtt is None:
            self._srtt, self._rttvar = sample, sample / 2
        else:
            self._rttvar = 0.75 * self._rttvar + 0.25 * abs(self._srtt - sample)
            self._srtt = 0.875 * self._srtt + 0.125 * sample

    def _rto(self) -> float:
        """Resend timeout of a SIM_STEP: srtt + 4 rttvar, in [RTO_MIN_S, link.step_timeout_s]."""
        if self._srtt is None:
            return self.cfg.step_timeout_s
        return min(self.cfg.step_timeout_s, max(RTO_MIN_S, self._srtt + 4 * self._rttvar))

    def summary(self) -> dict[str, Any]:
        """The link's counters, with what the signing check refused (when signing is on): the
        vehicle's frames refused, and of them the replays (a datagram duplicated on the way, or
        overtaken by a newer one)."""
        out = {k: v for k, v in vars(self.stats).items() if k not in ("events", "unknown")}
        unknown = {k: v for k, v in self.stats.unknown.items() if k != CONSOLE_TEXT}
        out["unknown_messages"] = sum(unknown.values())
        if unknown:
            out["unknown_ids"] = dict(collections.Counter(unknown).most_common(5))
        out["console_text_chunks"] = self.stats.unknown[CONSOLE_TEXT]
        if self.cfg.signing_key_file:
            out.update(signing.refusals(self.mav))
        return out

    def close(self) -> None:
        log.info("link summary: %s", json.dumps(self.summary(), sort_keys=True))
        self.tlog.close()
        try:
            self.conn.close()
        except OSError:
            pass
