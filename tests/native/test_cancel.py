"""Cancelling reaches into the engine's loop: 10^6 Gaussians at one point make every ray's traversal visit all of
them (seconds per block of pixels), and a cancel (Blender's Esc through the progress callback, the CLI's Ctrl-C)
still ends the render within a fraction of a second (the bounds below leave a loaded machine a wide margin).
Each case runs in a subprocess with a timeout."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time

import pytest

PRELUDE = """
import sys, time
import numpy as np
import splatray as sr
n = 10**6
cloud = sr.GaussianCloud(np.zeros((n, 3)), np.full((n, 3), 0.1), np.tile([1.0, 0, 0, 0], (n, 1)), np.full(n, 0.005),
                         np.zeros((n, 1, 3)), source="one_point")
camera = sr.Camera.look_at((0, 0, -2), (0, 0, 0), (0, -1, 0), 40, 64, 64)
"""

PROGRESS = PRELUDE + """
scene = sr.Scene()
scene.add_cloud(cloud)
scene._native.prepare(1 / 255, 1.0)  # the BVH first, so that the render's time is the traversals'
asked = []
def progress(fraction):
    if fraction > 0 and not asked:
        asked.append(time.perf_counter())
    return not asked
try:
    sr.render(scene, camera, method=sys.argv[1], progress=progress)
except sr.RenderCancelled as error:
    print(f"cancelled in {time.perf_counter() - asked[0]:.3f} s: {error}")
"""


def test_the_progress_callback_cancels_within_a_block():
    for method in ("kbuffer", "exact", "volume"):
        run = subprocess.run([sys.executable, "-c", PROGRESS, method], capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr
        seconds = float(run.stdout.split("cancelled in ")[1].split(" s")[0])
        # A bound on the latency, not a speed measurement: one block of 8 pixels by the point takes about 14 s on
        # 2 cores, which was the latency when the cancel was checked between blocks; it is milliseconds now, and the
        # margin is for a loaded machine.
        assert seconds < 3.0, (method, run.stdout)


INTERRUPTED = PRELUDE + """
import _thread, signal, threading
signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal, whatever this test inherited
ctrl_c = threading.Timer(0.2, _thread.interrupt_main)  # lands while the render waits for its engine thread
def progress(fraction):
    if fraction > 0 and ctrl_c.ident is None:  # the traversals are under way, and no Ctrl-C yet
        ctrl_c.start()
    return True
try:
    sr.render(cloud, camera, progress=progress)
except KeyboardInterrupt:
    # Python 3.11's Thread.join(timeout), interrupted, marks a running thread stopped: the engine must really be.
    print("engine threads left:", [t.name for t in threading.enumerate() if t.name == "splatray-render"])
"""


def test_a_keyboard_interrupt_stops_the_engine_before_it_propagates():
    run = subprocess.run([sys.executable, "-c", INTERRUPTED], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "engine threads left: []" in run.stdout, run.stdout + run.stderr
    assert "leaked" not in run.stderr, run.stderr


def test_ctrl_c_stops_the_cli_and_writes_nothing(tmp_path):
    source, out = tmp_path / "one_point.ply", tmp_path / "image.png"
    subprocess.run([sys.executable, "-c", PRELUDE + f"sr.save(cloud, {str(source)!r})"], check=True, timeout=300)
    # 256x256: about two minutes of work on a quiet machine (128x128 took 30 s), so the Ctrl-C lands mid-way.
    # The CLI as a terminal's foreground job runs it: with SIGINT's default action. A job started in the background
    # (as CI may run the tests) inherits SIGINT ignored, and Python then rightly never raises KeyboardInterrupt.
    cli = subprocess.Popen([sys.executable, "-m", "splatray", "render", str(source), "--out", str(out), "--width",
                            "256", "--height", "256", "--eye", "0", "0", "-2"], stderr=subprocess.PIPE, text=True,
                           preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 180
    seen = ""
    # The progress bar past 0%: the BVH is built (which cannot be cancelled) and the traversals are under way.
    while not re.search(r"render 256x256: +[1-9]\d*%", seen) and time.monotonic() < deadline:
        seen += cli.stderr.read(1)
    cli.send_signal(signal.SIGINT)
    started = time.monotonic()
    try:
        _, rest = cli.communicate(timeout=60)
    finally:
        cli.kill()
    assert cli.returncode == 130, seen + rest
    assert "cancelled; nothing written" in rest and not out.exists()
    assert "leaked" not in rest, rest  # nanobind's report: the engine was still running when Python exited
    assert time.monotonic() - started < 10  # the interpreter's exit included; a block alone takes about 14 s
