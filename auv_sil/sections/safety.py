"""The `safety` config section (placeholder: filled in by the part that owns it)."""

from dataclasses import dataclass


@dataclass(frozen=True)
class SafetyConfig:
    """Settings of the safety part."""
