"""Learner checkpoints are data: reading one never runs code.

A checkpoint (a run directory's `checkpoint.pt`, or a file given to `learn --eval`) is a torch
zip file whose pickle holds only tensors, ints, floats, strings, None, lists and dicts:

    magic, version   what the file is ("auv-sil learner checkpoint", this format's number)
    episode, kind    episodes done; the agent (dqne, dqnh, dqnhe)
    config_yaml      the resolved config that wrote it, as YAML text (for people; never parsed)
    agent            DQNAgent.state_dict(): online and target networks, Adam's moments and step
                     count, the replay buffer's rows, id counter and sampling RNG, the
                     exploration RNG, the step and update counters
    credit           HumanCredit's step spans (transition id, start, end vehicle time)
    start_rng        the RNG of the episodes' start poses
    policy           the policy `learn --eval` flies: kept (whether policy selection kept a
                     network), episode (trained up to), network (its weights; the online network
                     when nothing was kept), selection_mean_abs_d_m (its mean |d| from the
                     selection starts, which agent.policy_selection_keep=best compares; None
                     when nothing was kept or in a version 1-2 file), greedy_rule (the rule its
                     learner chose for it, agent.greedy_rule_candidates: 'blend=0.2', ...; ''
                     when none was chosen or in a version 1-3 file: the config's rule)

RNG states are numpy bit_generator states (dicts of ints). Python's `random` and torch's RNG are
not in it: nothing the learner decides after start-up draws from them.

Reading goes in layers, each refusing before the next can do harm: the file's size against what
the configured agent can need (nothing large is allocated for an absurd file); the zip (entries
stored, CRCs right: truncation and flipped bits); the pickle's opcodes, read without running it
(only torch's tensor-rebuild globals may appear); torch.load(weights_only=True); then every key,
type, dtype and shape against the agent built from the config. Any failure is a CheckpointError
naming the file and what is wrong.

A version 1 file (before `policy`) reads as one whose policy is its online network; a version 2
file (before `policy.selection_mean_abs_d_m`) as one whose kept policy's selection |d| is unknown
(the next network that loses no selection start replaces it); a version 3 file (before
`policy.greedy_rule`) as one whose policy flies the config's greedy rule.

Checkpoints written before this format were full pickles ("auv-sil-learner-1"). They are refused;
`auv-sil convert-checkpoint OLD NEW` reads one, allowing only the numpy array globals such a file
uses besides tensors, and writes this format.
"""

from __future__ import annotations

import copy
import io
import os
import pickle
import pickletools
import re
import stat
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import yaml

from auv_sil.config import config_to_dict
from auv_sil.greedy import GreedyRule
from auv_sil.lazy_import import lazy
from learner import torch_file
from learner.dqn import CHECKPOINT_FORMAT, DQNAgent, as_arrays, as_tensors

torch = lazy("torch", globals(), "torch")  # reading: torch.load; writing needs no torch (torch_file)

MAGIC = "auv-sil learner checkpoint"
VERSION = 4
READABLE_VERSIONS = (1, 2, 3, 4)  # 1: no policy (its online network is the policy); 2: no policy selection |d|;
# 3: no chosen greedy rule
LEGACY_FORMAT = "auv-sil-learner-1"  # the full pickles written before VERSION 1
KINDS = ("dqne", "dqnh", "dqnhe")
SLACK_BYTES = 16 << 20  # pickle overhead, config text and credit spans on top of the arrays
MAX_ENTRIES = 10_000  # zip entries: one per tensor, a few hundred in a real checkpoint
MAX_COUNT = 1 << 63  # counters and transition ids are int64 in the replay buffer
MAX_RNG_INT = 1 << 128  # PCG64's state and increment are 128-bit
MAX_CONFIG_CHARS = 1 << 20

# What torch.save's pickle of tensors names (protocol 2: GLOBAL opcodes), and nothing else. Every
# dense storage type is allowed here so that a tensor of the wrong dtype is refused as that.
TENSOR_GLOBALS = frozenset({"torch._utils._rebuild_tensor_v2", "collections.OrderedDict",
                            *(f"torch.{kind}Storage" for kind in ("Float", "Double", "Half", "BFloat16", "Long",
                                                                  "Int", "Short", "Char", "Byte", "Bool"))})
# An old full-pickle checkpoint also holds numpy arrays: convert-checkpoint allows these as well.
NUMPY_GLOBALS = frozenset({"numpy.core.multiarray._reconstruct", "numpy._core.multiarray._reconstruct", "_codecs.encode",
                           "numpy.ndarray", "numpy.dtype"})
