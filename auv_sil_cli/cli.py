"""`auv-sil`: one command line for every process of the stack (README.md, docs/training.md).

Exit codes: 0 done, 2 bad input (config, arguments), 1 runtime failure. Commands that finish
print a one-line JSON summary as the last line of stdout.
"""

from __future__ import annotations

import argparse
import errno
import json
import logging
import os
import signal
import sys
from typing import Any, Callable

from auv_sil.config import ConfigError, load_config
from auv_sil.connection import BadConnection, check_connection
from auv_sil.errors import RuntimeFailure

EXIT_OK, EXIT_RUNTIME, EXIT_BAD_INPUT = 0, 1, 2


class BadInput(Exception):
    """A user error that is not a config error (e.g. a bad connection string)."""


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="F", help="YAML scenario file (configs/line.yaml, ...)")
    parser.add_argument("--set", dest="overrides", metavar="K=V", action="append", default=[],
                        help="override a config key, e.g. --set vehicle.rudder_limit_deg=15")
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])


def _sim_parser(sub: Any) -> None:
    p = sub.add_parser("sim", help="run the vehicle simulator (the AUV and its autopilot)")
    _common(p)
    p.add_argument("--out", metavar="CONN", action="append",
                   help="pymavlink connection string to serve (repeatable; default: sim.outputs, "
                        "udpout:127.0.0.1:14540 and udpout:127.0.0.1:14550)")
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", action="store_true", help="advance one step per SIM_STEP frame")
    clock.add_argument("--speed", type=float, metavar="X", help="real time x this speed factor")
    p.add_argument("--seed", type=int, help="seed of sensor noise and current (sim.seed)")
    p.add_argument("--tlog", metavar="FILE", help="telemetry log path (sim.tlog; '' disables)")
    p.add_argument("--max-steps", type=int, metavar="N", help="stop after N steps")
    p.add_argument("--ardupilot-json", metavar="ADDR:PORT",
                   help="be the physics of ArduPilot SITL (`--model JSON`, default port 9002): serve its "
                        "JSON protocol here instead of MAVLink (firmware in the loop)")
    p.set_defaults(run=run_sim, connections=("out",))


def _sim_overrides(args: argparse.Namespace) -> list[str]:
    extra = []
    if args.lockstep:
        extra.append("sim.clock=lockstep")
    if args.speed is not None:
        extra += ["sim.clock=realtime", f"sim.speed_factor={args.speed}"]
    if args.seed is not None:
        extra.append(f"sim.seed={args.seed}")
    if args.tlog is not None:
        extra.append(f"sim.tlog={json.dumps(args.tlog)}")  # a YAML string whatever the path holds (quotes too)
    return extra


def run_sim(args: argparse.Namespace) -> dict[str, Any]:
    from vehicle_sim.endpoint import VehicleEndpoint

    config = load_config(args.config, args.overrides + _sim_overrides(args))
    if args.ardupilot_json is not None:
        return _run_ardupilot_json(args, config)
    try:
        endpoint = VehicleEndpoint(config, outputs=args.out)
    except ConnectionError as err:
        raise BadInput(str(err)) from None
    _stop_on_signals(endpoint.stop)
    logging.getLogger("vehicle_sim").info(
        "serving %s (%s)", ", ".join(args.out or config.sim.outputs), config.sim.clock)
    return endpoint.run(max_steps=args.max_steps)


def _run_ardupilot_json(args: argparse.Namespace, config: Any) -> dict[str, Any]:
    """`sim --ardupilot-json`: the firmware is the clock and the vehicle on the MAVLink link."""
    from auv_sil_cli.netem import NetemError, parse_address
    from vehicle_sim.ardupilot_json import JsonPhysicsServer
    from vehicle_sim.endpoint import open_sim_recorder

    clashing = [flag for flag, value in (("--out", args.out), ("--lockstep", args.lockstep),
                                         ("--speed", args.speed)) if value]
    if clashing:
        raise BadInput(f"--ardupilot-json: the firmware is the clock and the MAVLink endpoint; drop {', '.join(clashing)}")
    try:
        address = parse_address(args.ardupilot_json, "--ardupilot-json")
        server = JsonPhysicsServer(config, address)
    except NetemError as err:
        raise BadInput(str(err)) from None
    except OSError as err:  # unknown host, address in use, not ours to bind
        raise BadInput(f"--ardupilot-json {args.ardupilot_json}: cannot listen there: {err.strerror or err}") from None
    server.recorder = open_sim_recorder(config)
    _stop_on_signals(server.stop)
    return server.run(max_steps=args.max_steps)


