"""Hostile and broken checkpoints through the real CLI: `auv-sil learn --eval FILE` and
`auv-sil learn --resume DIR` refuse each with exit 2 and one line naming the file, run no code
(the marker file a hostile pickle would touch stays absent) and leave the run directory as it
was; `auv-sil convert-checkpoint` turns an old full-pickle checkpoint into data."""

from __future__ import annotations

import importlib
import json
import os
import pickle
import shutil
import struct
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from auv_sil.config import load_config
from conftest import free_udp_port
from learner import checkpoint
from learner.credit import HumanCredit
from learner.training import new_agent
from test_learner import learn, start_sim, summary_of


class Calls:
    """Unpickling this calls fn(*args): what a hostile checkpoint does."""

    def __init__(self, fn, *args):
        self.fn, self.args = fn, args

    def __reduce__(self):
        return self.fn, self.args


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A real run directory after one DQNE episode against the simulator, and the simulator's
    port (for the evaluations that must succeed)."""
    root = tmp_path_factory.mktemp("trained")
    port = free_udp_port()
    sim = start_sim(root, port)
    run_dir = root / "run"
    try:
        summary_of(learn(root, port, "--agent", "dqne", "--episodes", "1", "--run-dir", str(run_dir)))
        yield run_dir, port
    finally:
        sim.stop()


def config_of(run_dir: Path, *overrides: str):
    return load_config(str(run_dir / "config.yaml"), list(overrides))


def write_with_pickle(good: Path, dest: Path, pickled: bytes) -> None:
    """`good`'s zip with its data.pkl replaced: a torch file whose pickle we wrote by hand."""
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(dest, "w", zipfile.ZIP_STORED) as out:
        for entry in src.infolist():
            out.writestr(entry.filename, pickled if entry.filename.endswith("/data.pkl") else src.read(entry))


def tampered(good: Path, dest: Path, change) -> None:
    """`good` read as data, changed by `change(payload)`, written again as tensors."""
    payload = torch.load(good, weights_only=True)
    change(payload)
    torch.save(payload, dest)


def legacy_payload(good: Path, run_dir: Path) -> dict:
    """What the learner wrote before checkpoints were data: the same state, numpy arrays, one pickle."""
    payload = checkpoint.read(good, new_agent(config_of(run_dir)))
    return {"format": checkpoint.LEGACY_FORMAT, "episode": payload["episode"], "agent": payload["agent"],
            "credit": {"spans": [tuple(s) for s in payload["credit"]["spans"]]},
            "start_rng": payload["start_rng"], "state_dim": payload["agent"]["state_dim"], "kind": payload["kind"]}


def other_network(run_dir: Path, *overrides: str):
    """A genuine checkpoint of an agent with another network (another config)."""
    def make(good: Path, dest: Path, marker: Path) -> None:
        config = config_of(run_dir, *overrides)
        checkpoint.write(dest, checkpoint.snapshot(config, 1, new_agent(config), HumanCredit(),
                                                   np.random.default_rng(0)))
    return make


MARKER_MODULE = "hostile_marker_module"


def hostile_import(good: Path, dest: Path, marker: Path, via_importlib: bool = False) -> None:
    """A pickle importing a module (beside the marker: the command's working directory) whose
    import touches the marker: by naming one of its globals, or through importlib."""
    (marker.parent / f"{MARKER_MODULE}.py").write_text(f"import pathlib\npathlib.Path({str(marker)!r}).touch()\nthing = 1\n")
    if via_importlib:
        torch.save(Calls(importlib.import_module, MARKER_MODULE), dest)
    else:
        write_with_pickle(good, dest, b"\x80\x02c" + MARKER_MODULE.encode() + b"\nthing\n.")


CODE = {  # name -> writes a checkpoint whose unpickling would touch `marker`
    "os_system": lambda good, dest, marker: torch.save(
        {"magic": checkpoint.MAGIC, "x": Calls(os.system, f"touch '{marker}'")}, dest),
    "builtins_eval": lambda good, dest, marker: torch.save(
        {"x": Calls(eval, f"__import__('pathlib').Path({str(marker)!r}).touch()")}, dest),
    "subprocess": lambda good, dest, marker: torch.save(
        [Calls(subprocess.call, ["touch", str(marker)])], dest),
    "importlib": lambda good, dest, marker: hostile_import(good, dest, marker, via_importlib=True),
    "import_global": hostile_import,
    "protocol_4_in_zip": lambda good, dest, marker: write_with_pickle(
        good, dest, pickle.dumps(Calls(os.system, f"touch '{marker}'"), protocol=4)),
    "bare_pickle": lambda good, dest, marker: dest.write_bytes(
        pickle.dumps(Calls(os.system, f"touch '{marker}'"))),
    "old_format_tag_with_eval": lambda good, dest, marker: torch.save(
        {"format": checkpoint.LEGACY_FORMAT, "x": Calls(eval, f"open({str(marker)!r}, 'w')")}, dest),
}


