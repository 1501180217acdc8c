"""Regenerate the training guide's console screenshot: the real console, as a trainer sees it.

Runs `auv-sil up --config configs/line.yaml --agent dqnh --trainer human --speed 2` in a detached
tmux pane of 120 x 40, waits for the learner, presses a few rewards the way a trainer would
(judging what the screen says), captures the pane (`tmux capture-pane -p`), quits with `Q`, and
writes the capture into docs/training.md between the console-screenshot markers (and docs/console.txt).

    python docs/make_console_screenshot.py            # needs tmux; about a minute

The run itself goes to a temporary directory.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- console-screenshot: docs/make_console_screenshot.py -->", "<!-- /console-screenshot -->"


class Pane:
    def __init__(self, command: str, cwd: Path):
        self.socket = f"auvsil-docs-{uuid.uuid4().hex[:8]}"
        self.tmux("new-session", "-d", "-s", "s", "-x", "120", "-y", "40", "-c", str(cwd), command)

    def tmux(self, *args: str) -> str:
        return subprocess.run(["tmux", "-L", self.socket, *args], check=True, capture_output=True,
                              text=True, timeout=10).stdout

    def screen(self) -> str:
        return self.tmux("capture-pane", "-p", "-t", "s")

    def wait(self, pattern: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            shown = self.screen()
            if re.search(pattern, shown):
                return shown
            time.sleep(0.2)
        raise SystemExit(f"make_console_screenshot: {pattern!r} not on screen within {timeout_s:g}s:\n{self.screen()}")

    def key(self, key: str) -> None:
        self.tmux("send-keys", "-t", "s", "-l", key)

    def close(self) -> None:
        subprocess.run(["tmux", "-L", self.socket, "kill-server"], capture_output=True, timeout=10)


def judge(shown: str) -> str:
    """The key a trainer would press for what the screen says (the same test the words make)."""
    if "turning toward the desired course" in shown:
        return "g" if "closing" in shown else "f"
    if "turning away from the desired course" in shown:
        return "b" if "drifting away" in shown else "v"
    return ""


def capture() -> str:
    with tempfile.TemporaryDirectory() as tmp:
        command = (f"{sys.executable} -m auv_sil up --config {REPO / 'configs' / 'line.yaml'} --agent dqnh "
                   f"--trainer human --speed 2 --episodes 5 --run-dir {tmp}/run 2>{tmp}/up.log; sleep 30")
        pane = Pane(command, Path(tmp))
        try:
            pane.wait(r"LEARNING\s+link UP", timeout_s=180)
            pressed = 0
            deadline = time.monotonic() + 60
            while pressed < 6 and time.monotonic() < deadline:
                key = judge(pane.screen())
                if key:
                    pane.key(key)
                    pressed += 1
                time.sleep(0.7)
            pane.wait(r"credited", timeout_s=10)
            time.sleep(1.0)
            shot = pane.screen()
            pane.key("Q")
            pane.wait(r'"interrupted": true', timeout_s=30)
        finally:
            pane.close()
    return "\n".join(line.rstrip() for line in shot.rstrip().splitlines())


def main() -> int:
    if shutil.which("tmux") is None:
        print("make_console_screenshot: needs tmux (apt-get install -y tmux)", file=sys.stderr)
        return 2
    shot = capture()
    (REPO / "docs" / "console.txt").write_text(shot + "\n")
    readme = REPO / "docs" / "training.md"
    text = readme.read_text()
    if BEGIN not in text or END not in text:
        print(f"make_console_screenshot: docs/training.md has no {BEGIN} ... {END} block", file=sys.stderr)
        return 1
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    readme.write_text(f"{head}{BEGIN}\n```text\n{shot}\n```\n{END}{tail}")
    print(f"docs/training.md and docs/console.txt: console screenshot of {len(shot.splitlines())} lines")
    return 0


if __name__ == "__main__":
    sys.exit(main())
