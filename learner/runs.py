"""Run directories' names: torch-free, so that `auv-sil up` (which only names the run and starts
the three processes) does not pay the learner's seconds of imports."""

from __future__ import annotations

import time
from typing import Any


def run_name(config: Any) -> str:
    """runs/<task>__<agent>__<seed>__<local time>: the default run directory's name."""
    return f"{config.path.task}__{config.agent.kind}__{config.agent.seed}__{time.strftime('%Y%m%d-%H%M%S')}"
