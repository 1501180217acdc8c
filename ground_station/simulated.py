"""`auv-sil station --trainer simulated`: the headless simulated trainer over the real wire.

Every learner status that arrives is answered once through the oracle (ground_station/oracle.py):
a HUMAN_RWD press (re-sent until acked, like a key press) or a HUMAN_NONE, both stamped with that
step's vehicle time, which is what a lockstep learner waits for. A status the learner publishes
again (it missed our answer) gets the same answer again. Runs until stopped (SIGINT/SIGTERM) and
returns the summary: what the oracle did and what became of its presses.
"""

from __future__ import annotations

import logging
from typing import Any

from auv_sil.sections.trainer import TrainerConfig
from ground_station.oracle import SimulatedTrainer
from ground_station.station import Station
from ground_station.status import Status

log = logging.getLogger("ground_station")


class SimulatedTrainerLoop:
    def __init__(self, cfg: TrainerConfig, connection: str):
        self.cfg = cfg
        self.connection = connection
        self.station = Station(connection, cfg)
        self.oracle = SimulatedTrainer(cfg)
        self.stopping = False
        self._episode: int | None = None

    def stop(self) -> None:
        self.stopping = True

    def run(self) -> dict[str, Any]:
        log.info("simulated trainer -> %s (feedback %.2f, errors %.2f, %s delay, seed %d)",
                 self.connection, self.cfg.feedback_probability, self.cfg.error_rate,
                 self.cfg.delay_model, self.cfg.seed)
        try:
            while not self.stopping:
                for status in self.station.poll(0.05):
                    self.answer(status)
            self._drain()
        finally:
            self.station.close()
        return self.summary()

    def answer(self, status: Status) -> None:
        if status.episode is not None and status.episode != self._episode:
            self._episode = status.episode
            log.info("episode %d (presses so far: %d, credited %d)", status.episode,
                     self.station.count.presses, self.station.count.credited)
        verdict = self.oracle.answer(status)
        if verdict.reward is None:
            self.station.send_none(verdict.stamp_ms)
        elif verdict.repeat:
            self.station.answer_again(verdict.reward, verdict.stamp_ms)
        else:
            self.station.press(verdict.reward, verdict.stamp_ms)

    def _drain(self) -> None:
        """On the way out, give the presses in flight a moment to be acknowledged."""
        deadline = self.station.clock() + min(1.0, self.cfg.press_retry_s * self.cfg.press_max_tries)
        while self.station.in_flight and self.station.clock() < deadline:
            self.station.poll(0.02)

    def summary(self) -> dict[str, Any]:
        return {"command": "station", "trainer": "simulated", "learner": self.connection,
                "steps_answered": self.oracle.stats.steps, **self.station.summary(),
                "oracle": self.oracle.stats.as_dict()}


def run_simulated(cfg: TrainerConfig, connection: str, on_stop=None) -> dict[str, Any]:
    """Run until stopped; `on_stop(fn)` registers the stop function (e.g. on signals)."""
    loop = SimulatedTrainerLoop(cfg, connection)
    if on_stop is not None:
        on_stop(loop.stop)
    return loop.run()
