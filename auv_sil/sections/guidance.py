"""The `guidance` config section (placeholder: filled in by the part that owns it)."""

from dataclasses import dataclass


@dataclass(frozen=True)
class GuidanceConfig:
    """Settings of the guidance part."""
