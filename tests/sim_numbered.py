"""Test-only launcher: `auv-sil sim` whose MAVLink frames carry sequence numbers.

vehicle_sim packs every frame with `msg.pack(encoder)`, and pymavlink's pack() does not advance the
encoder's sequence number (only MAVLink.send() does), so every frame the simulator sends has seq 0
(see tests/test_netem.py). Until the simulator numbers its frames itself, the tests that need
numbered frames (exact lockstep through a faulty link) run it through this launcher, which hands
the endpoint an encoder whose `seq` advances each time a frame is packed. Nothing else changes.

    python tests/sim_numbered.py sim --lockstep --out udpout:127.0.0.1:14540 ...
"""

from __future__ import annotations

import sys

import vehicle_sim.endpoint as endpoint
from auv_sil.cli import main
from auv_sil.mav import mavlink


class CountingMAVLink(mavlink.MAVLink):
    """A MAVLink packer whose sequence number advances on every read by pack()."""

    @property
    def seq(self) -> int:
        value = self._seq
        self._seq = (value + 1) % 256
        return value

    @seq.setter
    def seq(self, value: int) -> None:
        self._seq = value


def counting_encoder(system_id: int, component_id: int) -> mavlink.MAVLink:
    mav = _plain_encoder(system_id, component_id)
    mav.__dict__.pop("seq", None)
    mav.__class__ = CountingMAVLink
    mav.seq = 0
    return mav


_plain_encoder = endpoint.encoder
endpoint.encoder = counting_encoder

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
