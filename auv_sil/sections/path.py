"""The `path` config section (placeholder: filled in by the part that owns it)."""

from dataclasses import dataclass


@dataclass(frozen=True)
class PathConfig:
    """Settings of the path part."""
