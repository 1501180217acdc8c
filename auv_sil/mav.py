"""The MAVLink wire shared by every process: pymavlink in MAVLink 2, and our protocol constants.

Import pymavlink through this module: MAVLINK20 must be set before mavutil is first imported,
or pymavlink speaks MAVLink 1 (no signing, no extension fields).

Simulation-only commands use the standard user command ids of common.xml (no custom dialect):

* ``MAV_CMD_SIM_STEP`` = MAV_CMD_USER_1 (31010), the lockstep control frame.
  param1: frame number n (the step to advance to; exact up to 2**24), param2: rudder command,
  normalised -1..1 (positive = starboard), or NaN to keep the setpoint from RC override /
  DO_SET_SERVO / MANUAL_CONTROL / DO_SET_ACTUATOR. The simulator advances one control period only
  when n is one past its last step; when n equals its last step it re-sends that step's telemetry
  (a retry after loss). Either way it answers with telemetry and then COMMAND_ACK with
  result_param2 = its step number, so duplicates and reordering never step twice or skip.
* ``MAV_CMD_SIM_RESET`` = MAV_CMD_USER_2 (31011), the episode reset.
  param1/param2: north/east (m, local NED), param3: heading (deg), param4: speed (m/s),
  param5: reset id (a repeated id is acknowledged but not applied again), param6: 1 = force
  (allowed while armed in real time), param7: noise seed (> 0: restart the sensor-noise and
  current streams from (sim seed, noise seed), so an episode's noise depends only on its own
  seed; 0: keep the streams). Refused with MAV_RESULT_DENIED when armed in real time.
"""

from __future__ import annotations

import collections
import errno
import importlib
import os
import socket
import struct
import sys
from typing import NamedTuple

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "common")  # standard messages only (no custom dialect)

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from pymavlink.generator.mavcrc import mcrf4xx as _mcrf4xx, x25crc  # noqa: E402  (fastcrc's C CRC, a pymavlink dependency)

from auv_sil.connection import BadConnection, connection_problem  # noqa: E402

MAV_CMD_SIM_STEP = mavlink.MAV_CMD_USER_1
MAV_CMD_SIM_RESET = mavlink.MAV_CMD_USER_2

PWM_IGNORE = 65535  # RC_CHANNELS_OVERRIDE: leave this channel alone
PWM_RELEASE = 0  # RC_CHANNELS_OVERRIDE: hand the channel back to the RC receiver
MANUAL_CONTROL_INVALID = 0x7FFF  # MANUAL_CONTROL: axis not used

__all__ = ["mavutil", "mavlink", "MAV_CMD_SIM_STEP", "MAV_CMD_SIM_RESET", "PWM_IGNORE",
           "PWM_RELEASE", "MANUAL_CONTROL_INVALID", "encoder", "connect", "pack", "pack_named_floats",
           "read_messages"]


# ---- the fast path: MAVLink 2 frames of array-free messages packed and unpacked by hand ----------
# pymavlink spends ~8 us of Python on each frame it packs or parses, and a lockstep step is ~20
# frames over the three processes (the learner's status alone is 13). For unsigned MAVLink 2
# frames of messages without arrays (every message of the lockstep loop) we write and read the
# same bytes and build the same message objects directly; anything else is pymavlink's.
# tests/test_fuzz.py compares both ways on every such message of common.xml.

_V2_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, msgid (24 bit)


def _crc16(data: bytes) -> int:
    """MAVLink's CRC-16/MCRF4XX (fastcrc's C code, a pymavlink dependency, where installed)."""
    return _mcrf4xx(data, 0xFFFF) if _mcrf4xx is not None else x25crc(data).crc


class _Layout(NamedTuple):
    """What packing and unpacking one message id needs, from its pymavlink class."""
    cls: type
    msgid: int
    unpacker: struct.Struct
    crc_extra: bytes
    order: tuple[int, ...]  # wire position of each field, in the class's field order
    fieldnames: tuple[str, ...]
    wire_attributes: tuple[str, ...]  # the attribute each wire position packs (a string's raw bytes)
    strings: tuple[str, ...]  # char[N] fields: pymavlink keeps the bytes as _<name>_raw, the text as <name>
    template: dict  # what the constructor sets beside the fields (type, field list, flags)