def _follow_parser(sub: Any) -> None:
    p = sub.add_parser("follow", help="follow the path with a classic controller through the bridge")
    _common(p)
    p.add_argument("--master", metavar="CONN", help="vehicle connection (link.master, udpin:127.0.0.1:14540)")
    p.add_argument("--controller", default="los-pid", choices=["los-pid"])
    p.add_argument("--episodes", type=int, default=1, metavar="N")
    p.add_argument("--tlog", metavar="FILE", help="the bridge's telemetry log (off by default)")
    p.add_argument("--eval-starts", action="store_true",
                   help="fly from the learner's greedy-evaluation starts and noise seeds (the episodes of its eval.csv)")
    p.set_defaults(run=run_follow, connections=("master",))


def run_follow(args: argparse.Namespace) -> dict[str, Any]:
    from autopilot_bridge.follow import run_follow as follow

    if args.episodes < 1:
        raise BadInput(f"--episodes must be >= 1, got {args.episodes}")
    config = load_config(args.config, args.overrides)
    return follow(config, args.master, args.episodes, args.tlog, args.eval_starts)


def _learn_parser(sub: Any) -> None:
    p = sub.add_parser("learn", help="train (or evaluate) a DQNE/DQNH/DQNHE agent over MAVLink")
    _common(p)
    p.add_argument("--master", metavar="CONN", help="vehicle connection (link.master)")
    p.add_argument("--station", metavar="CONN", help="where the ground station reaches us (trainer.learner_endpoint)")
    p.add_argument("--agent", choices=["dqne", "dqnh", "dqnhe"], help="agent.kind")
    p.add_argument("--episodes", type=int, default=50, metavar="N")
    p.add_argument("--seed", type=int, help="agent.seed and episode.seed")
    p.add_argument("--run-dir", metavar="D", help="run directory (default runs/<task>__<agent>__<seed>__<time>)")
    p.add_argument("--resume", metavar="D", help="continue the run in D from its checkpoint")
    p.add_argument("--eval", metavar="CKPT", help="greedy evaluation of a checkpoint (no learning; inside the safety "
                                                  "envelope; --run-dir gets its episodes, tlog and recording)")
    p.set_defaults(run=run_learn, connections=("master", "station"))


def run_learn(args: argparse.Namespace) -> dict[str, Any]:
    from pathlib import Path

    from learner.training import CheckpointError, Learner, evaluate, install_signal_handlers, run_name

    if args.episodes < 1:
        raise BadInput(f"--episodes must be >= 1, got {args.episodes}")
    overrides = list(args.overrides)
    if args.agent:
        overrides.append(f"agent.kind={args.agent}")
        if args.agent == "dqne" and not any(o.startswith("trainer.kind") for o in overrides):
            overrides.append("trainer.kind=none")  # DQNE needs no trainer
    if args.seed is not None:
        overrides += [f"agent.seed={args.seed}", f"episode.seed={args.seed}"]
    config_file = args.config
    if args.resume:
        resume_dir = Path(args.resume)
        if not (resume_dir / "config.yaml").exists():
            raise BadInput(f"--resume {resume_dir}: no config.yaml there (not a run directory)")
        config_file = str(resume_dir / "config.yaml")
    config = load_config(config_file, overrides)
    try:
        if args.run_dir:
            writable_dir(args.run_dir, "--run-dir")
        if args.eval:
            if args.resume:
                raise BadInput("--eval flies a checkpoint, --resume trains on: pick one")
            run_dir = Path(args.run_dir or Path("runs") / f"eval__{run_name(config)}")
            return evaluate(config, Path(args.eval), args.master, args.episodes, run_dir)
        run_dir = Path(args.resume or args.run_dir or Path("runs") / run_name(config))
        learner = Learner(config, run_dir, args.master, args.station, resume=bool(args.resume))
    except CheckpointError as err:
        raise BadInput(str(err)) from None
    install_signal_handlers(learner)
    return learner.run(args.episodes)


def _convert_checkpoint_parser(sub: Any) -> None:
    p = sub.add_parser("convert-checkpoint",
                       help="rewrite an old full-pickle learner checkpoint as data (you choose to trust OLD)")
    _common(p)
    p.add_argument("old", metavar="OLD", help="old-format checkpoint.pt")
    p.add_argument("new", metavar="NEW", help="where to write it (may be OLD itself; no other existing file)")
    p.set_defaults(run=run_convert_checkpoint)