def flip_bit(pick):
    """Flip one bit in the middle of a zip entry's data (`pick` chooses the entry): a bit flip in
    torch's alignment padding would change nothing read, so aim at what is read."""
    def make(good: Path, dest: Path, marker: Path) -> None:
        data = bytearray(good.read_bytes())
        with zipfile.ZipFile(good) as archive:
            entry = pick(archive.infolist())
        name_len, extra_len = struct.unpack_from("<HH", data, entry.header_offset + 26)
        data[entry.header_offset + 30 + name_len + extra_len + entry.file_size // 2] ^= 0x04
        dest.write_bytes(bytes(data))
    return make


def stride_zero(where: str, shape: tuple[int, ...]):
    """A tensor claiming an absurd shape over one float of storage (stride 0: no allocation),
    at `where` ("agent.q_network.0": keys, list indices)."""
    def change(payload: dict) -> None:
        *path, last = where.split(".")
        holder = payload
        for key in path:
            holder = holder[int(key)] if isinstance(holder, list) else holder[key]
        holder[int(last) if isinstance(holder, list) else last] = torch.zeros(1).as_strided(shape, (0,) * len(shape))
    return lambda good, dest, marker: tampered(good, dest, change)


def sparse_huge(good: Path, dest: Path, marker: Path) -> None:
    with open(dest, "wb") as f:
        f.truncate(1 << 30)  # 1 GiB of holes: larger than any checkpoint, nothing on disk


def counter(value: int):
    return lambda good, dest, marker: tampered(
        good, dest, lambda payload: payload["agent"]["replay"].__setitem__("next_id", value))


BROKEN = {  # name -> (writes the file, words the one-line refusal must contain)
    "truncated": (lambda good, dest, marker: dest.write_bytes(good.read_bytes()[: good.stat().st_size // 2]),
                  "truncated"),
    "bit_flip_in_a_tensor": (flip_bit(lambda entries: max(entries, key=lambda e: e.file_size)), "CRC"),
    "bit_flip_in_the_pickle": (flip_bit(lambda entries: next(e for e in entries if e.filename.endswith("data.pkl"))),
                               "CRC"),
    "empty": (lambda good, dest, marker: dest.write_bytes(b""), "empty"),
    "directory": (lambda good, dest, marker: dest.mkdir(), "directory"),
    "missing": (lambda good, dest, marker: None, "no such"),
    "another_projects_state_dict": (lambda good, dest, marker: torch.save(torch.nn.Linear(2, 3).state_dict(), dest),
                                    "not an auv-sil checkpoint"),
    "another_projects_module": (lambda good, dest, marker: torch.save(torch.nn.Linear(2, 3), dest),
                                "not an auv-sil checkpoint"),
    "absurd_network_shape": (stride_zero("agent.q_network.0", (1 << 40, 64)), "network"),
    "absurd_replay_rows": (stride_zero("agent.replay.states", (1 << 40, 2)), "agent.replay.states"),
    "absurd_counter": (counter(1 << 70), "agent.replay.next_id"),
    "absurd_file_size": (sparse_huge, "larger than any checkpoint"),
    "wrong_dtype": (lambda good, dest, marker: tampered(good, dest, lambda p: p["agent"]["q_network"].__setitem__(
        1, p["agent"]["q_network"][1].double())), "dtype"),
    "missing_key": (lambda good, dest, marker: tampered(good, dest, lambda p: p["agent"].pop("optimizer")),
                    "agent.optimizer: missing"),
    "policy_of_another_shape": (lambda good, dest, marker: tampered(good, dest, lambda p: p["policy"]["network"].__setitem__(
        0, torch.zeros(3, 3))), "policy.network"),
}


def make_case(trained, tmp_path: Path, build, mode: str) -> tuple[Path, Path, list[str]]:
    """The hostile file in place for `mode` ('eval': a file; 'resume': a run directory's
    checkpoint.pt); the marker path and the learn arguments that read it."""
    run_dir, _ = trained
    marker = tmp_path / "MARKER"
    if mode == "eval":
        target = tmp_path / "given.pt"
        args = ["--eval", str(target)]
    else:
        shutil.copytree(run_dir, tmp_path / "run")
        target = tmp_path / "run" / "checkpoint.pt"
        target.unlink()
        args = ["--resume", str(tmp_path / "run")]
    build(run_dir / "checkpoint.pt", target, marker)
    return target, marker, args


def tree(directory: Path) -> dict[str, bytes | None]:
    return {str(p.relative_to(directory)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(directory.rglob("*"))}


def refused(tmp_path: Path, args: list[str], target: Path) -> str:
    """Run learn (no simulator listening: a refusal must come before any connection); the line."""
    done = learn(tmp_path, free_udp_port(), "--episodes", "3", *args, timeout=120)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stderr[-2000:]
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr[-2000:]
    assert str(target) in lines[0]
    return lines[0]


# Through the command line: a few files in the quick set, every file in the slow set (each run is a
# process start, ~5 s of CPU, mostly imports); every file through the reader itself below.
QUICK_CODE = {"os_system", "importlib", "protocol_4_in_zip"}  # eval, resume, resume
QUICK_BROKEN = {"truncated", "directory", "absurd_replay_rows"}


@pytest.mark.parametrize("name", list(CODE))
def test_every_hostile_pickle_is_refused_by_the_reader_without_running_code(trained, tmp_path, name):
    """The reader both commands use: what `learn --eval` / `--resume` call before anything else."""
    run_dir, _ = trained
    target, marker = tmp_path / "given.pt", tmp_path / "MARKER"
    CODE[name](run_dir / "checkpoint.pt", target, marker)
    with pytest.raises(checkpoint.CheckpointError):
        checkpoint.read(target, new_agent(config_of(run_dir)))
    assert not marker.exists(), f"{name}: the checkpoint ran code"


@pytest.mark.parametrize("name", [n for n in BROKEN if n != "missing"])
def test_every_broken_checkpoint_is_refused_by_the_reader_naming_the_problem(trained, tmp_path, name):
    run_dir, _ = trained
    build, words = BROKEN[name]
    target = tmp_path / "given.pt"
    build(run_dir / "checkpoint.pt", target, tmp_path / "MARKER")
    with pytest.raises(checkpoint.CheckpointError, match=words):
        checkpoint.read(target, new_agent(config_of(run_dir)))


def _modes(names, quick):
    for i, name in enumerate(names):
        first = ("eval", "resume")[i % 2]
        for mode in ("eval", "resume"):
            slow = mode != first or name not in quick
            yield pytest.param(name, mode, marks=[pytest.mark.slow] if slow else [], id=f"{name}-{mode}")


@pytest.mark.parametrize("name, mode", list(_modes(CODE, quick=QUICK_CODE)))
def test_a_hostile_pickle_runs_no_code_and_is_refused(trained, tmp_path, name, mode):
    target, marker, args = make_case(trained, tmp_path, CODE[name], mode)
    before = tree(tmp_path / "run") if mode == "resume" else None
    line = refused(tmp_path, args, target)
    assert not marker.exists(), f"{name}: the checkpoint ran code"
    assert "not loaded" in line or "not an auv-sil checkpoint" in line or "convert-checkpoint" in line
    if before is not None:
        assert tree(tmp_path / "run") == before


@pytest.mark.parametrize("name, mode", list(_modes(BROKEN, quick=QUICK_BROKEN)))
def test_a_broken_checkpoint_is_refused_in_one_line_and_the_run_directory_kept(trained, tmp_path, name, mode):
    build, words = BROKEN[name]
    target, marker, args = make_case(trained, tmp_path, build, mode)
    before = tree(tmp_path / "run") if mode == "resume" else None
    line = refused(tmp_path, args, target)
    assert words in line, line
    if before is not None:
        assert tree(tmp_path / "run") == before


@pytest.mark.parametrize("overrides, mode", [
    (("agent.hidden_sizes=[32]",), "resume"),
    pytest.param(("agent.rudder_actions_deg=[-10,0,10]",), "eval", marks=pytest.mark.slow),
    pytest.param(("agent.hidden_sizes=[64,64,64]",), "resume", marks=pytest.mark.slow),
])
def test_a_checkpoint_of_another_network_size_is_refused_naming_both(trained, tmp_path, overrides, mode):
    target, _, args = make_case(trained, tmp_path, other_network(trained[0], *overrides), mode)
    line = refused(tmp_path, args, target)
    assert "made for the network" in line and "this config's is 4-64-64-7" in line, line  # d, c, yaw rate, rudder


def test_the_hostile_files_would_run_code_if_unpickled(trained, tmp_path):
    """The suite's pickles are live: torch.load(weights_only=False), the old reader, runs them."""
    markers = {}
    for name, build in CODE.items():
        (tmp_path / name).mkdir()
        markers[name] = tmp_path / name / "MARKER"
        build(trained[0] / "checkpoint.pt", tmp_path / name / "given.pt", markers[name])
    script = ("import os, pickle, sys, torch\n"
              "for d in sys.argv[1:]:\n"
              f"    os.chdir(d); sys.path.insert(0, d); sys.modules.pop({MARKER_MODULE!r}, None)\n"
              "    try:\n"
              "        torch.load('given.pt', weights_only=False)\n"
              "    except Exception:\n"
              "        pickle.loads(open('given.pt', 'rb').read())\n")
    subprocess.run([sys.executable, "-c", script, *(str(tmp_path / n) for n in CODE)], capture_output=True, timeout=120)
    assert [n for n, m in markers.items() if not m.exists()] == []


def test_an_old_checkpoint_is_refused_then_converted_on_request(trained, tmp_path):
    run_dir, port = trained
    old = tmp_path / "old.pt"
    torch.save(legacy_payload(run_dir / "checkpoint.pt", run_dir), old)
    line = refused(tmp_path, ["--eval", str(old)], old)
    assert f"auv-sil convert-checkpoint {old} {old}" in line

    new = tmp_path / "new.pt"
    done = subprocess.run([sys.executable, "-m", "auv_sil", "convert-checkpoint", "--config", str(run_dir / "config.yaml"),
                           str(old), str(new)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads(done.stdout.strip().splitlines()[-1])["new"] == str(new)
    assert "pickle" in done.stderr  # the user is told what is being read

    agent = new_agent(config_of(run_dir))
    original, converted = checkpoint.read(run_dir / "checkpoint.pt", agent), checkpoint.read(new, agent)
    assert _flat(converted) == _flat(original)
    out = summary_of(learn(tmp_path, port, "--eval", str(new), "--episodes", "1"))
    assert out["command"] == "learn --eval" and len(out["per_episode"]) == 1


def test_a_version_1_checkpoint_reads_with_its_online_network_as_the_policy(trained, tmp_path):
    run_dir, _ = trained
    v1 = tmp_path / "v1.pt"

    def as_version_1(payload: dict) -> None:  # what auv-sil wrote before policy selection
        payload.pop("policy")
        payload["version"] = 1
    tampered(run_dir / "checkpoint.pt", v1, as_version_1)
    payload = checkpoint.read(v1, new_agent(config_of(run_dir)))
    assert payload["version"] == checkpoint.VERSION
    assert payload["policy"]["kept"] is False and payload["policy"]["episode"] == payload["episode"]
    assert all(np.array_equal(a, b) for a, b in zip(payload["policy"]["network"], payload["agent"]["q_network"], strict=True))


def test_a_version_2_checkpoint_reads_with_its_kept_policys_selection_score_unknown(trained, tmp_path):
    run_dir, _ = trained
    v2 = tmp_path / "v2.pt"

    def as_version_2(payload: dict) -> None:  # what auv-sil wrote before policy_selection_keep
        payload["policy"].pop("selection_mean_abs_d_m")
        payload["version"] = 2
    tampered(run_dir / "checkpoint.pt", v2, as_version_2)
    payload = checkpoint.read(v2, new_agent(config_of(run_dir)))
    assert payload["version"] == checkpoint.VERSION and payload["policy"]["selection_mean_abs_d_m"] is None


def test_convert_checkpoint_refuses_a_hostile_old_format_file(trained, tmp_path):
    old, marker = tmp_path / "old.pt", tmp_path / "MARKER"
    CODE["old_format_tag_with_eval"](None, old, marker)
    done = subprocess.run([sys.executable, "-m", "auv_sil", "convert-checkpoint", "--config",
                           str(trained[0] / "config.yaml"), str(old), str(tmp_path / "new.pt")],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert "__builtin__.eval" in done.stderr.strip().splitlines()[-1] and "not loaded" in done.stderr
    assert not marker.exists() and not (tmp_path / "new.pt").exists()


def _flat(payload, where=""):
    """A payload as (path, value) pairs, arrays as bytes + dtype + shape: exact comparison."""
    if isinstance(payload, dict):
        return [item for k in sorted(payload) if k != "config_yaml" for item in _flat(payload[k], f"{where}.{k}")]
    if isinstance(payload, (list, tuple)):
        return [item for i, v in enumerate(payload) for item in _flat(v, f"{where}[{i}]")]
    if isinstance(payload, np.ndarray):
        return [(where, payload.dtype.str, payload.shape, payload.tobytes())]
    return [(where, payload)]


def test_a_checkpoint_written_before_the_replay_remembered_judged_steps_still_resumes(trained, tmp_path):
    run_dir, port = trained
    resumed = tmp_path / "run"
    shutil.copytree(run_dir, resumed)
    payload = torch.load(resumed / "checkpoint.pt", weights_only=True)
    del payload["agent"]["replay"]["judged"]  # what checkpoints held until the column was added
    torch.save(payload, resumed / "checkpoint.pt")
    out = summary_of(learn(tmp_path, port, "--episodes", "2", "--resume", str(resumed), "--set", "episode.max_steps=5"))
    assert out["episodes_done"] == 2
    agent = new_agent(config_of(resumed))
    assert "judged" in checkpoint.read(resumed / "checkpoint.pt", agent)["agent"]["replay"]  # written back with it
