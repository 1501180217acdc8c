"""`auv-sil netem`: a fault-injecting UDP relay between two MAVLink endpoints (a tiny `tc netem`).

    auv-sil netem --listen 127.0.0.1:A --forward 127.0.0.1:B [--loss P] [--duplicate P]
                  [--reorder P] [--delay-ms D] [--jitter-ms J] [--corrupt P] [--seed N]
                  [--duration S]

Two peers, both directions. The side that sends to A (the listen address) is one peer: netem
remembers the last address a datagram to A came from and sends the replies there. Everything it
receives on A goes out to B (the forward address) from a socket of its own; whatever B sends back to
that socket goes to the remembered peer. Datagrams from anyone but B on the forward socket are
counted (`foreign`) and dropped. It relays datagrams, not MAVLink: it never parses them, so any
protocol (MAVLink 1 or 2, signed or not) passes.

Typical use, between the simulator and a learner in lockstep::

    auv-sil sim --lockstep --out udpout:127.0.0.1:14600          # the sim sends to netem (A)
    auv-sil netem --listen 127.0.0.1:14600 --forward 127.0.0.1:14540 --loss 0.2 --duplicate 0.1 \\
                  --reorder 0.1 --corrupt 0.01 --seed 1
    auv-sil follow --master udpin:127.0.0.1:14540                # the learner listens on B

Faults, applied to each datagram in each direction in this order, each decided by its own seeded
random stream (so one fault's rate never changes which datagrams another fault hits; a stream is a
function of (--seed, direction, fault) only, and of the order datagrams arrive in):

- ``--loss P``: the datagram is dropped (counted ``dropped``); nothing below applies to it.
- ``--corrupt P``: one byte at a random position is replaced by a different random byte
  (``corrupted``). MAVLink's CRC should catch it; the receiver should count a bad frame.
- ``--duplicate P``: a second copy is sent as well (``duplicated``); the copy gets its own delay.
- ``--delay-ms D`` / ``--jitter-ms J``: each copy leaves D + uniform(-J, +J) ms after it
  arrived (never before it arrived); a jitter larger than the spacing of datagrams reorders them
  (counted ``delayed`` when the delay is > 0).
- ``--reorder P``: the copy is held back and sent only after the next datagram of the same
  direction has gone out, so the two swap places (``reordered``); if no other datagram comes
  within `HOLD_MAX_S` (10 ms) it leaves anyway, so a held datagram never stalls a lockstep
  exchange for long.

All rates are probabilities in [0, 1]. `--seed` (default 0) seeds all streams. `--duration S`
stops after S seconds (default: run until SIGINT / SIGTERM). On exit it prints a one-line JSON
summary: the faults, and per direction (``to_forward`` = A -> B, ``to_listen`` = B -> A) the
counters ``received`` (datagrams in), ``sent`` (datagrams out, copies included), ``dropped``,
``corrupted``, ``duplicated``, ``reordered``, ``delayed``, ``bytes_in``, ``bytes_out``, plus
``no_peer`` (B answered before anyone sent to A), ``foreign`` and ``unsent_at_exit``.
"""

from __future__ import annotations

import heapq
import json
import random
import select
import socket
import time
from dataclasses import dataclass, field
from typing import Any

HOLD_MAX_S = 0.010  # a reordered datagram waits at most this long for a successor
MAX_DATAGRAM = 65535
DIRECTIONS = ("to_forward", "to_listen")
COUNTERS = ("received", "sent", "dropped", "corrupted", "duplicated", "reordered", "delayed",
            "bytes_in", "bytes_out")


class NetemError(ValueError):
    """A bad address or rate (exit code 2)."""


