"""Strict YAML configuration: one frozen dataclass per section, defaults in `auv_sil.sections`.

A config file is a mapping of section name -> mapping of key -> value. Every key must be a field
of that section's dataclass, every value must have the field's type, and each section's
`__post_init__` rejects impossible values with `require(...)`. Errors name the file and the
dotted key, e.g. ``configs/line.yaml: vehicle.rudder_limit_deg: must be > 0 (got 0)``.

`--set section.key=value` overrides are parsed as YAML scalars and validated the same way.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, Literal, Mapping, get_args, get_origin

import yaml

from auv_sil.sections.validation import FieldError, require  # noqa: F401 (require: re-exported)


class ConfigError(Exception):
    """A configuration problem, with where it is (file and dotted key)."""

    def __init__(self, source: str, key: str | None, message: str):
        self.source, self.key, self.message = source, key, message
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {message}")


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (tuple, list):
        return f"a list of {_type_name(get_args(tp)[0])}"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in get_args(tp))
    if tp is type(None):
        return "null"
    return {float: "a finite number", int: "an integer", str: "a string", bool: "true/false"}.get(
        tp, getattr(tp, "__name__", str(tp))
    )


def _coerce(value: Any, tp: Any) -> Any:
    """Return `value` as type `tp`, or raise TypeError. YAML ints are accepted as floats."""
    origin = get_origin(tp)
    if origin is Literal:
        if value in get_args(tp) and not isinstance(value, bool):
            return value
        raise TypeError
    if origin in (typing.Union, types.UnionType):
        for option in get_args(tp):
            try:
                return _coerce(value, option)
            except TypeError:
                continue
        raise TypeError
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise TypeError
        (item_type, *rest) = get_args(tp)
        return tuple(_coerce(v, item_type) for v in value)
    if tp is type(None):
        if value is None:
            return None
        raise TypeError
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise TypeError
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise TypeError
    if tp is float:  # inf and nan are never a valid setting
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            return float(value)
        raise TypeError
    if tp is str:
        if isinstance(value, str):
            return value
        raise TypeError
    raise TypeError


def build_section(cls: type, values: Mapping[str, Any], source: str, section: str) -> Any:
    """Build one section dataclass from a mapping, strictly."""
    if not isinstance(values, Mapping):
        raise ConfigError(source, section, f"must be a mapping of keys, got {type(values).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in values.items():
        if key not in fields:
            raise ConfigError(
                source, f"{section}.{key}", f"unknown key (known: {', '.join(sorted(fields))})"
            )
        try:
            kwargs[key] = _coerce(value, hints[key])
        except TypeError:
            raise ConfigError(
                source, f"{section}.{key}", f"must be {_type_name(hints[key])}, got {value!r}"
            ) from None
    try:
        return cls(**kwargs)
    except FieldError as err:
        raise ConfigError(source, f"{section}.{err.key}", err.message) from None


def _sections() -> dict[str, type]:
    from auv_sil.sections import SECTIONS

    return SECTIONS


_config_class: type | None = None


def config_class() -> type:
    """The `Config` dataclass: one field per section. Built on first use, because the section
    modules import `require` from this module (an import-time build would be circular)."""
    global _config_class
    if _config_class is None:
        _config_class = dataclasses.make_dataclass(
            "Config",
            [(name, cls, dataclasses.field(default_factory=cls)) for name, cls in _sections().items()],
            frozen=True,
        )
        _config_class.__doc__ = "The whole resolved configuration: one attribute per section."
        _config_class.__module__ = __name__
    return _config_class


def __getattr__(name: str) -> Any:
    if name == "Config":
        return config_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _duplicate_key(node: yaml.Node, path: tuple[str, ...] = ()) -> tuple[str, int] | None:
    """The dotted key set twice in one mapping (PyYAML keeps the last silently), and its line."""
    if isinstance(node, yaml.MappingNode):
        seen = set()
        for key_node, value_node in node.value:
            key = str(key_node.value)
            if key in seen:
                return ".".join(path + (key,)), key_node.start_mark.line + 1
            seen.add(key)
            found = _duplicate_key(value_node, path + (key,))
            if found:
                return found
    return None


def parse_override(text: str) -> tuple[str, str, Any]:
    """Parse `section.key=value` (value as a YAML scalar or list)."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise ConfigError("--set", None, f"expected section.key=value, got {text!r}")
    dotted, raw = text.split("=", 1)
    section, key = dotted.strip().split(".", 1)
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as err:
        raise ConfigError("--set", dotted, f"value is not valid YAML: {err}") from None
    return section, key, value


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()) -> Any:
    """Load a YAML file (or only defaults when `path` is None) and apply `--set` overrides."""
    source = str(path) if path is not None else "<defaults>"
    text = None
    if path is not None:
        try:
            text = Path(path).read_text()
        except FileNotFoundError:
            raise ConfigError(source, None, "file not found") from None
        except OSError as err:
            raise ConfigError(source, None, f"cannot read: {err.strerror}") from None
        except UnicodeDecodeError:
            raise ConfigError(source, None, "not a UTF-8 text file") from None
    return load_config_text(text, source, overrides)


