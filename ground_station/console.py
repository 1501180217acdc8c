"""`auv-sil station --trainer human`: the trainer's console, a curses TUI (works over SSH, tmux).

Keys (shown on screen; any other key does nothing):

    g  +0.8  good          f  +0.5  rather good
    b  -0.8  bad           v  -0.5  rather bad
    p  pause / resume learning      s  save a checkpoint now      Q  quit

g(ood) and b(ad) are the strong rewards, their left-hand neighbours f and v the mild ones. A
press is stamped with the vehicle time of the status on screen (what the trainer was looking at)
and re-sent until the learner acknowledges it; the last presses are listed with their fate
("credited to step N", "refused: reason", "lost"). The console keeps running when the learner
goes away: the link line turns DOWN, and back UP when it returns.
"""

from __future__ import annotations

import curses
import logging
import math
import time
from typing import Any, Callable

from auv_sil.sections.trainer import TrainerConfig
from ground_station.station import LINK_DOWN, LINK_UP, Station
from ground_station.status import Status

REWARD_KEYS = {"g": 0.8, "f": 0.5, "v": -0.5, "b": -0.8}
PAUSE_KEY, SAVE_KEY, QUIT_KEY = "p", "s", "Q"
KEY_HELP = ("keys:  g +0.8 good   f +0.5 good   v -0.5 bad   b -0.8 bad",
            "       p pause/resume learning   s save checkpoint   Q quit")
REDRAW_S = 0.1


def _deg(angle: float | None, signed: bool = True) -> str:
    if angle is None:
        return "   --"
    deg = math.degrees(angle)
    return f"{deg:+6.1f}" if signed else f"{deg % 360.0:6.1f}"


def _num(value: float | int | None, fmt: str) -> str:
    return "--" if value is None else format(value, fmt)


def render(station: Station, now: float, message: str = "") -> list[str]:
    """The screen as lines of text (pure, so it can be checked without a terminal)."""
    s: Status | None = station.latest
    state = station.link_state(now)
    silent = station.silent_for(now)
    who = f"learner {station.learner_id[0]}/{station.learner_id[1]}" if station.learner_id else "learner"
    if state == LINK_UP:
        link = f"link: UP    ({who}, heard {silent:.1f} s ago)"
    elif state == LINK_DOWN:
        link = f"link: DOWN  ({who} silent {silent:.1f} s)"
    else:
        link = "link: WAITING for the learner (nothing heard yet)"
    if station.paused_requested:
        link += "    [pause requested]"
    lines = [f"auv-sil station - human trainer -> {station.connection}", link, ""]
    if s is None:
        lines += ["no learner status yet", "", "", ""]
    else:
        lines += [
            f"episode {_num(s.episode, 'd'):>6}    step {_num(s.step, 'd'):>6}    "
            f"vehicle time {s.time_s:9.2f} s",
            f"d {_num(s.d, '+7.2f')} m    course error {_deg(s.heading_error)} deg    "
            f"rudder {_deg(s.rudder)} deg",
            f"desired course {_deg(s.desired_course, signed=False)} deg    "
            f"actual course {_deg(s.course, signed=False)} deg",
            f"env reward {_num(s.reward, '+.3f')}    epsilon {_num(s.epsilon, '.3f')}    "
            f"loss {_num(s.loss, '.4g')}",
        ]
    c = station.count
    lines += ["", *KEY_HELP, "",
              f"last presses (sent {c.presses - c.unsent}, credited {c.credited}, "
              f"refused {c.refused}, lost {c.lost}, waiting {len(station.in_flight)}):"]
    for press in reversed(station.history):
        where = f"t={press.stamp_ms / 1000:9.2f} s" if press.stamp_ms is not None else "t=       -- s"
        shown = f"ep {press.episode} step {press.step}" if press.step is not None else ""
        lines.append(f"  {where}  {press.value:+.1f}  {press.describe():<48} {shown}")
    lines += [""] * (station.cfg.press_history - len(station.history))
    lines += ["", message]
    return lines


class _ToMessage(logging.Handler):
    """While curses owns the terminal, log records go to the console's message line."""

    def __init__(self, console: "Console"):
        super().__init__(logging.INFO)
        self.console = console

    def emit(self, record: logging.LogRecord) -> None:
        self.console.message = f"{record.levelname.lower()}: {record.getMessage()}"


class Console:
    def __init__(self, station: Station, should_stop: Callable[[], bool] = lambda: False):
        self.station = station
        self.should_stop = should_stop
        self.message = "ready: watch the vehicle, press a key to reward what it does"
        self.quit = False

    def handle_key(self, key: str) -> None:
        """One key press; unknown keys do nothing."""
        if key in REWARD_KEYS:
            press = self.station.press(REWARD_KEYS[key])
            if press.stamp_ms is None:
                self.message = f"{press.value:+.1f}: {press.describe()}"
            else:
                self.message = f"pressed {press.value:+.1f} about t={press.stamp_ms / 1000:.2f} s"
        elif key == PAUSE_KEY:
            paused = not self.station.paused_requested
            self.station.set_paused(paused)
            self.message = "asked the learner to pause" if paused else "asked the learner to resume"
        elif key == SAVE_KEY:
            self.station.save_checkpoint()
            self.message = "asked the learner to save a checkpoint"
        elif key == QUIT_KEY:
            self.quit = True

    def main(self, screen: Any) -> None:
        try:
            curses.curs_set(0)
        except curses.error:
            pass
        screen.timeout(50)  # getch waits at most 50 ms: the link is polled between keys
        screen.keypad(True)
        next_draw = 0.0
        while not (self.quit or self.should_stop()):
            key = screen.getch()
            if 0 <= key < 256:
                self.handle_key(chr(key))
            elif key == curses.KEY_RESIZE:
                screen.clear()
                next_draw = 0.0
            self.station.poll(0.0)
            now = self.station.clock()
            if key != -1 or now >= next_draw:
                self.draw(screen, now)
                next_draw = now + REDRAW_S

    def draw(self, screen: Any, now: float) -> None:
        height, width = screen.getmaxyx()
        screen.erase()
        for row, line in enumerate(render(self.station, now, self.message)[:max(0, height - 1)]):
            try:
                screen.addnstr(row, 0, line, max(0, width - 1))
            except curses.error:  # a tiny terminal: show what fits
                pass
        screen.refresh()


def run_console(cfg: TrainerConfig, connection: str, on_stop=None) -> dict[str, Any]:
    """Run the TUI until Q (or a signal, via `on_stop(fn)`); return the summary."""
    station = Station(connection, cfg)
    stop = {"now": False}
    if on_stop is not None:
        on_stop(lambda: stop.__setitem__("now", True))
    console = Console(station, lambda: stop["now"])
    root = logging.getLogger()
    saved = root.handlers[:]
    root.handlers = [_ToMessage(console)]
    started = time.monotonic()
    try:
        curses.wrapper(console.main)
    finally:
        root.handlers = saved
        station.close()
    return {"command": "station", "trainer": "human", "learner": connection,
            "wall_time_s": round(time.monotonic() - started, 1), **station.summary()}