def parse_address(text: str, what: str) -> tuple[str, int]:
    """'host:port' (also 'udp:host:port', 'udpin:...', 'udpout:...') -> (host, port)."""
    value = text
    for prefix in ("udpin:", "udpout:", "udp:"):
        if value.startswith(prefix):
            value = value[len(prefix):]
            break
    host, sep, port = value.rpartition(":")
    if not sep or not host:
        raise NetemError(f"{what} {text!r}: expected HOST:PORT, e.g. 127.0.0.1:14600")
    try:
        number = int(port)
    except ValueError:
        raise NetemError(f"{what} {text!r}: port {port!r} is not a number") from None
    if not 0 < number < 65536:
        raise NetemError(f"{what} {text!r}: port must be 1..65535")
    return host, number


@dataclass(frozen=True)
class Faults:
    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder", "corrupt"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:  # also refuses NaN
                raise NetemError(f"--{name} {value!r}: must be a probability in [0, 1]")
        for name in ("delay_ms", "jitter_ms"):
            value = getattr(self, name)
            if not 0.0 <= value < 1e6:
                raise NetemError(f"--{name.replace('_', '-')} {value!r}: must be >= 0 (and finite)")


@dataclass
class _Direction:
    """One direction's random streams, held datagram and counters."""

    name: str
    seed: int
    counters: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COUNTERS, 0))
    held: tuple[float, bytes] | None = None  # (latest send time, datagram) of a reordered copy

    def __post_init__(self) -> None:
        def stream(fault: str) -> random.Random:
            return random.Random(f"auv-sil-netem/{self.seed}/{self.name}/{fault}")

        self.rng = {f: stream(f) for f in ("loss", "corrupt", "duplicate", "delay", "reorder")}


