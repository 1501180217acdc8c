"""`auv-sil station --trainer human`: the trainer's console, a curses TUI (works over SSH, tmux).

Keys (shown on screen; any other key does nothing):

    g  +0.8  good          f  +0.5  rather good
    b  -0.8  bad           v  -0.5  rather bad
    p  pause / resume learning      s  save a checkpoint now      Q  stop training and quit

g(ood) and b(ad) are the strong rewards, their left-hand neighbours f and v the mild ones. A
press is stamped with the vehicle time of the status on screen (what the trainer was looking at)
and re-sent until the learner acknowledges it; the last presses are listed with their fate
(credited, refused: reason, lost) and one step number: the credited one once acknowledged.

The screen says what the vehicle does in words (ground_station/describe.py: which side of the
path and how far, closing or drifting away, where the desired course lies, whether the rudder
turns toward it) and draws it from above (ground_station/picture.py). The learner's own word
decides the state line: "PAUSED" appears once the learner confirms it (LRN_STATE), not when
`p` is pressed. `Q`, Ctrl-C, SIGTERM and SIGHUP ask the learner to stop (LRN_STOP), wait up to
QUIT_WAIT_S for it to say it stopped, and quit. The console keeps running when the learner goes
away: the link turns DOWN, and back UP when it returns.
"""

from __future__ import annotations

import curses
import itertools
import logging
import math
import os
import time
from typing import Any, Callable

from auv_sil import feedback
from auv_sil.sections.trainer import TrainerConfig
from ground_station import picture
from ground_station.describe import describe
from ground_station.station import LINK_DOWN, LINK_UP, Press, Station
from ground_station.status import Status

REWARD_KEYS = {"g": 0.8, "f": 0.5, "v": -0.5, "b": -0.8}
REWARD_WORDS = {0.8: "good", 0.5: "rather good", -0.5: "rather bad", -0.8: "bad"}
PAUSE_KEY, SAVE_KEY, QUIT_KEY = "p", "s", "Q"
KEY_HELP = ("keys: g +0.8 good  f +0.5 rather good  v -0.5 rather bad  b -0.8 bad",
            "      p pause/resume  s save checkpoint  Q stop training and quit")
REDRAW_S = 0.1
QUIT_WAIT_S = 3.0
"""Q: how long to wait for the learner to say it stopped before the console quits anyway."""
LEFT_COLS = 68
"""Text column width; the picture goes to its right on a terminal of at least WIDE_COLS."""
WIDE_COLS = LEFT_COLS + 2 + picture.WIDTH + 2


def _deg(angle: float | None, signed: bool = True) -> str:
    if angle is None:
        return "   --"
    deg = math.degrees(angle)
    return f"{deg:+6.1f}" if signed else f"{deg % 360.0:6.1f}"


def _num(value: float | int | None, fmt: str) -> str:
    return "--" if value is None else format(value, fmt)


def learner_line(station: Station, now: float) -> str:
    """What the learner is doing (as it says: LRN_STATE) and the link to it."""
    if station.learner_stopped:
        state = "STOPPED: the learner has ended training"
    elif station.stop_requested:
        state = "STOPPING: asked the learner to stop, waiting for it"
    elif station.paused_confirmed:
        state = ("PAUSED (confirmed by the learner; nothing is learned, p resumes)" if station.paused_requested
                 else "PAUSED: asked the learner to resume, waiting for it")
    elif station.paused_requested:
        state = "PAUSE REQUESTED: waiting for the learner to confirm"
    elif station.learner_state == feedback.LEARNING:
        state = "LEARNING"
    elif station.learner_state == feedback.EVALUATING:
        state = "EVALUATING: greedy episodes, nothing is learned (presses are refused)"
    else:
        state = "learner state not heard yet"
    link_state, silent = station.link_state(now), station.silent_for(now)
    who = f"learner {station.learner_id[0]}/{station.learner_id[1]}" if station.learner_id else "learner"
    if link_state == LINK_UP:
        link = f"link UP ({who}, heard {silent:.1f} s ago)"
    elif link_state == LINK_DOWN:
        link = f"link DOWN ({who} silent {silent:.1f} s)"
    else:
        link = "link WAITING for the learner (nothing heard yet)"
    return f"{state}    {link}"