_LAYOUTS: dict[str, dict[int, _Layout]] = {}  # per dialect module: message id -> layout


def _layout(cls) -> _Layout | None:
    """The layout of an array-free message (char[N] is a string, not an array), None otherwise."""
    if any(length != 1 for length in cls.lengths):
        return None
    sizes = [cls.array_lengths[wire] for wire in cls.orders]  # fieldtypes are in field order, array_lengths on the wire's
    strings = tuple(name for name, kind in zip(cls.fieldnames, cls.fieldtypes) if kind == "char")
    if any(n == 0 for kind, n in zip(cls.fieldtypes, sizes) if kind == "char"):
        return None  # a single char field: none in the lockstep loop, left to pymavlink
    by_wire = sorted(range(len(cls.fieldnames)), key=lambda i: cls.orders[i])
    wire_attributes = tuple(f"_{cls.fieldnames[i]}_raw" if cls.fieldnames[i] in strings else cls.fieldnames[i]
                            for i in by_wire)
    sample = cls(*[b"" if name in strings else 0 for name in cls.fieldnames])
    fields = set(cls.fieldnames) | {f"_{name}_raw" for name in strings} | {"_header", "_payload", "_msgbuf", "_crc"}
    return _Layout(cls, cls.id, cls.unpacker, bytes([cls.crc_extra]), tuple(cls.orders), tuple(cls.fieldnames),
                   wire_attributes, strings, {k: v for k, v in vars(sample).items() if k not in fields})


def _layouts(module) -> dict[int, _Layout]:
    """Layouts of a dialect's array-free messages: every message the lockstep loop exchanges."""
    layouts = _LAYOUTS.get(module.__name__)
    if layouts is None:
        layouts = {msgid: layout for msgid, cls in module.mavlink_map.items() if (layout := _layout(cls)) is not None}
        _LAYOUTS[module.__name__] = layouts
    return layouts


def _v2_frame(mav: mavlink.MAVLink, layout: _Layout, payload: bytes) -> bytes:
    """An unsigned MAVLink 2 frame of a packed payload, as pymavlink writes it (trailing zeros
    trimmed, at least one byte kept), with the sender's current sequence number."""
    payload = payload.rstrip(b"\0") or b"\0"
    header = _V2_HEADER.pack(253, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                             layout.msgid & 0xFFFF, layout.msgid >> 16)
    return header + payload + struct.pack("<H", _crc16(header[1:] + payload + layout.crc_extra))


def pack(mav: mavlink.MAVLink, msg) -> bytes:
    """Encode one message and advance the sender's sequence number (pymavlink's pack() alone
    does not: every frame would carry sequence 0, breaking loss statistics downstream). The
    bytes are pymavlink's; unsigned frames of array-free messages are written by hand."""
    layout = None if mav.signing.sign_outgoing else _layouts(sys.modules[type(msg).__module__]).get(type(msg).id)
    if layout is None:
        frame = msg.pack(mav)
    else:
        frame = _v2_frame(mav, layout, layout.unpacker.pack(*[getattr(msg, name) for name in layout.wire_attributes]))
    mav.seq = (mav.seq + 1) % 256
    return frame


def pack_named_floats(mav: mavlink.MAVLink, time_boot_ms: int, values: dict[str, float]) -> bytes:
    """NAMED_VALUE_FLOAT frames of `values` (name -> value), one after another, as `pack` of each
    would write them, byte for byte, without building the messages (the learner's status is a
    dozen of them every step). With signing on, pymavlink packs them (it signs)."""
    if mav.signing.sign_outgoing:
        return b"".join(pack(mav, mavlink.MAVLink_named_value_float_message(time_boot_ms, name.encode(), float(value)))
                        for name, value in values.items())
    layout = _layouts(mavlink)[mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT]
    frames = []
    for name, value in values.items():
        frames.append(_v2_frame(mav, layout, layout.unpacker.pack(time_boot_ms, value, name.encode())))
        mav.seq = (mav.seq + 1) % 256
    return b"".join(frames)


