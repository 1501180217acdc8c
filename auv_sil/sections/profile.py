"""The `profile` config section (placeholder: filled in by the part that owns it)."""

from dataclasses import dataclass


@dataclass(frozen=True)
class ProfileConfig:
    """Settings of the profile part."""