STRING_OPS = frozenset({"SHORT_BINUNICODE", "BINUNICODE", "BINUNICODE8", "UNICODE",
                        "SHORT_BINSTRING", "BINSTRING", "STRING"})
NO_PUSH_OPS = frozenset({"MEMOIZE", "PUT", "BINPUT", "LONG_BINPUT", "FRAME", "PROTO", "STOP"})
GET_OPS = frozenset({"GET", "BINGET", "LONG_BINGET"})


class CheckpointError(Exception):
    """A checkpoint that cannot be used: missing, corrupted, not ours, or for another config."""


class Invalid(Exception):
    """What is wrong inside a payload (CheckpointError adds the file)."""


# ------------------------------------------------------------------------------------ writing
def snapshot(config: Any, episode: int, agent: DQNAgent, credit: Any, start_rng: np.random.Generator,
             policy: tuple[int, Any, float | None, str] | None = None) -> dict[str, Any]:
    """Everything a resume needs, as plain data (numpy arrays not yet tensors). `policy`: the
    kept policy's (episode, network, mean |d| from the selection starts, the greedy rule chosen
    for it or ''), or None (the online network is the policy)."""
    state = agent.state_dict()
    if policy is None:
        kept = {"kept": False, "episode": episode, "network": [p.copy() for p in state["q_network"]],
                "selection_mean_abs_d_m": None, "greedy_rule": ""}
    else:
        kept = {"kept": True, "episode": policy[0], "network": [p.copy() for layer in policy[1] for p in layer],
                "selection_mean_abs_d_m": policy[2], "greedy_rule": policy[3]}
    return {"magic": MAGIC, "version": VERSION, "episode": episode, "kind": config.agent.kind,
            "config_yaml": yaml.safe_dump(config_to_dict(config), sort_keys=False),
            "agent": state, "credit": credit.state_dict(),
            "start_rng": copy.deepcopy(start_rng.bit_generator.state), "policy": kept}


def write(path: Path, payload: dict[str, Any]) -> None:
    """Write atomically (temp file, fsync, rename): a crash leaves the previous file intact."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        torch_file.save(payload, tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    directory = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(directory)  # the rename itself survives a power cut
    finally:
        os.close(directory)


# ------------------------------------------------------------------------------------ reading
def read(path: Path, agent: DQNAgent, kind: str | None = None) -> dict[str, Any]:
    """The checkpoint at `path` for `agent` (built from the config, not yet trained), validated,
    numpy arrays in place of tensors; `kind` set: it must be that agent's (a resume)."""
    data = _read_bytes(path, max_bytes(agent))
    names, strings = _pickle_contents(path, _pickle_of(path, data))
    foreign = sorted(set(names) - TENSOR_GLOBALS)
    if foreign:
        if LEGACY_FORMAT in strings:
            raise CheckpointError(
                f"{path}: an old-format auv-sil checkpoint (a full pickle: loading it could run code, so it "
                f"was not loaded); if you trust where it came from, convert it: "
                f"auv-sil convert-checkpoint {path} {path}")
        raise CheckpointError(f"{path}: not an auv-sil checkpoint: its pickle names {foreign[0]} "
                              f"(code, not data; it was not loaded)")
    return _validated(path, _torch_load(path, data), agent, kind)


def max_bytes(agent: DQNAgent) -> int:
    """The largest file a checkpoint for this agent can be: a full replay buffer, both networks
    and Adam's two moments, and slack for the rest."""
    replay = agent.replay
    rows = sum(a.nbytes for a in (replay.states, replay.actions, replay.env_rewards,
                                  replay.human_rewards, replay.next_states, replay.dones, replay.judged))
    return rows + 4 * agent.flat.nbytes + SLACK_BYTES


def _read_bytes(path: Path, limit: int) -> bytes:
    try:
        mode = path.stat().st_mode
        if not stat.S_ISREG(mode):
            raise CheckpointError(f"{path}: is {'a directory' if stat.S_ISDIR(mode) else 'not a regular file'}, "
                                  f"not a checkpoint file")
        with open(path, "rb") as f:
            data = f.read(limit + 1)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint file") from None
    except OSError as err:
        raise CheckpointError(f"{path}: cannot read: {err.strerror}") from None
    if not data:
        raise CheckpointError(f"{path}: empty file, not a checkpoint")
    if len(data) > limit:
        raise CheckpointError(f"{path}: larger than any checkpoint for this config can be "
                              f"({limit} bytes); not read further")
    return data


