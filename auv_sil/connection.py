"""Connection strings, checked in one place before anything opens them.

Every command's --master, --out, --station and --learner, and the config keys that hold the same
(link.master, sim.outputs, trainer.learner_endpoint), take pymavlink connection strings as
MAVProxy does. pymavlink itself takes almost anything (a bare ``HOST:PORT`` silently becomes a
udpin, port 99999 dies in the socket layer with a traceback), so a mistake is caught here and
named in one line instead:

    udpin:HOST:PORT   listen (HOST may be empty or 0.0.0.0)   udp:HOST:PORT  the same
    udpout:HOST:PORT  send to HOST                             udpbcast:HOST:PORT  broadcast
    tcp:HOST:PORT     connect                                  tcpin:HOST:PORT  accept
    mcast:[HOST:PORT] multicast                                /dev/ttyUSB0[,BAUD] or COM3[,BAUD]  serial
"""

from __future__ import annotations

import re

LISTEN_SCHEMES = ("udpin", "udp", "tcpin")
SEND_SCHEMES = ("udpout", "udpbcast", "tcp")
FORMS = "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or a serial device /dev/ttyX[,BAUD]"
_HOST = re.compile(r"[A-Za-z0-9]([A-Za-z0-9.\-]*[A-Za-z0-9])?")


class BadConnection(ValueError):
    """A connection string pymavlink would misread or fail on."""


def connection_problem(value: str) -> str | None:
    """What is wrong with a connection string, in a few words, or None if it is fine."""
    if not isinstance(value, str) or not value.strip():
        return f"empty; expected {FORMS}"
    if value != value.strip():
        return "has leading or trailing spaces"
    scheme, sep, rest = value.partition(":")
    if value.startswith("/") or re.fullmatch(r"COM\d+(,.*)?", value):
        return _serial_problem(value)
    if not sep:
        return f"not a connection string; expected {FORMS}"
    if scheme == "mcast":
        return None if not rest else _host_port_problem(rest, listen=True)
    if scheme in LISTEN_SCHEMES + SEND_SCHEMES:
        return _host_port_problem(rest, listen=scheme in LISTEN_SCHEMES)
    if rest.isdigit():  # "127.0.0.1:14560": which way is meant?
        return (f"no scheme: write udpin:{value} to listen there or udpout:{value} to send there "
                f"(or tcp:/tcpin:)")
    return f"unknown scheme {scheme!r}; expected {FORMS}"


def _host_port_problem(rest: str, listen: bool) -> str | None:
    host, sep, port = rest.rpartition(":")
    if not sep:
        return f"{rest!r} has no port (HOST:PORT)"
    if not port.isdigit():
        return f"port {port!r} is not a number"
    lowest = 0 if listen else 1  # listening on port 0: any free port (the gym env does)
    if not lowest <= int(port) <= 65535:
        return f"port {int(port)} is out of range ({lowest}..65535)"
    if not host and not listen:
        return "no host to send to (HOST:PORT)"
    if host and not _HOST.fullmatch(host):
        return f"host {host!r} is not a host name or IPv4 address"
    return None


def _serial_problem(value: str) -> str | None:
    device, sep, baud = value.partition(",")
    if sep and not (baud.isdigit() and int(baud) > 0):
        return f"baud rate {baud!r} is not a positive number"
    return None if device else "no serial device"


def check_connection(value: str, where: str) -> str:
    """`value` if it is a usable connection string, else BadConnection naming `where` (a flag or key)."""
    problem = connection_problem(value)
    if problem is not None:
        raise BadConnection(f"{where} {value!r}: {problem}")
    return value