def numbers(s: Status | None) -> list[str]:
    if s is None:
        return ["no learner status yet", "", "", ""]
    return [
        f"episode {_num(s.episode, 'd'):>4}   step {_num(s.step, 'd'):>5}   vehicle time {s.time_s:9.2f} s",
        f"d {_num(s.d, '+7.2f')} m   course error {_deg(s.heading_error)} deg   rudder {_deg(s.rudder)} deg",
        f"desired course {_deg(s.desired_course, signed=False)} deg   "
        f"actual course {_deg(s.course, signed=False)} deg",
        f"env reward {_num(s.reward, '+.3f')}   epsilon {_num(s.epsilon, '.3f')}   loss {_num(s.loss, '.4g')}",
    ]


def press_line(press: Press) -> str:
    """One press, one step number: the step credited once acked, else the one on screen."""
    where = f"t={press.stamp_ms / 1000:9.2f} s" if press.stamp_ms is not None else "t=       -- s"
    step = press.credited_step if press.credited_step is not None else press.step
    shown = f"ep {press.episode:>3} step {step:>5}" if step is not None else " " * 17
    return f"  {where}  {shown}  {press.value:+.1f} {REWARD_WORDS.get(press.value, ''):<11}  {press.describe()}"


def render(station: Station, now: float, message: str = "", width: int = WIDE_COLS) -> list[str]:
    """The screen as lines of text (pure, so it can be checked without a terminal)."""
    left = [*numbers(station.latest), "", "what the vehicle does:",
            *(f"  {line}" for line in describe(list(station.recent))), "", *KEY_HELP]
    if width >= WIDE_COLS:
        right = [picture.TITLE, *picture.picture(station.latest)]
        body = [f"{a:<{LEFT_COLS}}  {b}".rstrip() for a, b in
                itertools.zip_longest(left, right, fillvalue="")]
    else:
        body = [*left, f"(a terminal {WIDE_COLS} columns wide shows a top-down picture here)"]
    c = station.count
    presses = [f"last presses (sent {c.presses - c.unsent}, credited {c.credited}, refused {c.refused}, "
               f"lost {c.lost}, waiting {len(station.in_flight)}):",
               *(press_line(p) for p in reversed(station.history))]
    return [f"auv-sil station - human trainer -> {station.connection}", learner_line(station, now),
            f"> {message}", "", *body, "", *presses]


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
        self.quit_asked: float | None = None  # when Q (or a signal) asked the learner to stop

    def handle_key(self, key: str) -> None:
        """One key press; unknown keys do nothing."""
        if self.quit_asked is not None:
            return
        if key in REWARD_KEYS:
            if self.station.paused_confirmed:
                self.message = "paused: nothing is learned, so presses are not sent (p resumes)"
                return
            if self.station.learner_state == feedback.EVALUATING:
                self.message = "evaluating: greedy episodes, nothing is learned, so presses are not sent"
                return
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
            self.quit()

    def quit(self) -> None:
        """Ask the learner to stop; `done` turns true once it did, or after QUIT_WAIT_S."""
        if self.quit_asked is None:
            self.quit_asked = self.station.clock()
            self.station.request_stop()
            self.message = "stopping training: waiting for the learner to confirm"

    def done(self, now: float) -> bool:
        if self.should_stop():
            self.quit()
        if self.quit_asked is None:
            return False
        return (self.station.learner_stopped or self.station.link_state(now) != LINK_UP
                or now - self.quit_asked > QUIT_WAIT_S)

    def main(self, screen: Any) -> None:
        try:
            curses.curs_set(0)
        except curses.error:
            pass
        screen.timeout(50)  # getch waits at most 50 ms: the link is polled between keys
        screen.keypad(True)
        next_draw = 0.0
        while True:
            key = screen.getch()
            if 0 <= key < 256:
                self.handle_key(chr(key))
            elif key == curses.KEY_RESIZE:
                screen.clear()
                next_draw = 0.0
            self.station.poll(0.0)
            now = self.station.clock()
            if self.done(now):
                return
            if key != -1 or now >= next_draw:
                self.draw(screen, now)
                next_draw = now + REDRAW_S

    def draw(self, screen: Any, now: float) -> None:
        height, width = screen.getmaxyx()
        screen.erase()
        for row, line in enumerate(render(self.station, now, self.message, width)[:max(0, height - 1)]):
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
    for stale in ("LINES", "COLUMNS"):  # curses would take an exported size over the terminal's own
        os.environ.pop(stale, None)
    try:
        curses.wrapper(console.main)
    finally:
        root.handlers = saved
        station.close()
    return {"command": "station", "trainer": "human", "learner": connection,
            "wall_time_s": round(time.monotonic() - started, 1), **station.summary()}