def load_config_text(text: str | None, source: str, overrides: list[str] | tuple[str, ...] = ()) -> Any:
    """`load_config` of YAML text (None: only defaults) that came from `source` (named in errors),
    e.g. the config a policy file carries."""
    data: dict[str, Any] = {}
    if text is not None:
        try:
            duplicate = _duplicate_key(yaml.compose(text, Loader=yaml.SafeLoader))
            loaded = yaml.safe_load(text)
        except yaml.YAMLError as err:
            raise ConfigError(source, None, f"YAML syntax error: {err}") from None
        if duplicate:
            raise ConfigError(source, duplicate[0], f"set twice (again on line {duplicate[1]}): which one is meant?")
        if loaded is None:
            loaded = {}
        if not isinstance(loaded, dict):
            raise ConfigError(source, None, "top level must be a mapping of sections")
        # an empty section (`sim:` with every key commented out) is an empty mapping
        data = {k: {} if v is None else dict(v) if isinstance(v, dict) else v for k, v in loaded.items()}
    sections = _sections()
    for name in data:
        if name not in sections:
            raise ConfigError(source, str(name), f"unknown section (known: {', '.join(sections)})")
    override_source: dict[str, str] = {}
    for text in overrides:
        section, key, value = parse_override(text)
        if section not in sections:
            raise ConfigError("--set", section, f"unknown section (known: {', '.join(sections)})")
        if not isinstance(data.setdefault(section, {}), dict):
            raise ConfigError(source, section, f"must be a mapping of keys, got {type(data[section]).__name__}")
        data[section][key] = value
        override_source[section] = f"{source} with --set"
    built = {
        name: build_section(cls, data.get(name, {}), override_source.get(name, source), name)
        for name, cls in sections.items()
    }
    return config_class()(**_with_preset_state(built))


def _with_preset_state(built: dict[str, Any]) -> dict[str, Any]:
    """The preset-controlled keys outside the agent section, from agent.preset where the config
    leaves them unset: guidance.extended_state (the bridge builds the state) and the simulated
    trainer's rule (the station judges)."""
    from auv_sil.sections.agent import EXTENDED_STATE, TRAINER_PRESETS

    preset = built["agent"].preset
    guidance = built["guidance"]
    if guidance.extended_state is None:
        built["guidance"] = dataclasses.replace(guidance, extended_state=EXTENDED_STATE[preset])
    trainer = built["trainer"]
    unset = {key: value for key, value in TRAINER_PRESETS[preset].items() if getattr(trainer, key) is None}
    if unset:
        built["trainer"] = dataclasses.replace(trainer, **unset)
    return built


def config_to_dict(config: Any) -> dict[str, dict[str, Any]]:
    """The resolved config as plain data (for run directories and YAML dumps)."""

    def plain(v: Any) -> Any:
        return list(v) if isinstance(v, tuple) else v

    return {
        name: {k: plain(v) for k, v in dataclasses.asdict(getattr(config, name)).items()}
        for name in _sections()
    }


def dump_config(config: Any, path: str | Path) -> None:
    Path(path).write_text(yaml.safe_dump(config_to_dict(config), sort_keys=False))
