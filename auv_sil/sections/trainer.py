"""The `trainer` config section (placeholder: filled in by the part that owns it)."""

from dataclasses import dataclass


@dataclass(frozen=True)
class TrainerConfig:
    """Settings of the trainer part."""