def run_convert_checkpoint(args: argparse.Namespace) -> dict[str, Any]:
    """The config decides the network the checkpoint must fit: --config, else the config.yaml
    of the run directory OLD sits in."""
    from pathlib import Path

    from learner.checkpoint import CheckpointError, convert
    from learner.training import new_agent

    old, new = Path(args.old), Path(args.new)
    if new.exists() and not (old.exists() and new.samefile(old)):
        raise BadInput(f"{new}: exists already (only OLD itself may be overwritten)")
    if not new.parent.is_dir():
        raise BadInput(f"{new}: no directory {new.parent} to write it in")
    beside = old.parent / "config.yaml"
    config = load_config(args.config or (str(beside) if beside.is_file() else None), args.overrides)
    logging.getLogger("auv_sil").warning(
        "%s: reading an old-format checkpoint, a Python pickle, because you asked to; only tensors and "
        "numpy arrays are allowed in it, anything else is refused", old)
    try:
        return convert(old, new, config, new_agent(config))
    except CheckpointError as err:
        raise BadInput(str(err)) from None


def _export_parser(sub: Any) -> None:
    p = sub.add_parser("export", help="write a run's kept policy as a small data file (or an ArduPilot Lua script)")
    p.add_argument("source", metavar="RUN_DIR|CHECKPOINT", help="a run directory, or the checkpoint.pt in one")
    p.add_argument("out", metavar="OUT", help="the policy file to write (.npz), or with --lua the script (.lua)")
    p.add_argument("--lua", action="store_true",
                   help="write an ArduPilot Lua script that computes the state and steers inside the autopilot "
                        "(docs/lua-policy.md)")
    p.add_argument("--lua-fallback", choices=["firmware", "stop"], default="firmware",
                   help="outside the envelope: the firmware's own steering, or centre the rudder and HOLD")
    p.add_argument("--lua-mode", type=int, default=10, metavar="MODE",
                   help="the ArduRover mode number the script steers in (default 10, AUTO)")
    p.add_argument("--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    p.set_defaults(run=run_export)


def run_export(args: argparse.Namespace) -> dict[str, Any]:
    from pathlib import Path

    from auv_sil.policy_file import PolicyFileError, read, write
    from learner.export import CheckpointError, policy_from_checkpoint, run_files

    source, out = Path(args.source), Path(args.out)
    if not out.parent.is_dir():
        raise BadInput(f"{out}: no directory {out.parent} to write it in")
    try:
        if args.lua and source.is_file() and source.suffix == ".npz":
            policy = read(source)  # a policy file already exported
        else:
            policy, _ = policy_from_checkpoint(*run_files(source))
    except (CheckpointError, PolicyFileError) as err:
        raise BadInput(str(err)) from None
    try:
        size = _write_lua(policy, out, args) if args.lua else write(out, policy)
    except PolicyFileError as err:
        raise BadInput(str(err)) from None
    return {"command": "export", "out": str(out), "format": "lua" if args.lua else "npz", "bytes": size,
            "task": policy.task, "state": list(policy.state_names), "actions_deg": list(policy.rudder_actions_deg),
            "greedy_rule": str(policy.greedy_rule), "provenance": policy.provenance}


def _write_lua(policy: Any, out: Any, args: argparse.Namespace) -> int:
    """The Lua script, its envelope as the policy's config says (the `envelope` section, which
    `fly` uses too), its fallback and mode as the flags say."""
    from auv_sil.config import load_config_text
    from autopilot_bridge.lua_policy import LuaOptions, write_script

    envelope = load_config_text(policy.config_yaml or None, "the policy's config").envelope
    try:
        options = LuaOptions(corridor_m=envelope.corridor_m, course_error_deg=envelope.course_error_deg,
                             hold_s=envelope.hold_s, fallback=args.lua_fallback, mode=args.lua_mode)
    except ValueError as err:
        raise BadInput(f"--lua: {err}") from None
    return write_script(policy, out, options)


def _fly_parser(sub: Any) -> None:
    p = sub.add_parser("fly", help="fly an exported policy on a MAVLink vehicle (numpy and pymavlink only)")
    _common(p)
    p.add_argument("--policy", required=True, metavar="FILE", help="a policy file written by `auv-sil export`")
    p.add_argument("--master", metavar="CONN", help="vehicle connection (link.master, udpin:127.0.0.1:14540)")
    p.add_argument("--episodes", type=int, default=2, metavar="N", help="episodes from the evaluation starts")
    p.add_argument("--run-dir", metavar="D", help="where its episodes, tlog and config go (default runs/fly__<task>__<time>)")
    p.set_defaults(run=run_fly, connections=("master",))


def run_fly(args: argparse.Namespace) -> dict[str, Any]:
    import time
    from pathlib import Path

    from auv_sil.config import load_config_text
    from auv_sil.policy_file import PolicyFileError, read
    from autopilot_bridge.fly import PolicyMismatch, check_fits, fly

    if args.episodes < 1:
        raise BadInput(f"--episodes must be >= 1, got {args.episodes}")
    try:
        policy = read(Path(args.policy))
    except PolicyFileError as err:
        raise BadInput(str(err)) from None
    # its own config (the path, guidance and vehicle it learned on) unless --config names another
    if args.config:
        config = load_config(args.config, args.overrides)
        trained = load_config_text(policy.config_yaml, f"{args.policy} (its config)")
        if trained.vehicle.model != config.vehicle.model:
            raise BadInput(f"--policy {args.policy}: trained on the {trained.vehicle.model} vehicle model; "
                           f"{args.config} says vehicle.model={config.vehicle.model}")
    else:
        config = load_config_text(policy.config_yaml, f"{args.policy} (its config)", args.overrides)
    try:
        check_fits(policy, config, f"--policy {args.policy}")
    except PolicyMismatch as err:
        raise BadInput(str(err)) from None
    run_dir = writable_dir(args.run_dir or Path("runs") / f"fly__{config.path.task}__{time.strftime('%Y%m%d-%H%M%S')}",
                           "--run-dir")
    _stop_on_signals(_interrupt)
    return fly(config, policy, args.master, args.episodes, run_dir)


def _interrupt() -> None:
    raise KeyboardInterrupt


def _station_parser(sub: Any) -> None:
    p = sub.add_parser("station", help="the trainer's ground station: human console or simulated trainer")
    _common(p)
    p.add_argument("--learner", metavar="CONN",
                   help="learner connection (default: the station side of trainer.learner_endpoint, "
                        "udpout:127.0.0.1:14560)")
    p.add_argument("--trainer", choices=["human", "simulated"],
                   help="human: the curses console; simulated: the headless oracle (default: trainer.kind)")
    p.add_argument("--seed", type=int, help="seed of the simulated trainer (trainer.seed)")
    p.set_defaults(run=run_station, connections=("learner",))


def run_station(args: argparse.Namespace) -> dict[str, Any]:
    from ground_station.console import run_console
    from ground_station.simulated import run_simulated
    from ground_station.station import station_connection

    extra = [f"trainer.seed={args.seed}"] if args.seed is not None else []
    cfg = load_config(args.config, args.overrides + extra).trainer
    trainer = args.trainer or cfg.kind
    if trainer == "none":
        raise BadInput("trainer.kind is none: pass --trainer human or --trainer simulated")
    needs_terminal(trainer)
    connection = args.learner or station_connection(cfg.learner_endpoint)
    run = run_console if trainer == "human" else run_simulated
    try:
        return run(cfg, connection, _stop_on_signals)
    except ConnectionError as err:
        raise BadInput(str(err)) from None


def _up_parser(sub: Any) -> None:
    p = sub.add_parser("up", help="start simulator, learner and station on localhost (the main job)")
    _common(p)
    p.add_argument("--agent", choices=["dqne", "dqnh", "dqnhe"], default="dqnhe")
    p.add_argument("--trainer", choices=["human", "simulated", "none"], default="simulated")
    p.add_argument("--episodes", type=int, default=20, metavar="N")
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", action="store_true", help="as fast as possible (default unless --trainer human)")
    clock.add_argument("--speed", type=float, metavar="X", help="real time x this speed factor")
    p.add_argument("--run-dir", metavar="D", help="run directory (default runs/<task>__<agent>__<seed>__<time>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --run-dir from its checkpoint")
    p.add_argument("--gcs-port", type=int, default=14550, help="UDP port a second ground station listens on")
    p.add_argument("--save", metavar="FILE.rrd", help="write the run's rerun recording (all three processes) here")
    p.add_argument("--viewer", action="store_true", help="spawn a rerun viewer and stream the run to it live")
    p.add_argument("--ports", metavar="L,S", help="UDP ports for the learner's vehicle and station links (default: free ones)")
    _firmware_flags(p, "the learner drives the firmware (tcp:127.0.0.1:5760, profile ardupilot-rover); "
                       "--speed X is its --speedup")
    p.set_defaults(run=run_up)


def _firmware_flags(p: Any, what: str) -> None:
    p.add_argument("--firmware", metavar="ARDUROVER",
                   help="firmware in the loop: ArduPilot SITL (build/sitl/bin/ardurover) flies our physics "
                        f"over its JSON backend (UDP 9002); {what}. Run it in a private network "
                        "namespace: the firmware serves MAVLink on every interface")
    p.add_argument("--firmware-defaults", metavar="F,G",
                   help="the firmware's --defaults (default: rover.parm,motorboat.parm of its tree's Tools/autotest/default_params)")
    p.add_argument("--firmware-timeout", type=float, default=3600.0, metavar="S",
                   help="wall-clock bound of the firmware process, s (default 3600)")
    p.add_argument("--firmware-rate-hz", type=int, metavar="HZ",
                   help="SITL's physics rate SIM_RATE_HZ, servo frames per simulated second (default: SITL's 1200; "
                        "ArduRover's loop is 50 Hz)")


def run_up(args: argparse.Namespace) -> dict[str, Any]:
    from pathlib import Path

    firmware = _firmware(args) if args.firmware else None
    if args.episodes < 1:
        raise BadInput(f"--episodes must be >= 1, got {args.episodes}")
    if args.resume and not args.run_dir:
        raise BadInput("--resume needs --run-dir")
    ports = None
    if args.ports:
        try:
            learner_port, station_port = (int(p) for p in args.ports.split(","))
        except ValueError:
            raise BadInput(f"--ports must be two port numbers L,S, got {args.ports!r}") from None
        ports = (learner_port, station_port)
    for flag, port in (("--gcs-port", args.gcs_port), *(("--ports", p) for p in ports or ())):
        if not 1 <= port <= 65535:
            raise BadInput(f"{flag}: port {port} is out of range (1..65535)")
    lockstep = args.lockstep or (args.speed is None and args.trainer != "human")
    config = _check_up_config(args, lockstep)
    if args.run_dir:
        writable_dir(args.run_dir, "--run-dir")
    if args.save:
        writable_dir(Path(args.save).parent, "--save")
    needs_terminal(args.trainer)

    from auv_sil_cli.launcher import run_up as up
    from learner.runs import run_name  # torch-free: `up` itself trains nothing

    run_dir = Path(args.run_dir or Path("runs") / run_name(config))
    if firmware is not None:  # the firmware flies our REMUS: its cruise, not a fast boat's
        from dataclasses import replace

        v = config.vehicle
        firmware = replace(firmware, cruise=(v.cruise_speed, 100.0 * v.propeller_cruise_rpm / v.propeller_max_rpm))
    recording_args = []
    if args.viewer:
        from auv_sil.recording import spawn_viewer

        spawn_viewer(config.recording)
        recording_args = ["--set", "recording.stream_to_viewer=true"]
    return up(args.config, args.overrides, args.agent, args.trainer, args.episodes, lockstep,
              args.speed, run_dir, args.gcs_port, resume=args.resume, ports=ports,
              save=Path(args.save) if args.save else None, recording_args=recording_args, firmware=firmware)


def _check_up_config(args: argparse.Namespace, lockstep: bool) -> Any:
    """Each child's config, resolved here as that child will resolve it, before any starts: the
    simulator and the station take the user's --set as given (so `--set agent.kind=foo` is wrong
    even beside --agent), the simulator its clock too (`--speed 0` is refused, not replaced)."""
    load_config(args.config, args.overrides + _sim_overrides(argparse.Namespace(
        lockstep=lockstep, speed=None if lockstep else (args.speed if args.speed is not None else 1.0),
        seed=None, tlog=None)))
    return load_config(args.config, args.overrides + [f"agent.kind={args.agent}", f"trainer.kind={args.trainer}"])


def _firmware(args: argparse.Namespace) -> Any:
    """`up --firmware`: the SITL binary, its parameter files and its bound, checked up front."""
    from pathlib import Path

    from auv_sil_cli.launcher import Firmware

    binary = Path(args.firmware)
    if not (binary.is_file() and os.access(binary, os.X_OK)):
        raise BadInput(f"--firmware {binary}: not an executable file (ArduPilot's build/sitl/bin/ardurover)")
    if getattr(args, "lockstep", False):
        raise BadInput("--firmware: the firmware is the clock (lock-stepped to the physics); use --speed X for its --speedup")
    if args.firmware_rate_hz is not None and not 50 <= args.firmware_rate_hz <= 2000:
        raise BadInput(f"--firmware-rate-hz must be in [50, 2000] (ArduRover's loop is 50 Hz), got {args.firmware_rate_hz}")
    if not 0 < args.firmware_timeout:
        raise BadInput(f"--firmware-timeout must be > 0 s, got {args.firmware_timeout}")
    if args.firmware_defaults:
        files = [Path(f) for f in args.firmware_defaults.split(",")]
    else:
        params = binary.resolve().parent.parent.parent.parent / "Tools/autotest/default_params"  # tree/build/sitl/bin
        files = [params / "rover.parm", params / "motorboat.parm"]
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        raise BadInput(f"--firmware-defaults: no such parameter file: {', '.join(missing)}")
    return Firmware(binary.resolve(), ",".join(str(f.resolve()) for f in files), args.firmware_timeout,
                    physics_rate_hz=args.firmware_rate_hz)


def _netem_parser(sub: Any) -> None:
    p = sub.add_parser("netem", help="fault-injecting UDP relay between two MAVLink endpoints (see auv_sil_cli/netem.py)")
    p.add_argument("--listen", required=True, metavar="HOST:PORT", help="where one peer sends (e.g. the sim's --out)")
    p.add_argument("--forward", required=True, metavar="HOST:PORT", help="the other peer (e.g. the learner's udpin)")
    for name in ("loss", "duplicate", "reorder", "corrupt"):
        p.add_argument(f"--{name}", type=float, default=0.0, metavar="P", help=f"{name} probability per datagram")
    p.add_argument("--delay-ms", type=float, default=0.0, metavar="D", help="delay of every datagram, ms")
    p.add_argument("--jitter-ms", type=float, default=0.0, metavar="J", help="delay varies by uniform(-J, J) ms")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="seed of the fault streams")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: at SIGINT)")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    p.set_defaults(run=run_netem)


