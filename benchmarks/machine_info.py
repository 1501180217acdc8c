"""What every benchmark records about the machine it ran on (results are only comparable with it)."""

from __future__ import annotations

import os
import platform
from pathlib import Path


def machine(with_load: bool = True) -> dict:
    """Cores, CPU model, Python, platform and (optionally) the load average at the start."""
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {"nproc": os.cpu_count(), "cpu_model": model, "python": platform.python_version(),
            "platform": platform.platform()}
    if with_load:
        info["loadavg_at_start"] = list(os.getloadavg())
    return info
