"""The `episode` config section (placeholder: filled in by the part that owns it)."""

from dataclasses import dataclass


@dataclass(frozen=True)
class EpisodeConfig:
    """Settings of the episode part."""
