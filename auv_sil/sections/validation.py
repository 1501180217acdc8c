"""How a config section rejects a value: `require` in its __post_init__ raises FieldError, which
the loader (auv_sil/config.py) turns into a ConfigError naming the file and section."""

from __future__ import annotations


class FieldError(ValueError):
    """Raised by a section's validation; the loader adds the file and section name."""

    def __init__(self, key: str, message: str):
        self.key, self.message = key, message
        super().__init__(f"{key}: {message}")


def require(condition: bool, key: str, message: str) -> None:
    """Reject an impossible value of field `key` in a section's __post_init__."""
    if not condition:
        raise FieldError(key, message)