def _pickle_of(path: Path, data: bytes) -> bytes:
    """The zip's data.pkl, after checking every entry's size and CRC (truncation, bit flips)."""
    if not zipfile.is_zipfile(io.BytesIO(data)) and data[:1] == b"\x80":  # pickle protocol 2+
        raise CheckpointError(f"{path}: a bare Python pickle, not an auv-sil checkpoint (not loaded: "
                              f"loading a pickle can run code)")
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
        entries = archive.infolist()
        if len(entries) > MAX_ENTRIES:
            raise CheckpointError(f"{path}: not an auv-sil checkpoint ({len(entries)} zip entries)")
        for entry in entries:
            if entry.compress_type != zipfile.ZIP_STORED or entry.file_size > len(data):
                raise CheckpointError(f"{path}: not an auv-sil checkpoint (zip entry {entry.filename} is "
                                      f"compressed or larger than the file)")
        damaged = archive.testzip()
        if damaged is not None:
            raise CheckpointError(f"{path}: corrupted: zip entry {damaged} fails its CRC check")
        folders = {e.filename.split("/")[0] for e in entries}
        pickles = [e for e in entries if e.filename.endswith("/data.pkl") and e.filename.count("/") == 1]
        if len(folders) != 1 or len(pickles) != 1:  # torch reads the first folder's data.pkl: the one checked
            raise CheckpointError(f"{path}: not a torch checkpoint (no data.pkl in the zip)")
        return archive.read(pickles[0])
    except CheckpointError:
        raise
    except Exception as err:  # zipfile raises BadZipFile, EOFError, struct.error, zlib.error...
        raise CheckpointError(f"{path}: truncated or corrupted, or not a checkpoint "
                              f"(not a readable zip file: {err})") from None


def _pickle_contents(path: Path, pickled: bytes) -> tuple[list[str], set[str]]:
    """The globals (module.name) a pickle would import and the strings it holds, read from its
    opcodes without running it. A global whose name is built on the stack shows as '?'."""
    names: list[str] = []
    strings: set[str] = set()
    pushed: list[Any] = []  # recent stack pushes: their value if a string, else None
    memo: dict[int, Any] = {}
    try:
        for op, arg, _ in pickletools.genops(pickled):
            name = op.name
            if name in STRING_OPS:
                text = arg if isinstance(arg, str) else str(arg)
                strings.add(text)
                pushed.append(text)
            elif name in ("GLOBAL", "INST"):
                names.append(str(arg).replace(" ", "."))
                pushed.append(None)
            elif name == "STACK_GLOBAL":
                module, attr = (pushed[-2:] if len(pushed) >= 2 else [None, None])
                names.append(f"{module}.{attr}" if isinstance(module, str) and isinstance(attr, str) else "?")
                pushed.append(None)
            elif name.startswith("EXT"):
                names.append(f"copyreg extension {arg}")
                pushed.append(None)
            elif name == "MEMOIZE":
                memo[len(memo)] = pushed[-1] if pushed else None
            elif name in ("PUT", "BINPUT", "LONG_BINPUT"):
                memo[int(arg)] = pushed[-1] if pushed else None
            elif name in GET_OPS:
                pushed.append(memo.get(int(arg)))
            elif name not in NO_PUSH_OPS:
                pushed.append(None)
            del pushed[:-2]
    except Exception as err:  # genops raises ValueError and others on a malformed pickle
        raise CheckpointError(f"{path}: corrupted, or not a checkpoint (its pickle is malformed: {err})") from None
    return names, strings


def _torch_load(path: Path, data: bytes, extra_globals: Iterable[Any] = ()) -> Any:
    try:
        with warnings.catch_warnings(), torch.serialization.safe_globals(list(extra_globals)):
            warnings.simplefilter("ignore")  # a refusal is one line, not a warning too
            return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:  # weights_only's refusal: keep its reason, not its advice
        reason = re.search(r"WeightsUnpickler error:\s*(.+?)\s*(\n\n|$)", str(err), re.DOTALL)
        raise CheckpointError(f"{path}: not an auv-sil checkpoint (torch's data-only reader refused it: "
                              f"{_one_line(reason.group(1) if reason else str(err))})") from None
    except Exception as err:  # garbage that got this far raises anything
        raise CheckpointError(f"{path}: not a readable checkpoint ({_one_line(str(err)) or type(err).__name__})") from None


