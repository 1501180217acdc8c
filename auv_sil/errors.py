"""Errors every command shares, on the ground floor so every part can raise them."""

from __future__ import annotations

from typing import Any


class RuntimeFailure(RuntimeError):
    """A runtime failure the user can act on (a vehicle that refuses, a link that is gone): the
    command line prints its one-line message, no traceback, and exits 1. `summary`, when given,
    is the command's JSON summary of what it finished before it failed (printed all the same)."""

    def __init__(self, message: str, summary: dict[str, Any] | None = None):
        super().__init__(message)
        self.summary = summary