class Netem:
    """The relay. `run()` serves until `stop()` (or the duration) and returns the summary."""

    def __init__(self, listen: tuple[str, int], forward: tuple[str, int], faults: Faults,
                 seed: int = 0):
        self.listen_addr, self.forward_addr, self.faults, self.seed = listen, forward, faults, seed
        try:
            self.listen_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.listen_sock.bind(listen)
            self.forward_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.forward_sock.bind((listen[0], 0))
        except OSError as err:
            raise ConnectionError(f"netem: cannot bind {listen[0]}:{listen[1]}: {err}") from err
        for sock in (self.listen_sock, self.forward_sock):
            sock.setblocking(False)
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            except OSError:
                pass
        self.peer: tuple[str, int] | None = None
        self.directions = {name: _Direction(name, seed) for name in DIRECTIONS}
        self.extra = {"no_peer": 0, "foreign": 0, "unsent_at_exit": 0, "send_errors": 0}
        self._queue: list[tuple[float, int, str, bytes]] = []  # (due, order, direction, data)
        self._order = 0
        self._stop = False

    def stop(self) -> None:
        self._stop = True

    # ------------------------------------------------------------------ faults
    def _delay_s(self, d: _Direction) -> float:
        f = self.faults
        draw = d.rng["delay"].uniform(-1.0, 1.0)  # drawn always: streams stay aligned
        return max(0.0, f.delay_ms + f.jitter_ms * draw) / 1000.0

    def arrive(self, direction: str, data: bytes, now: float) -> None:
        """Apply the faults to one received datagram and schedule what leaves."""
        d, f = self.directions[direction], self.faults
        c = d.counters
        c["received"] += 1
        c["bytes_in"] += len(data)
        if d.rng["loss"].random() < f.loss:
            c["dropped"] += 1
            return
        r = d.rng["corrupt"]
        hit, position, value = r.random() < f.corrupt, r.random(), r.randrange(1, 256)
        if hit and data:
            i = min(len(data) - 1, int(position * len(data)))
            buf = bytearray(data)
            buf[i] ^= value  # value != 0: the byte always changes
            data = bytes(buf)
            c["corrupted"] += 1
        copies = 2 if d.rng["duplicate"].random() < f.duplicate else 1
        if copies == 2:
            c["duplicated"] += 1
        for _ in range(copies):
            delay = self._delay_s(d)
            if delay > 0:
                c["delayed"] += 1
            held = d.rng["reorder"].random() < f.reorder
            if held and d.held is None:
                c["reordered"] += 1
                d.held = (now + delay + HOLD_MAX_S, data)
                continue
            self._schedule(now + delay, direction, data)
            if d.held is not None and not held:  # the successor goes first, then the held one
                self._schedule(now + delay, direction, d.held[1])
                d.held = None

    def _schedule(self, due: float, direction: str, data: bytes) -> None:
        self._order += 1
        heapq.heappush(self._queue, (due, self._order, direction, data))

    # ------------------------------------------------------------------ I/O
    def _send(self, direction: str, data: bytes) -> None:
        c = self.directions[direction].counters
        if direction == "to_forward":
            sock, addr = self.forward_sock, self.forward_addr
        else:
            sock, addr = self.listen_sock, self.peer
            if addr is None:
                self.extra["no_peer"] += 1
                return
        try:
            sock.sendto(data, addr)
        except OSError:  # e.g. ECONNREFUSED from an earlier datagram, or a full buffer: UDP drops it
            self.extra["send_errors"] += 1
            return
        c["sent"] += 1
        c["bytes_out"] += len(data)

    def _flush(self, now: float) -> None:
        for d in self.directions.values():
            if d.held is not None and d.held[0] <= now:
                self._schedule(d.held[0], d.name, d.held[1])
                d.held = None
        while self._queue and self._queue[0][0] <= now:
            _, _, direction, data = heapq.heappop(self._queue)
            self._send(direction, data)

    def _receive(self, sock: socket.socket, now: float) -> None:
        for _ in range(256):  # bounded, so the queue keeps moving under a flood
            try:
                data, addr = sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable surfaces here on Linux: nothing to read
                continue
            if sock is self.listen_sock:
                self.peer = addr
                self.arrive("to_forward", data, now)
            elif addr == self.forward_addr or (addr[1] == self.forward_addr[1]
                                               and self.forward_addr[0] in ("0.0.0.0", "localhost")):
                self.arrive("to_listen", data, now)
            else:
                self.extra["foreign"] += 1

    def _next_wakeup(self, now: float) -> float:
        times = [self._queue[0][0]] if self._queue else []
        times += [d.held[0] for d in self.directions.values() if d.held is not None]
        return max(0.0, min(times) - now) if times else 0.1

    def run(self, duration_s: float | None = None) -> dict[str, Any]:
        started = time.monotonic()
        end = started + duration_s if duration_s is not None else None
        socks = [self.listen_sock, self.forward_sock]
        try:
            while not self._stop:
                now = time.monotonic()
                if end is not None and now >= end:
                    break
                timeout = min(self._next_wakeup(now), 0.1)
                try:
                    readable, _, _ = select.select(socks, [], [], timeout)
                except InterruptedError:
                    continue
                now = time.monotonic()
                for sock in readable:
                    self._receive(sock, now)
                self._flush(time.monotonic())
        finally:
            self.extra["unsent_at_exit"] = len(self._queue) + sum(
                d.held is not None for d in self.directions.values())
            self.listen_sock.close()
            self.forward_sock.close()
        return self.summary(time.monotonic() - started)

    def summary(self, wall_s: float) -> dict[str, Any]:
        f = self.faults
        return {
            "command": "netem",
            "listen": f"{self.listen_addr[0]}:{self.listen_addr[1]}",
            "forward": f"{self.forward_addr[0]}:{self.forward_addr[1]}",
            "peer": f"{self.peer[0]}:{self.peer[1]}" if self.peer else None,
            "seed": self.seed,
            "faults": {"loss": f.loss, "duplicate": f.duplicate, "reorder": f.reorder,
                       "corrupt": f.corrupt, "delay_ms": f.delay_ms, "jitter_ms": f.jitter_ms},
            "counters": {name: dict(d.counters) for name, d in self.directions.items()} | self.extra,
            "wall_time_s": round(wall_s, 2),
        }
