"""The `recording` config section (placeholder: filled in by the part that owns it)."""

from dataclasses import dataclass


@dataclass(frozen=True)
class RecordingConfig:
    """Settings of the recording part."""
