"""A corpus of bad config files (tests/bad_configs/), each run through the real command line.

Every file must be refused before anything starts: exit code 2, one error line that names the file
and the key (the first line of each file says which: `# expect: section.key`, or `-` for errors
of the file as a whole), and no traceback. Files alternate between `auv-sil sim` and
`auv-sil follow`.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from conftest import free_udp_port

CORPUS = Path(__file__).resolve().parent / "bad_configs"
FILES = sorted(CORPUS.glob("*.yaml"))


def expected_key(path: Path) -> str | None:
    first = path.read_bytes().splitlines()[0].decode("utf-8", "replace")
    assert first.startswith("# expect:"), f"{path.name}: first line must be '# expect: KEY' or '# expect: -'"
    key = first.split(":", 1)[1].split()[0]
    return None if key == "-" else key


def run(command: str, config: Path, *extra: str) -> subprocess.CompletedProcess:
    if command == "sim":
        args = ["sim", "--out", f"udpout:127.0.0.1:{free_udp_port()}", "--max-steps", "1"]
    else:
        args = ["follow", "--master", f"udpin:127.0.0.1:{free_udp_port()}", "--episodes", "1"]
    # cwd: a scratch directory, so that a config that is wrongly accepted leaves no tlog behind
    return subprocess.run([sys.executable, "-m", "auv_sil", *args, "--config", str(config), *extra],
                          cwd=tempfile.gettempdir(), capture_output=True, text=True, timeout=120)


def assert_refused(done: subprocess.CompletedProcess, config: Path, key: str | None) -> None:
    assert done.returncode == 2, f"exit {done.returncode}: {done.stderr[-2000:]}"
    assert "Traceback" not in done.stderr, done.stderr[-2000:]
    errors = [line for line in done.stderr.splitlines() if "config error" in line]
    assert len(errors) == 1, done.stderr[-2000:]
    assert str(config) in errors[0], errors[0]
    if key is not None:
        assert f": {key}:" in errors[0], errors[0]
    assert done.stdout.strip() == ""  # nothing ran, so no JSON summary


def test_the_corpus_is_big_enough():
    assert len(FILES) >= 20


@pytest.mark.parametrize("config", FILES, ids=[f.stem for f in FILES])
def test_bad_config_is_refused_with_its_key_and_file(config):
    command = "sim" if FILES.index(config) % 2 == 0 else "follow"
    assert_refused(run(command, config), config, expected_key(config))


@pytest.mark.parametrize("command", ["sim", "follow"])
def test_a_missing_config_file_is_refused(tmp_path, command):
    missing = tmp_path / "no_such_dir" / "scenario.yaml"
    done = run(command, missing)
    assert_refused(done, missing, None)
    assert "file not found" in done.stderr


def test_a_directory_as_config_is_refused(tmp_path):
    done = run("sim", tmp_path)
    assert_refused(done, tmp_path, None)


def test_an_override_names_the_key_too(tmp_path):
    config = CORPUS.parent.parent / "configs" / "line.yaml"
    done = run("follow", config, "--set", "vehicle.rudder_limit_deg=0")
    assert done.returncode == 2 and "vehicle.rudder_limit_deg" in done.stderr and "Traceback" not in done.stderr


def test_a_bad_section_is_refused_even_with_an_override():
    config = CORPUS / "section_not_a_mapping.yaml"
    done = run("sim", config, "--seed", "1")
    assert_refused(done, config, "sim")


def test_an_empty_section_means_its_defaults(tmp_path):
    from auv_sil.config import load_config

    config = tmp_path / "empty.yaml"
    config.write_text("vehicle:\nsim:\n  control_period_s: 0.2\n")  # every vehicle key commented out
    loaded = load_config(config)
    assert loaded.vehicle == load_config(None).vehicle and loaded.sim.control_period_s == 0.2