def run_netem(args: argparse.Namespace) -> dict[str, Any]:
    from auv_sil_cli.netem import Faults, Netem, NetemError, parse_address

    try:
        faults = Faults(args.loss, args.duplicate, args.reorder, args.corrupt, args.delay_ms, args.jitter_ms)
        relay = Netem(parse_address(args.listen, "--listen"), parse_address(args.forward, "--forward"),
                      faults, args.seed)
    except (NetemError, ConnectionError) as err:
        raise BadInput(str(err)) from None
    _stop_on_signals(relay.stop)
    return relay.run(args.duration)


def _experiment_parser(sub: Any) -> None:
    p = sub.add_parser("experiment", help="reproduce the paper's experiments (tasks x agents x seeds)")
    p.add_argument("--quick", action="store_true", help="1 seed, 4 short episodes per task (or per ablation level): the CI preset")
    p.add_argument("--tasks", nargs="+", default=["line", "sinusoid"], choices=["line", "sinusoid"])
    p.add_argument("--agents", nargs="+", default=["dqne", "dqnh", "dqnhe"], choices=["dqne", "dqnh", "dqnhe"])
    p.add_argument("--seeds", type=int, default=10, help="how many seeds (from --first-seed on)")
    p.add_argument("--first-seed", type=int, default=0, metavar="N",
                   help="seeds N .. N + seeds - 1 (results are reported on 0-9; tune on 100-109)")
    p.add_argument("--episodes-line", type=int, default=50)
    p.add_argument("--episodes-sinusoid", type=int, default=100)
    p.add_argument("--eval-every", type=int, default=5, help="greedy evaluation period (episodes)")
    p.add_argument("--ablation", choices=["feedback", "error", "delay", "current", "all"],
                   help="DQNHE on the line over one trainer/current parameter instead of the paper sweep "
                        "(all: the four of them in one sweep, one table, a figure each)")
    p.add_argument("--set", dest="overrides", metavar="K=V", action="append", default=[],
                   help="config override for every run and the baseline, e.g. agent.human_credit=window "
                        "(use a new --out: finished runs are kept whatever their overrides)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="runs in parallel")
    p.add_argument("--progress-every", type=float, default=30.0, metavar="S",
                   help="print the sweep's progress (episodes done, rate, ETA) every S seconds")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--address", help="Ray cluster address (--backend ray)")
    p.add_argument("--out", default="experiments/paper", help="output directory")
    p.add_argument("--evaluate", metavar="SWEEP", nargs="+",
                   help="judge finished sweeps (experiments' --out) instead of training: the kept policies "
                        "of its first --seeds seeds of --tasks x --agents, and LOS+PID, flown from the evaluation "
                        "starts through --firmware; writes firmware.csv and firmware.md in --out")
    _firmware_flags(p, "with --evaluate, each flight drives the firmware as a companion computer would")
    p.add_argument("--speed", type=float, default=10.0, metavar="X",
                   help="with --evaluate: the firmware's --speedup (default 10, which 2 cores kept; the firmware is "
                        "lock-stepped to the physics, so a machine that cannot only runs slower)")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    p.set_defaults(run=run_experiment)


def run_experiment(args: argparse.Namespace) -> dict[str, Any]:
    from pathlib import Path

    from dataclasses import replace

    from learner.experiment import ablation_plan, paper_plan, run_experiment as run, with_overrides
    from learner.experiment_rerun import record_figures

    for name in ("seeds", "episodes_line", "episodes_sinusoid", "eval_every", "workers"):
        if getattr(args, name) < 1:
            raise BadInput(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if not 0 <= args.first_seed < 2**24:  # episode.seed * 100_003 + episode travels as a float
        raise BadInput(f"--first-seed must be in [0, 2^24), got {args.first_seed}")
    out = Path(args.out)
    if args.evaluate or args.firmware:
        return _evaluate_sweep(args, out)
    if args.quick and args.ablation:
        plan = ablation_plan(out, args.ablation, 1, 4, eval_every=2)
        plan.jobs = [replace(j, overrides=(*j.overrides, "path.length_m=40")) for j in plan.jobs]
    elif args.quick:
        plan = paper_plan(out, args.tasks, args.agents, 1, {"line": 4, "sinusoid": 4}, eval_every=2)
        plan.jobs = [replace(j, overrides=("path.length_m=40",)) for j in plan.jobs]
        plan.baseline_episodes = 1
    elif args.ablation:
        plan = ablation_plan(out, args.ablation, args.seeds, args.episodes_line, args.eval_every, args.first_seed)
    else:
        plan = paper_plan(out, args.tasks, args.agents, args.seeds,
                          {"line": args.episodes_line, "sinusoid": args.episodes_sinusoid}, args.eval_every,
                          args.first_seed)
    if not args.progress_every > 0:
        raise BadInput(f"--progress-every must be > 0 s, got {args.progress_every}")
    try:
        plan = with_overrides(plan, args.overrides)
    except ValueError as err:
        raise BadInput(str(err)) from None
    writable_dir(out, "--out")  # last: a refused --set leaves no directory behind
    return run(plan, args.workers, args.backend, args.address, args.progress_every, recording=record_figures)


def _evaluate_sweep(args: argparse.Namespace, out: Any) -> dict[str, Any]:
    """`experiment --evaluate SWEEP --firmware ARDUROVER`: checked here, flown by auv_sil_cli/firmware_eval.py."""
    from pathlib import Path

    if not (args.evaluate and args.firmware):
        raise BadInput("--evaluate SWEEP and --firmware ARDUROVER go together: the firmware judges a finished sweep")
    if args.quick or args.ablation or args.overrides:
        raise BadInput("--evaluate flies the sweep's policies on their own configs: drop --quick, --ablation and --set")
    if not 0 < args.speed <= 100:
        raise BadInput(f"--speed must be in (0, 100], got {args.speed}")
    firmware = _firmware(args)
    from auv_sil_cli.firmware_eval import NothingToEvaluate, evaluate_through_firmware, sweep_runs

    try:
        sweep_runs([Path(s) for s in args.evaluate], args.seeds, args.tasks, args.agents)  # an empty choice, up front
    except NothingToEvaluate as err:
        raise BadInput(str(err)) from None
    writable_dir(out, "--out")
    _stop_on_signals(_interrupt)
    return evaluate_through_firmware([Path(s) for s in args.evaluate], firmware, out, args.seeds, args.tasks, args.agents,
                                     args.speed)


def _replay_parser(sub: Any) -> None:
    p = sub.add_parser("replay", help="turn a MAVLink telemetry log (.tlog) into the rerun scene (.rrd)")
    p.add_argument("tlog", metavar="FILE.tlog", help="telemetry log: ours, MAVProxy's or QGroundControl's")
    p.add_argument("--save", metavar="FILE.rrd", help="recording to write (default: FILE.rrd beside the tlog)")
    p.add_argument("--path-config", metavar="F", help="config with the path to draw (default: the run's config.yaml beside the tlog)")
    p.add_argument("--set", dest="overrides", metavar="K=V", action="append", default=[],
                   help="override a config key, e.g. --set recording.trail_s=0")
    p.add_argument("--system", type=int, metavar="N", help="vehicle system id (default: the one sending telemetry)")
    p.add_argument("--viewer", action="store_true", help="also spawn a rerun viewer and stream to it")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    p.set_defaults(run=run_replay)


def run_replay(args: argparse.Namespace) -> dict[str, Any]:
    from auv_sil_cli.replay import ReplayError, replay_tlog

    try:
        return replay_tlog(args.tlog, args.save, args.path_config, args.overrides, args.system,
                           spawn=args.viewer)
    except ReplayError as err:
        raise BadInput(str(err)) from None


def _keygen_parser(sub: Any) -> None:
    p = sub.add_parser("keygen", help="create a MAVLink 2 signing key file (mode 0600)")
    p.add_argument("file")
    p.add_argument("--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    p.set_defaults(run=run_keygen)


def run_keygen(args: argparse.Namespace) -> dict[str, Any]:
    from auv_sil.signing import create_key

    try:
        path = create_key(args.file)
    except FileExistsError:
        raise BadInput(f"{args.file}: exists already (a key is never overwritten)") from None
    except OSError as err:
        raise BadInput(f"{args.file}: cannot create: {err.strerror}") from None
    return {"command": "keygen", "key_file": str(path), "mode": "0600"}


def _stop_on_signals(stop: Callable[[], None]) -> None:
    """Ctrl-C, SIGTERM and SIGHUP (the terminal closed, or `up` died) all stop cleanly."""
    def handler(signum: int, frame: Any) -> None:
        stop()

    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, handler)


def writable_dir(path: Any, flag: str) -> Any:
    """The directory the command writes in, made now (before anything starts) so that a path
    that cannot be one is one line and exit 2, not a traceback from a child."""
    from pathlib import Path

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise BadInput(f"{flag} {path}: exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise BadInput(f"{flag} {path}: cannot create it: {err.strerror or err}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise BadInput(f"{flag} {path}: not writable")
    return path


def _check_connections(args: argparse.Namespace) -> None:
    """Every connection-string flag of the command, before anything starts (auv_sil/connection.py)."""
    for dest in getattr(args, "connections", ()):
        value = getattr(args, dest, None)
        for one in value if isinstance(value, list) else [value] if value is not None else []:
            check_connection(one, f"--{dest}")


def needs_terminal(trainer: str) -> None:
    """The human console draws on a terminal and reads its keys: refuse before starting anything."""
    if trainer == "human" and not (sys.stdin.isatty() and sys.stdout.isatty()):
        raise BadInput("the human console needs a terminal (stdin and stdout are not one): run it in a "
                       "terminal or tmux, or use --trainer simulated")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="auv-sil", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _sim_parser(sub)
    _follow_parser(sub)
    _learn_parser(sub)
    _up_parser(sub)
    _experiment_parser(sub)
    _keygen_parser(sub)
    _convert_checkpoint_parser(sub)
    _export_parser(sub)
    _fly_parser(sub)
    _station_parser(sub)
    _netem_parser(sub)
    _replay_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from auv_sil.processes import die_with_parent

    die_with_parent()  # a child of `up` never outlives it
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        _check_connections(args)
        summary = args.run(args)
    except ConfigError as err:
        _say(f"auv-sil {args.command}: config error: {err}", sys.stderr)
        return EXIT_BAD_INPUT
    except (BadInput, BadConnection) as err:
        _say(f"auv-sil {args.command}: {err}", sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return EXIT_RUNTIME
    except RuntimeFailure as err:  # the user can act on it: one line, and what finished before it
        if err.summary is not None:
            _say(json.dumps(err.summary), sys.stdout)
        _say(f"auv-sil {args.command}: {err}", sys.stderr)
        return EXIT_RUNTIME
    except Exception as err:  # a runtime failure: say what, exit 1
        logging.getLogger("auv_sil").exception("%s failed", args.command)
        _say(f"auv-sil {args.command}: failed: {err}", sys.stderr)
        return EXIT_RUNTIME
    if summary is not None:
        _say(json.dumps(summary), sys.stdout)
    return EXIT_OK


TERMINAL_GONE = (errno.EIO, errno.EPIPE)
"""What a write to stdout/stderr fails with once the terminal closed (EIO: a hung-up pty, its
tmux server killed) or the reader of a pipe went away (EPIPE: `auv-sil ... | head`)."""


def _say(line: str, stream: Any) -> None:
    """One line to stdout or stderr. If nobody can read it any more, the command still ends as it
    would have (its exit status, its children stopped): the streams go to /dev/null, so neither
    this line nor Python's flush at exit turns into a traceback."""
    try:
        print(line, file=stream, flush=True)
    except OSError as err:
        if err.errno not in TERMINAL_GONE:
            raise
        _streams_to_devnull()


def _streams_to_devnull() -> None:
    devnull = os.open(os.devnull, os.O_WRONLY)
    for fd in (1, 2):
        os.dup2(devnull, fd)
    os.close(devnull)
    sys.stdout = open(1, "w", closefd=False)
    sys.stderr = open(2, "w", closefd=False)


if __name__ == "__main__":
    sys.exit(main())
