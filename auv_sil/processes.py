"""Child processes of the stack: their environment, dying with their parent, free UDP ports.

Shared by the launcher of `up` (auv_sil_cli/launcher.py) and the sweeps of `experiment`
(learner/experiment.py), which start the same `auv-sil` children."""

from __future__ import annotations

import os
import signal
import socket
import threading
import time

PARENT_ENV = "AUV_SIL_PARENT_PID"
"""Set by `Stack.start` in a child's environment: the pid the child must not outlive."""
def child_env() -> dict[str, str]:
    """A child's environment: unbuffered Python output, and our pid to die with (PARENT_ENV)."""
    return {**os.environ, "PYTHONUNBUFFERED": "1", PARENT_ENV: str(os.getpid())}


def die_with_parent() -> None:
    """In a child started by `Stack.start`: get SIGTERM when `up` dies, however it dies.

    Linux: prctl(PR_SET_PDEATHSIG); elsewhere a thread that watches the parent pid. The variable
    is removed at once, so what this child starts in turn does not inherit the parent's pid."""
    parent = os.environ.pop(PARENT_ENV, None)
    if not parent:
        return
    parent_pid = int(parent)
    try:
        import ctypes

        pr_set_pdeathsig = 1
        if ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl failed")
    except (OSError, AttributeError):  # not Linux: watch the parent ourselves
        def watch() -> None:
            while os.getppid() == parent_pid:
                time.sleep(0.5)
            os.kill(os.getpid(), signal.SIGTERM)

        threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()
    if os.getppid() != parent_pid:  # it died before prctl took effect
        os.kill(os.getpid(), signal.SIGTERM)


_handed_out: set[int] = set()


def free_udp_port() -> int:
    """A UDP port free now and not handed out before by this process."""
    while True:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port not in _handed_out:
            _handed_out.add(port)
            return port
