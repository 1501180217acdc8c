"""A trained policy as one small data file: what `auv-sil export` writes and `auv-sil fly` (and
the Lua script `export --lua` generates) flies, with numpy alone.

The file is a numpy .npz archive read with allow_pickle=False (data, never code): the network's
layers `W0, b0, W1, b1, ...` (float32, W as (in, out): a layer is x @ W + b, ReLU between
layers), and `meta`, UTF-8 JSON bytes:

    format, version        "auv-sil-policy", 1
    task, extended_state   what the state is (autopilot_bridge/features.py: state_names)
    state_names            its components, in order
    input_scale            what the state is multiplied by before the network (or null)
    rudder_actions_deg     the rudder angle of each network output, deg
    greedy_rule            how greedy flights turn its Q-values into a rudder angle
                           (auv_sil/greedy.py: argmax, hysteresis=M or blend=T)
    config                 the resolved config the policy learned with (YAML text): the path,
                           guidance, safety and vehicle settings the state depends on
    provenance             where it came from: source, config_sha256, commit, episode,
                           evaluation (its greedy figures from eval.csv, when there)

Reading is as strict as a checkpoint's: every key, shape, dtype and value is checked, and a
file that is not one says so in one line (PolicyFileError).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from auv_sil.greedy import GreedyRule
from auv_sil.mlp import Params, forward

FORMAT, VERSION = "auv-sil-policy", 2
READABLE_VERSIONS = (1, 2)  # 1: greedy_hysteresis (a margin) where 2 has greedy_rule
MAX_BYTES = 4 << 20
"""A policy file is ~40 KB for 64 x 64; anything this large is not one."""
META_KEYS = {"format", "version", "task", "extended_state", "state_names", "input_scale",
             "rudder_actions_deg", "greedy_rule", "config", "provenance"}
META_KEYS_V1 = META_KEYS - {"greedy_rule"} | {"greedy_hysteresis"}


class PolicyFileError(Exception):
    """Not a policy file, or one that does not fit what it is asked to fly (one line)."""


@dataclass(frozen=True)
class Policy:
    params: Params
    input_scale: np.ndarray | None
    rudder_actions_deg: tuple[float, ...]
    task: str
    extended_state: bool
    state_names: tuple[str, ...]
    config_yaml: str
    provenance: dict[str, Any] = field(default_factory=dict)
    greedy_rule: GreedyRule = GreedyRule()
    """How its greedy flights choose the rudder (the run's agent.greedy_hysteresis or
    agent.greedy_temperature, or the rule its learner chose, agent.greedy_rule_candidates)."""

    @property
    def state_dim(self) -> int:
        return self.params[0][0].shape[0]

    def q_values(self, state: Any) -> np.ndarray:
        x = np.asarray(state, dtype=np.float32)
        return forward(self.params, x if self.input_scale is None else x * self.input_scale)

    def greedy_action(self, state: Any) -> int:
        return int(self.q_values(state).argmax())

    def rudder_rad(self, state: Any) -> float:
        """The rudder angle the plain greedy choice picks in `state`, rad (before the safety limits)."""
        return math.radians(self.rudder_actions_deg[self.greedy_action(state)])

    def pilot(self) -> Callable[[Any], float]:
        """state -> rudder rad for one flight (an episode) by this policy's greedy rule (with
        hysteresis it remembers the action it chose last)."""
        return self.greedy_rule.pilot(self.q_values, self.rudder_actions_deg)


def config_sha256(config_yaml: str) -> str:
    return hashlib.sha256(config_yaml.encode()).hexdigest()


def write(path: Path, policy: Policy) -> int:
    """Write `policy` to `path` (atomically: a temporary file renamed); returns its size."""
    meta = {"format": FORMAT, "version": VERSION, "task": policy.task,
            "extended_state": policy.extended_state, "state_names": list(policy.state_names),
            "input_scale": None if policy.input_scale is None else [float(v) for v in policy.input_scale],
            "rudder_actions_deg": [float(a) for a in policy.rudder_actions_deg],
            "greedy_rule": str(policy.greedy_rule),
            "config": policy.config_yaml, "provenance": policy.provenance}
    arrays: dict[str, np.ndarray] = {"meta": np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8)}
    for i, (W, b) in enumerate(policy.params):
        arrays[f"W{i}"], arrays[f"b{i}"] = np.asarray(W, np.float32), np.asarray(b, np.float32)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buffer.getvalue())
    tmp.replace(path)
    return path.stat().st_size


def read(path: Path) -> Policy:
    """The policy in `path`, checked whole (PolicyFileError names what is wrong)."""
    try:
        data = path.read_bytes() if path.stat().st_size <= MAX_BYTES else None
    except FileNotFoundError:
        raise PolicyFileError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise PolicyFileError(f"{path}: is a directory, not a policy file") from None
    except OSError as err:
        raise PolicyFileError(f"{path}: cannot read: {err.strerror}") from None
    if data is None:
        raise PolicyFileError(f"{path}: larger than {MAX_BYTES >> 20} MiB: not an auv-sil policy file")
    if not data.startswith(b"PK"):  # numpy would try it as a pickle and suggest allow_pickle
        raise PolicyFileError(f"{path}: not an auv-sil policy file (not a numpy .npz archive; "
                              "`auv-sil export` writes one)")
    try:
        archive = np.load(io.BytesIO(data), allow_pickle=False)
        if not isinstance(archive, np.lib.npyio.NpzFile):  # a lone .npy array
            raise ValueError("one array, not an archive")
        with archive:
            arrays = {name: archive[name] for name in archive.files}
    except (ValueError, OSError, zipfile.BadZipFile, EOFError, KeyError) as err:
        why = "it holds pickled objects, a policy file only arrays of numbers" if "pickle" in str(err) else err
        raise PolicyFileError(f"{path}: not an auv-sil policy file (not a numpy archive of arrays: {why})") from None
    return _validated(path, arrays)


def _validated(path: Path, arrays: dict[str, np.ndarray]) -> Policy:
    def bad(what: str) -> PolicyFileError:
        return PolicyFileError(f"{path}: {what}")

    meta_bytes = arrays.pop("meta", None)
    if meta_bytes is None or meta_bytes.dtype != np.uint8 or meta_bytes.ndim != 1:
        raise bad("not an auv-sil policy file (no meta)")
    try:
        meta = json.loads(meta_bytes.tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise bad(f"its meta is not JSON: {err}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise bad("not an auv-sil policy file (meta.format is not auv-sil-policy)")
    if meta.get("version") not in READABLE_VERSIONS:
        raise bad(f"policy file version {meta.get('version')!r}; this auv-sil reads versions "
                  f"{' and '.join(map(str, READABLE_VERSIONS))}")
    keys = META_KEYS if meta["version"] == VERSION else META_KEYS_V1
    if set(meta) != keys:
        missing, extra = sorted(keys - set(meta)), sorted(set(meta) - keys)
        raise bad(f"meta keys wrong (missing: {', '.join(missing) or '-'}; unknown: {', '.join(extra) or '-'})")
    layers = len(arrays) // 2
    if layers < 1 or set(arrays) != {f"{k}{i}" for i in range(layers) for k in "Wb"}:
        raise bad(f"layers must be W0, b0, ..., W{{n}}, b{{n}}; got {', '.join(sorted(arrays))}")
    params: Params = []
    width = None
    for i in range(layers):
        W, b = arrays[f"W{i}"], arrays[f"b{i}"]
        if W.dtype != np.float32 or b.dtype != np.float32 or W.ndim != 2 or b.shape != (W.shape[1],):
            raise bad(f"layer {i}: W must be float32 (in, out) and b float32 (out,); got {W.dtype} {W.shape}, "
                      f"{b.dtype} {b.shape}")
        if width is not None and W.shape[0] != width:
            raise bad(f"layer {i} takes {W.shape[0]} inputs; the layer before gives {width}")
        if not (np.isfinite(W).all() and np.isfinite(b).all()):
            raise bad(f"layer {i} holds non-finite weights")
        width = W.shape[1]
        params.append((W, b))
    names, actions = meta["state_names"], meta["rudder_actions_deg"]
    if not (isinstance(names, list) and all(isinstance(n, str) for n in names) and len(names) == params[0][0].shape[0]):
        raise bad(f"state_names must name the network's {params[0][0].shape[0]} inputs; got {names!r}")
    if not (isinstance(actions, list) and len(actions) == width
            and all(isinstance(a, (int, float)) and math.isfinite(a) for a in actions)):
        raise bad(f"rudder_actions_deg must give the network's {width} outputs an angle each; got {actions!r}")
    scale = meta["input_scale"]
    if scale is not None:
        if not (isinstance(scale, list) and len(scale) == len(names)
                and all(isinstance(v, (int, float)) and math.isfinite(v) for v in scale)):
            raise bad(f"input_scale must be null or one finite number per input; got {scale!r}")
        scale = np.asarray(scale, dtype=np.float32)
    if meta["version"] == 1:
        margin = meta["greedy_hysteresis"]
        if not (isinstance(margin, (int, float)) and not isinstance(margin, bool) and 0 <= margin < 1):
            raise bad(f"greedy_hysteresis must be a number in [0, 1); got {margin!r}")
        rule = GreedyRule(hysteresis=float(margin))
    else:
        try:
            rule = GreedyRule.parse(meta["greedy_rule"]) if isinstance(meta["greedy_rule"], str) else None
        except ValueError as err:
            raise bad(f"greedy_rule: {err}") from None
        if rule is None:
            raise bad(f"greedy_rule must be a string; got {meta['greedy_rule']!r}")
    if not isinstance(meta["task"], str) or not isinstance(meta["extended_state"], bool):
        raise bad("task must be a string and extended_state true or false")
    if not isinstance(meta["config"], str) or not isinstance(meta["provenance"], dict):
        raise bad("config must be YAML text and provenance a mapping")
    return Policy(params, scale, tuple(float(a) for a in actions), meta["task"], meta["extended_state"],
                  tuple(names), meta["config"], meta["provenance"], rule)