def _one_line(text: str) -> str:
    text = " ".join(text.split())
    return text if len(text) <= 160 else text[:157] + "..."


# ------------------------------------------------------------------------------------ validation
def _validated(path: Path, payload: Any, agent: DQNAgent, kind: str | None) -> dict[str, Any]:
    try:
        if not isinstance(payload, dict) or payload.get("magic") != MAGIC:
            raise Invalid("not an auv-sil checkpoint (no auv-sil magic)")
        if payload.get("version") not in READABLE_VERSIONS:
            raise Invalid(f"checkpoint format {payload.get('version')!r}, this auv-sil reads "
                          f"{' and '.join(map(str, READABLE_VERSIONS))}")
        _check_network_fits(payload, agent)
        if payload["version"] == 1 and "policy" not in payload:  # before policy selection
            payload = {**payload, "version": 2, "policy": {
                "kept": False, "episode": payload.get("episode"), "network": list(_at(payload, "agent.q_network"))}}
        if payload["version"] == 2 and isinstance(payload.get("policy"), dict):  # before policy_selection_keep
            payload = {**payload, "version": 3,
                       "policy": {**payload["policy"], "selection_mean_abs_d_m": None}}
        if payload["version"] == 3 and isinstance(payload.get("policy"), dict):  # before greedy_rule_candidates
            payload = {**payload, "version": VERSION, "policy": {**payload["policy"], "greedy_rule": ""}}
        _check(payload, payload_spec(agent, _replay_rows(payload, agent)), "")
        if kind is not None and payload["kind"] != kind:
            raise Invalid(f"made for agent {payload['kind']}, this run is {kind}")
        for where in ("start_rng", "agent.rng_state", "agent.replay.rng_state"):
            _check_rng(_at(payload, where), agent, where)
    except Invalid as err:
        raise CheckpointError(f"{path}: {err}") from None
    return as_arrays(payload)


def _check_network_fits(payload: dict[str, Any], agent: DQNAgent) -> None:
    """The clearest message for the commonest mistake: a checkpoint of another network size."""
    stored = _at(payload, "agent.q_network")
    if not isinstance(stored, list) or not all(type(t) is torch.Tensor for t in stored):
        raise Invalid("agent.q_network: must be a list of tensors")
    wanted = [p.shape for layer in agent.params for p in layer]
    shapes = [tuple(t.shape) for t in stored]
    if shapes != wanted:
        raise Invalid(f"made for the network {_sizes(shapes)}, this config's is {_sizes(wanted)} "
                      f"(state dim, agent.hidden_sizes, actions): use the config it was trained with")


def _sizes(shapes: list[tuple[int, ...]]) -> str:
    weights = [s for s in shapes if len(s) == 2]
    return "-".join(str(n) for n in [weights[0][0], *(s[1] for s in weights)]) if weights else str(shapes)


def _replay_rows(payload: dict[str, Any], agent: DQNAgent) -> int:
    next_id = _at(payload, "agent.replay.next_id")
    Count().check(next_id, "agent.replay.next_id")
    return min(next_id, agent.replay.capacity)


def _at(payload: Any, where: str) -> Any:
    value = payload
    for key in where.split("."):
        if not isinstance(value, dict) or key not in value:
            raise Invalid(f"{where}: missing")
        value = value[key]
    return value


def _check_rng(state: Any, agent: DQNAgent, where: str) -> None:
    """numpy's own setter decides whether a bit generator state is one (on a scratch generator)."""
    scratch = type(agent.rng.bit_generator)()
    try:
        scratch.state = copy.deepcopy(state)
    except Exception as err:
        raise Invalid(f"{where}: not a {type(scratch).__name__} state ({err})") from None


@dataclass(frozen=True)
class Equal:
    value: Any

    def check(self, value: Any, where: str) -> None:
        if type(value) is not type(self.value) or value != self.value:
            raise Invalid(f"{where}: {_brief(value)}, this config needs {self.value!r}")


@dataclass(frozen=True)
class Count:
    """An int in [0, limit): counters, ids, RNG words."""
    limit: int = MAX_COUNT

    def check(self, value: Any, where: str) -> None:
        if type(value) is not int or not 0 <= value < self.limit:
            raise Invalid(f"{where}: must be an int in [0, {self.limit}), got {_brief(value)}")


