"""Regenerate the README's screenshots into docs/img/.

    python docs/make_screenshots.py [--run] [--rrd runs/line.rrd] [--time S]

scene.png: the README's first command's merged recording (`auv-sil up --config configs/line.yaml
--agent dqnhe --trainer simulated --episodes 20 --save runs/line.rrd`; `--run` runs it first),
opened as a person opens it, in its own layout: a rerun viewer of this venv runs under a private
Xvfb display on the CPU (Debian's xvfb and mesa-vulkan-drivers), loads the file, and is driven
with `rerun.experimental.ViewerClient`: once everything is loaded the time cursor goes to
`--time` seconds of sim time (default: 40 s before the end of the run, late in the last
episode), then the viewer saves what it shows.

The trainer's console is captured by its own script, docs/make_console_screenshot.py (tmux
capture-pane text, written into README.md and docs/console.txt); see SHOTS below.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
IMG = REPO / "docs" / "img"
README_RUN = ["up", "--config", "configs/line.yaml", "--agent", "dqnhe", "--trainer", "simulated",
              "--episodes", "20", "--save", "runs/line.rrd"]
VULKAN = "/usr/share/vulkan/icd.d/lvp_icd.x86_64.json"  # Mesa's CPU rasterizer (lavapipe)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_readme_command() -> Path:
    done = subprocess.run([sys.executable, "-m", "auv_sil", *README_RUN], cwd=REPO, stdout=subprocess.PIPE, text=True)
    if done.returncode != 0:
        sys.exit(f"make_screenshots: auv-sil {' '.join(README_RUN)} failed (exit {done.returncode})")
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    return Path(summary["recording"])


def scene(rrd: Path, out: Path, size: str, time_s: float | None, before_end_s: float) -> None:
    """Screenshot the viewer showing `rrd` at sim time `time_s` (None: `before_end_s` before
    the end, inside the last episode)."""
    from rerun.experimental import ViewerClient

    if shutil.which("Xvfb") is None or not Path(VULKAN).exists():
        sys.exit("make_screenshots: needs Xvfb and lavapipe: apt-get install xvfb mesa-vulkan-drivers")
    display = next(d for d in range(90, 200) if not Path(f"/tmp/.X11-unix/X{d}").exists()
                   and not Path(f"/tmp/.X{d}-lock").exists())
    width, height = (int(v) for v in size.split("x"))
    # The pointer starts in the middle of the screen: a screen twice the window keeps it off the
    # viewer (no hover tooltip in the picture).
    xvfb = subprocess.Popen(["Xvfb", f":{display}", "-screen", "0", f"{2 * width + 16}x{2 * height + 16}x24"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    port = free_port()
    viewer = None
    try:
        time.sleep(1.0)
        env = {**os.environ, "DISPLAY": f":{display}", "VK_ICD_FILENAMES": VULKAN}
        rerun = Path(sys.executable).with_name("rerun")
        viewer = subprocess.Popen([str(rerun), "--port", str(port), "--window-size", size, "--hide-welcome-screen"],
                                  env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        client = connect(ViewerClient, f"rerun+http://127.0.0.1:{port}/proxy", viewer)
        client.open(str(rrd.resolve()))
        recording = wait_loaded(client)
        timeline = next(t for t in recording.timelines if t.name == "sim_time")
        at = timeline.end - round(before_end_s * 1e9) if time_s is None else round(time_s * 1e9)
        client.set_time("sim_time", duration=at / 1e9, play_state="paused")
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(settled_screenshot(client))
        print(json.dumps({"screenshot": str(out), "rrd": str(rrd), "sim_time_s": round(at / 1e9, 1),
                          "size": [width, height]}))
    finally:
        for proc in (viewer, xvfb):
            if proc is not None:
                proc.terminate()
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()


def connect(cls, url: str, viewer: subprocess.Popen, timeout_s: float = 60.0):
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            client = cls.connect(url)
            client.get_state()
            return client
        except Exception:
            if viewer.poll() is not None or time.monotonic() > deadline:
                sys.exit(f"make_screenshots: the viewer did not come up at {url}")
            time.sleep(0.5)


def settled_screenshot(client, every_s: float = 4.0, timeout_s: float = 600.0) -> bytes:
    """A screenshot once two in a row are the same. A file with a footer is opened lazily: the
    viewer downloads its chunks in the background and draws more of the scene as they arrive,
    and its state does not say when it is done."""
    deadline, last = time.monotonic() + timeout_s, None
    while time.monotonic() < deadline:
        time.sleep(every_s)
        try:
            png = client.take_screenshot()
        except TimeoutError:  # busy loading: it answers within 15 s or not at all
            continue
        if png == last:
            return png
        last = png
    sys.exit("make_screenshots: the viewer kept changing what it shows")


def wait_loaded(client, timeout_s: float = 600.0):
    """The viewer's recording once nothing is loading any more (and it has a sim_time range)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        state = client.get_state()
        recordings = [r for r in state.recordings if r.store_id.startswith("Recording")]
        if not state.loading and recordings and any(t.name == "sim_time" and t.end is not None
                                                    for t in recordings[0].timelines):
            return recordings[0]
        time.sleep(1.0)
    sys.exit("make_screenshots: the recording did not finish loading")


SHOTS = {
    "scene": "docs/img/scene.png: the scene late in the README's 20-episode run (this script)",
    "console": "docs/console.txt and README.md: the trainer's console (docs/make_console_screenshot.py)",
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", action="store_true", help="run the README's first command first")
    parser.add_argument("--rrd", type=Path, default=REPO / "runs" / "line.rrd", help="the merged recording")
    parser.add_argument("--out", type=Path, default=IMG / "scene.png")
    parser.add_argument("--size", default="1600x1000", help="window size WIDTHxHEIGHT")
    parser.add_argument("--time", type=float, default=None, metavar="S", help="sim time to show, s")
    parser.add_argument("--before-end", type=float, default=40.0, metavar="S",
                        help="without --time: show this long before the end of the run, s (default 40: "
                             "late in the last episode)")
    args = parser.parse_args()
    rrd = run_readme_command() if args.run else args.rrd
    if not rrd.is_file():
        sys.exit(f"make_screenshots: {rrd}: no such recording (use --run to make it)")
    scene(rrd, args.out, args.size, args.time, args.before_end)


if __name__ == "__main__":
    main()
