"""A command in a real pseudo-terminal, read through a VT100 screen (pyte) as a person sees it.

The command gets the pty as its controlling terminal in a session of its own, so the keys typed
here are what a keyboard sends: `keys("\\x03")` is Ctrl-C, delivered by the terminal's line
discipline as SIGINT to the foreground process group, exactly as in a terminal window.
"""

from __future__ import annotations

import fcntl
import os
import re
import select
import struct
import subprocess
import termios
import time

import pyte

COLUMNS, LINES = 120, 40


def _take_terminal() -> None:
    fcntl.ioctl(0, termios.TIOCSCTTY, 0)  # the pty becomes the session's controlling terminal


class Terminal:
    def __init__(self, argv: list[str], cwd, env: dict[str, str] | None = None):
        master, slave = os.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", LINES, COLUMNS, 0, 0))
        self.master = master
        self.screen = pyte.Screen(COLUMNS, LINES)
        self.stream = pyte.ByteStream(self.screen)
        self.raw = bytearray()
        self.proc = subprocess.Popen(argv, cwd=cwd, stdin=slave, stdout=slave, stderr=slave,
                                     env={**os.environ, "TERM": "xterm", **(env or {})},
                                     start_new_session=True, preexec_fn=_take_terminal)
        os.close(slave)

    def pump(self, timeout: float = 0.05) -> None:
        """Read what the program wrote (up to `timeout` for the first bytes)."""
        while True:
            readable, _, _ = select.select([self.master], [], [], timeout)
            if not readable:
                return
            try:
                data = os.read(self.master, 65536)
            except OSError:  # the program closed the terminal (it exited)
                return
            if not data:
                return
            self.raw += data
            self.stream.feed(data)
            timeout = 0.0

    def text(self) -> str:
        self.pump()
        return "\n".join(self.screen.display)

    def wait(self, pattern: str, timeout: float = 60.0) -> re.Match:
        """The first match of the regular expression `pattern` on the screen, or fail."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            found = re.search(pattern, self.text())
            if found:
                return found
            if self.proc.poll() is not None:
                break
            time.sleep(0.1)
        raise AssertionError(f"{pattern!r} not on screen within {timeout}s "
                             f"(exit code {self.proc.poll()}):\n{self.text()}")

    def keys(self, text: str) -> None:
        os.write(self.master, text.encode())

    def finish(self, timeout: float = 30.0) -> int:
        """Wait for the program to exit (reading its output meanwhile); its exit code."""
        deadline = time.monotonic() + timeout
        while self.proc.poll() is None and time.monotonic() < deadline:
            self.pump(0.1)
        if self.proc.poll() is None:
            raise AssertionError(f"still running after {timeout}s:\n{self.text()}")
        self.pump()
        return self.proc.returncode

    def output(self) -> str:
        """Everything written, as text (for the lines printed after the console is gone)."""
        return self.raw.decode(errors="replace")

    def close(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, 9)
            self.proc.wait()
        os.close(self.master)