@dataclass(frozen=True)
class Flag:
    def check(self, value: Any, where: str) -> None:
        if type(value) is not bool:
            raise Invalid(f"{where}: must be true or false, got {_brief(value)}")


@dataclass(frozen=True)
class Number:
    optional: bool = False

    def check(self, value: Any, where: str) -> None:
        if not (type(value) is float or (self.optional and value is None)):
            raise Invalid(f"{where}: must be a float{' or None' if self.optional else ''}, got {_brief(value)}")


@dataclass(frozen=True)
class Text:
    choices: tuple[str, ...] = ()

    def check(self, value: Any, where: str) -> None:
        if type(value) is not str or len(value) > MAX_CONFIG_CHARS or (self.choices and value not in self.choices):
            raise Invalid(f"{where}: must be {'one of ' + ', '.join(self.choices) if self.choices else 'text'}, "
                          f"got {_brief(value)}")


@dataclass(frozen=True)
class Rule:
    """A greedy rule as auv_sil.greedy.GreedyRule writes it, or '' (none chosen)."""

    def check(self, value: Any, where: str) -> None:
        if type(value) is not str or len(value) > 64:
            raise Invalid(f"{where}: must be a greedy rule (text), got {_brief(value)}")
        if value:
            try:
                GreedyRule.parse(value)
            except ValueError as err:
                raise Invalid(f"{where}: {err}") from None


@dataclass(frozen=True)
class Tensor:
    dtype: np.dtype
    shape: tuple[int, ...]

    def check(self, value: Any, where: str) -> None:
        if type(value) is not torch.Tensor:
            raise Invalid(f"{where}: must be a tensor, got {_brief(value)}")
        wanted = torch.from_numpy(np.empty(0, self.dtype)).dtype
        if value.layout != torch.strided or value.device.type != "cpu" or value.requires_grad:
            raise Invalid(f"{where}: must be a plain dense CPU tensor")
        if value.dtype != wanted:
            raise Invalid(f"{where}: dtype {value.dtype}, must be {wanted}")
        if tuple(value.shape) != self.shape:
            raise Invalid(f"{where}: shape {tuple(value.shape)}, this config needs {self.shape}")


@dataclass(frozen=True)
class MayBeMissing:
    """A key that checkpoints written before it existed do not have (the reader fills it in)."""
    item: Any

    def check(self, value: Any, where: str) -> None:
        _check(value, self.item, where)


@dataclass(frozen=True)
class ListOf:
    """A list (or tuple) of up to `limit` items, each matching `item`."""
    item: Any
    limit: int

    def check(self, value: Any, where: str) -> None:
        if not isinstance(value, (list, tuple)) or len(value) > self.limit:
            raise Invalid(f"{where}: must be a list of at most {self.limit} items, got {_brief(value)}")
        for i, item in enumerate(value):
            _check(item, self.item, f"{where}[{i}]")


def _brief(value: Any) -> str:
    if type(value) is int and value.bit_length() > 64:  # repr of a huge int is slow, then refused
        return f"an int of {value.bit_length()} bits"
    text = repr(value) if isinstance(value, (int, float, str, type(None))) else type(value).__name__
    return text if len(text) <= 40 else text[:37] + "..."


def _check(value: Any, spec: Any, where: str) -> None:
    """`value` against `spec`: a dict of specs (exactly these keys), a list of specs (exactly
    these items, in order), or a leaf with a `check` method."""
    if isinstance(spec, dict):
        if type(value) is not dict:
            raise Invalid(f"{where or 'checkpoint'}: must be a dict, got {_brief(value)}")
        keys = [k for k in value if type(k) is not str or k not in spec]
        if keys:
            raise Invalid(f"{where or 'checkpoint'}: unexpected key {_brief(keys[0])}")
        for key, item in spec.items():
            inner = f"{where}.{key}" if where else key
            if key not in value:
                if isinstance(item, MayBeMissing):
                    continue
                raise Invalid(f"{inner}: missing")
            _check(value[key], item, inner)
    elif isinstance(spec, list):
        if not isinstance(value, (list, tuple)) or len(value) != len(spec):
            raise Invalid(f"{where}: must be a list of {len(spec)} items, got {_brief(value)}")
        for i, (item, item_spec) in enumerate(zip(value, spec)):
            _check(item, item_spec, f"{where}[{i}]")
    else:
        spec.check(value, where)


