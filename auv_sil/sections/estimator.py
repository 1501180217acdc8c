"""The `estimator` config section (placeholder: filled in by the part that owns it)."""

from dataclasses import dataclass


@dataclass(frozen=True)
class EstimatorConfig:
    """Settings of the estimator part."""
