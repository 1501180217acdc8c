"""A module imported where it is first used, not where it is named.

rerun's SDK takes ~0.2 s of CPU to import, and every process of a run imports the recorder, which
imports it: with recording off (every experiment run) that is three imports per run for nothing.
`lazy(name, namespace, alias)` puts a stand-in at `namespace[alias]` that imports the module on
its first attribute access and then replaces itself there, so later uses read the module itself
at no cost."""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import Any


class _Deferred:
    def __init__(self, name: str, namespace: dict[str, Any], alias: str):
        self._name, self._namespace, self._alias = name, namespace, alias

    def __getattr__(self, attr: str) -> Any:
        module = importlib.import_module(self._name)
        self._namespace[self._alias] = module
        return getattr(module, attr)


def lazy(name: str, namespace: dict[str, Any], alias: str) -> ModuleType:
    """A stand-in for module `name` bound to `alias` in `namespace` (a module's globals())."""
    return _Deferred(name, namespace, alias)  # type: ignore[return-value]