def payload_spec(agent: DQNAgent, replay_rows: int) -> dict[str, Any]:
    """What a checkpoint for `agent` holds, down to each tensor's dtype and shape: the networks'
    and moments' shapes are the configured network's, the replay buffer's rows `replay_rows`."""
    network = [Tensor(p.dtype, p.shape) for layer in agent.params for p in layer]
    replay = agent.replay
    columns = {name: Tensor(column.dtype, (replay_rows, *column.shape[1:]))
               for name, column in (("states", replay.states), ("actions", replay.actions),
                                    ("env_rewards", replay.env_rewards), ("human_rewards", replay.human_rewards),
                                    ("next_states", replay.next_states), ("dones", replay.dones))}
    # which transitions a verdict reached: not in checkpoints from before DQNH learned from those alone
    columns["judged"] = MayBeMissing(Tensor(replay.judged.dtype, (replay_rows,)))
    rng = _rng_spec(agent.rng.bit_generator.state)
    return {
        "magic": Equal(MAGIC), "version": Equal(VERSION), "episode": Count(), "kind": Text(KINDS),
        "config_yaml": Text(),
        "agent": {
            "format": Equal(CHECKPOINT_FORMAT), "state_dim": Equal(agent.state_dim),
            "n_actions": Equal(agent.n_actions), "q_network": network, "target_network": network,
            "optimizer": {"step_count": Count(), "first_moment": network, "second_moment": network},
            "replay": {"capacity": Equal(replay.capacity), "state_dim": Equal(replay.state_dim),
                       "next_id": Count(), **columns, "rng_state": rng},
            "rng_state": rng, "steps": Count(), "updates": Count(), "last_q_mean": Number(optional=True),
        },
        "credit": {"spans": ListOf([Count(), Number(), Number()], limit=SLACK_BYTES // 32)},
        "start_rng": rng,
        "policy": {"kept": Flag(), "episode": Count(), "network": network,
                   "selection_mean_abs_d_m": Number(optional=True), "greedy_rule": Rule()},
    }


def _rng_spec(state: Any) -> Any:
    """A bit generator state's shape (its name fixed, its words any int), from a live one."""
    if isinstance(state, dict):
        return {key: _rng_spec(value) for key, value in state.items()}
    if isinstance(state, str):
        return Equal(state)
    return Count(MAX_RNG_INT)


# ------------------------------------------------------------------------------------ old format
def convert(old: Path, new: Path, config: Any, agent: DQNAgent) -> dict[str, Any]:
    """Rewrite an old full-pickle checkpoint in this format. The pickle is read with only the
    globals of tensors and numpy arrays allowed: anything else in it is refused, not run."""
    data = _read_bytes(old, max_bytes(agent))
    names, _ = _pickle_contents(old, _pickle_of(old, data))
    foreign = sorted(set(names) - TENSOR_GLOBALS - NUMPY_GLOBALS)
    if foreign:
        raise CheckpointError(f"{old}: not an auv-sil checkpoint of the old format: its pickle names "
                              f"{foreign[0]} (code, not data; it was not loaded)")
    legacy = _torch_load(old, data, _numpy_array_globals())
    if isinstance(legacy, dict) and legacy.get("magic") == MAGIC:
        raise CheckpointError(f"{old}: already in the current checkpoint format; nothing to convert")
    if not isinstance(legacy, dict) or legacy.get("format") != LEGACY_FORMAT:
        raise CheckpointError(f"{old}: not an old-format auv-sil checkpoint (no '{LEGACY_FORMAT}' format tag)")
    payload = {"magic": MAGIC, "version": 1, "episode": legacy.get("episode"), "kind": legacy.get("kind"),
               "config_yaml": yaml.safe_dump(config_to_dict(config), sort_keys=False),
               "agent": legacy.get("agent"), "credit": legacy.get("credit"),
               "start_rng": legacy.get("start_rng")}
    payload = _validated(old, as_tensors(payload), agent, None)  # as version 1: the online network is the policy
    write(new, payload)
    read(new, agent)  # what was written is what `learn` will read
    return {"command": "convert-checkpoint", "old": str(old), "new": str(new),
            "episode": payload["episode"], "kind": payload["kind"]}


def _numpy_array_globals() -> list[Any]:
    try:
        from numpy._core.multiarray import _reconstruct
    except ImportError:  # numpy < 2
        from numpy.core.multiarray import _reconstruct  # type: ignore[no-redef]
    return [_reconstruct, np.ndarray, np.dtype, *{type(np.dtype(t)) for t in (np.float32, np.float64, np.int64, np.bool_)}]
