"""The companion computer's MAVLink link to one vehicle.

Opens any pymavlink connection string, waits for the vehicle's heartbeat, sends our own
heartbeat (MAV_TYPE_ONBOARD_CONTROLLER) at 1 Hz, requests stream rates, sends commands with
acknowledgement and retry, detects link loss and recovery, and drives the simulator's lockstep
(`step`), which is exactly-once under loss, duplication and reordering: each SIM_STEP frame names
the step it asks for and is resent until its COMMAND_ACK names that step.
"""

from __future__ import annotations

import logging
import math
import select
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from auv_sil.mav import MAV_CMD_SIM_RESET, MAV_CMD_SIM_STEP, connect, mavlink, read_messages
from auv_sil.sections.link import LinkConfig
from auv_sil.tlog import TlogWriter

log = logging.getLogger("autopilot_bridge.link")


class LinkError(RuntimeError):
    """The vehicle did not answer (no heartbeat, no ack) or refused."""


@dataclass
class LinkStats:
    received: int = 0
    bad_data: int = 0
    step_resends: int = 0
    command_retries: int = 0
    link_losses: int = 0
    events: list[str] = field(default_factory=list)


class VehicleLink:
    """One MAVLink connection to a vehicle, seen from the companion computer."""

    def __init__(self, cfg: LinkConfig, master: str | None = None, tlog: TlogWriter | None = None):
        self.cfg = cfg
        self.connection = master or cfg.master
        self.conn = connect(self.connection, cfg.system_id, cfg.component_id)
        self.mav = self.conn.mav
        self.tlog = tlog or TlogWriter(None)
        self.target_system = 0
        self.target_component = 0
        self.vehicle_type: int | None = None
        self.last_vehicle_heartbeat: float | None = None
        self.link_up = False
        self.frame = 0  # the last lockstep step the vehicle confirmed
        self.stats = LinkStats()
        self._next_heartbeat = 0.0
        self.listeners: list[Callable[[Any], None]] = []

    # ----------------------------------------------------------------- I/O
    def send(self, msg: Any) -> None:
        frame = msg.pack(self.mav)
        self.conn.write(frame)
        self.tlog.write(frame)

    def heartbeat_if_due(self) -> None:
        now = time.monotonic()
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0
            self.send(mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                mavlink.MAV_STATE_ACTIVE, 3))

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
                batch, bad, more = read_messages(self.conn)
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
                self.last_vehicle_heartbeat = time.monotonic()
                if not self.link_up:
                    self.link_up = True
                    self._event(f"link up: vehicle {self.target_system} type {msg.type}")
        for listener in self.listeners:
            listener(msg)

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
    def command(self, command: int, params: list[float], timeout_s: float = 1.0,
                retries: int = 3, on_message: Callable[[Any], None] | None = None) -> Any:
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
        ack = self.command(command, params)
        if ack.result != mavlink.MAV_RESULT_ACCEPTED:
            raise LinkError(f"{what} refused by the vehicle (MAV_RESULT {ack.result})")
        return ack

    def set_message_interval(self, msg_id: int, rate_hz: float) -> None:
        interval_us = -1 if rate_hz <= 0 else 1e6 / rate_hz
        self.command_ok(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [msg_id, interval_us],
                        f"SET_MESSAGE_INTERVAL({msg_id})")

    def request_streams(self) -> None:
        """Ask for the streams the bridge needs at the configured rates."""
        cfg = self.cfg
        for msg_id, hz in ((mavlink.MAVLINK_MSG_ID_ATTITUDE, cfg.attitude_hz),
                           (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, cfg.position_hz),
                           (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, cfg.position_hz),
                           (mavlink.MAVLINK_MSG_ID_SIM_STATE, cfg.sim_state_hz)):
            self.set_message_interval(msg_id, hz)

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
        """Advance the simulator exactly one step with this rudder; returns its telemetry."""
        target = self.frame + 1
        request = mavlink.MAVLink_command_long_message(
            self.target_system, self.target_component, MAV_CMD_SIM_STEP, 0,
            float(target), float(rudder_normalised), 0, 0, 0, 0, 0)
        self.send(request)
        deadline = time.monotonic() + self.cfg.step_timeout_s
        give_up = time.monotonic() + self.cfg.heartbeat_timeout_s * 10
        received: list[Any] = []
        while True:
            now = time.monotonic()
            if now >= deadline:
                if now > give_up:
                    raise LinkError(f"lockstep: no answer to SIM_STEP {target}")
                self.stats.step_resends += 1
                self.send(request)
                deadline = now + self.cfg.step_timeout_s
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

    def close(self) -> None:
        self.tlog.close()
        try:
            self.conn.close()
        except OSError:
            pass
