"""MAVLink telemetry log (.tlog) as MAVProxy writes it: 8-byte big-endian epoch microseconds, then
the raw frame. mavlogdump.py and pymavlink's mavutil.mavlink_connection('file.tlog') read it."""

from __future__ import annotations

import struct
import time
from pathlib import Path


class TlogWriter:
    """Appends frames to a .tlog; `None` path means logging is off."""

    def __init__(self, path: str | Path | None):
        self.path = Path(path) if path else None
        self._file = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "ab", buffering=1 << 16)

    def write(self, frame: bytes, timestamp_s: float | None = None) -> None:
        if self._file is None:
            return
        stamp = time.time() if timestamp_s is None else timestamp_s
        self._file.write(struct.pack(">Q", int(stamp * 1e6)) + frame)

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