def _unpack_frames(parser, data: bytes) -> list | None:
    """The messages of a datagram made only of unsigned MAVLink 2 frames with good CRCs of
    array-free messages of the parser's dialect, as pymavlink's parser returns them (the same
    fields, header and buffers: tests/test_fuzz.py compares them); None for any other datagram,
    which pymavlink parses. Its parser spends ~8 us a frame in Python, and every lockstep step is
    a dozen frames or more over three processes (the status alone is 13)."""
    layouts = _layouts(sys.modules[type(parser).__module__])
    header_of = sys.modules[type(parser).__module__].MAVLink_header
    data = bytes(data)
    frames, start, end_of_data = [], 0, len(data)
    while start < end_of_data:
        if end_of_data - start < 12 or data[start] != 253:
            return None
        (_, length, incompat, compat, seq, sysid, compid, low, high) = _V2_HEADER.unpack_from(data, start)
        msgid, end = low | high << 16, start + 12 + length
        layout = layouts.get(msgid)
        if incompat or layout is None or end > end_of_data or length > layout.unpacker.size:
            return None
        crc = data[end - 2] | data[end - 1] << 8
        if crc != _crc16(data[start + 1:end - 2] + layout.crc_extra):
            return None
        if length == layout.unpacker.size:
            values = layout.unpacker.unpack_from(data, start + 10)
        else:  # MAVLink 2 trims the payload's trailing zeros
            values = layout.unpacker.unpack(data[start + 10:end - 2].ljust(layout.unpacker.size, b"\0"))
        frame = bytearray(data[start:end])
        # the attributes pymavlink's constructor and decode set, without their per-call overhead
        # (its _payload starts at byte 6 for MAVLink 2 too)
        msg = object.__new__(layout.cls)
        fields = msg.__dict__
        fields.update(layout.template)
        fields.update(zip(layout.fieldnames, [values[i] for i in layout.order]))
        for name in layout.strings:
            raw = fields[f"_{name}_raw"] = fields[name].rstrip(b"\0")
            fields[name] = raw.split(b"\0", 1)[0].decode("ascii", errors="replace")
        fields.update(_msgbuf=frame, _payload=frame[6:-2], _crc=crc,
                      _header=header_of(msgid, incompat, compat, length, seq, sysid, compid))
        frames.append(msg)
        start = end
    return frames


def companion_heartbeat() -> mavlink.MAVLink_heartbeat_message:
    """The heartbeat of the companion computer (learner, on both its links)."""
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3)


def encoder(system_id: int, component_id: int) -> mavlink.MAVLink:
    """A MAVLink 2 packer with its own sequence numbers (no file: call msg.pack(encoder))."""
    mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    mav.robust_parsing = True
    return mav


DIALECTS = ("common", "ardupilotmega")
"""What a link can parse: standard messages, or ArduPilot's superset of them."""


def connect(connection: str, system_id: int, component_id: int, dialect: str = "common"):
    """Open a pymavlink connection string (udpin:/udpout:/tcp:/serial) in MAVLink 2.

    `dialect` is what the link parses: "ardupilotmega" towards ArduPilot, which sends its own
    messages (AHRS2, EKF_STATUS_REPORT, ...) beside the common ones. Messages are still built
    from common.xml (`mavlink`), which both dialects share byte for byte."""
    if dialect not in DIALECTS:
        raise ValueError(f"unknown MAVLink dialect {dialect!r} (known: {', '.join(DIALECTS)})")
    problem = connection_problem(connection)
    if problem is not None:  # pymavlink would guess (a bare HOST:PORT) or die in the socket layer
        raise ConnectionError(f"cannot open MAVLink connection {connection!r}: {problem}")
    try:
        conn = mavutil.mavlink_connection(
            connection, source_system=system_id, source_component=component_id, autoreconnect=True
        )
    except (OSError, ValueError) as err:
        refusal = _address_refusal(err)
        if refusal is not None:  # the address given is wrong here: bad input, not a failure
            raise BadConnection(f"cannot open MAVLink connection {connection!r}: {refusal}") from None
        raise ConnectionError(f"cannot open MAVLink connection {connection!r}: {err}") from err
    if dialect != "common":
        # mavutil's own dialect switch is process-wide; a parser of our own is per link
        module = importlib.import_module(f"pymavlink.dialects.v20.{dialect}")
        conn.mav = module.MAVLink(conn, srcSystem=system_id, srcComponent=component_id)
    conn.mav.robust_parsing = True
    return conn


