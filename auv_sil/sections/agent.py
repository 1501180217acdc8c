"""The `agent` config section (placeholder: filled in by the part that owns it)."""

from dataclasses import dataclass


@dataclass(frozen=True)
class AgentConfig:
    """Settings of the agent part."""