def _address_refusal(err: Exception) -> str | None:
    """Why the operating system refused the address of a connection string, when that is the
    reason it could not be opened (the user's to fix); None for other failures."""
    if isinstance(err, socket.gaierror):
        return f"unknown host ({err.strerror})"
    reasons = {errno.EADDRNOTAVAIL: "that host is not an address of this machine, so nothing can listen there",
               errno.EADDRINUSE: "that port is in use by another program",
               errno.EACCES: "permission denied (ports below 1024 need privileges)"}
    return reasons.get(getattr(err, "errno", None))


def is_datagram_link(conn) -> bool:
    """True for UDP links, where each datagram must parse on its own."""
    return isinstance(conn, mavutil.mavudp)


CONSOLE_TEXT = "console_text"
"""Key in read_messages' `unknown` counter: printable text between frames on a stream link
(ArduPilot SITL prints its boot banner on the MAVLink port before it speaks MAVLink)."""


def _is_text(msg) -> bool:
    data = bytes(msg.get_msgbuf())
    return bool(data) and all(32 <= b < 127 or b in (9, 10, 13) for b in data)


def read_messages(conn, unknown: collections.Counter | None = None) -> tuple[list, int, bool]:
    """Read one datagram (UDP) or what is waiting (stream links) and parse it.

    Returns (messages, bad_frames, more): BAD_DATA frames are counted, not returned. On UDP a
    datagram is parsed on its own: a truncated frame at its end is dropped and counted instead of
    swallowing the start of the next datagram. `more` is False when nothing was waiting.

    A frame whose message id the link's dialect does not know (UNKNOWN_<id>) is counted in
    `unknown` by id when given (a peer speaking a larger dialect: not an error), else as bad (for
    a common.xml peer it is a corrupted frame: pymavlink returns it without a CRC check). With
    `unknown` given, printable text on a stream link is counted there too (CONSOLE_TEXT).
    """
    if not is_datagram_link(conn):
        msg = conn.recv_msg()
        if msg is None:
            return [], 0, False
        kind = msg.get_type()
        if kind.startswith("UNKNOWN") and unknown is not None:
            unknown[kind] += 1
            return [], 0, True
        if kind == "BAD_DATA" and unknown is not None and _is_text(msg):
            unknown[CONSOLE_TEXT] += 1
            return [], 0, True
        bad = kind == "BAD_DATA" or kind.startswith("UNKNOWN")
        return ([], 1, True) if bad else ([msg], 0, True)
    data = conn.recv()
    if not data:
        return [], 0, False
    parser = conn.mav
    if parser.signing.secret_key is None and not parser.buf_len():
        fast = _unpack_frames(parser, data)
        if fast is not None:
            return fast, 0, True
    try:
        parsed = parser.parse_buffer(data) or []
    except Exception:  # robust_parsing makes this rare; a datagram must never kill the loop
        parsed = []
        leftover = True
    else:
        leftover = parser.buf_len() > 0
    if leftover:
        parser.buf = bytearray()
        parser.buf_index = 0
        parser.expected_length = mavlink.HEADER_LEN_V1 + 2
        parser.have_prefix_error = False
    # pymavlink returns a frame with an unknown message id as UNKNOWN_<id> without a CRC check
    # (it cannot know the CRC extra): for a common.xml peer that is a corrupted frame.
    good, bad = [], int(leftover)
    for msg in parsed:
        kind = msg.get_type()
        if kind.startswith("UNKNOWN") and unknown is not None:
            unknown[kind] += 1
        elif kind == "BAD_DATA" or kind.startswith("UNKNOWN"):
            bad += 1
        else:
            good.append(msg)
    return good, bad, True
