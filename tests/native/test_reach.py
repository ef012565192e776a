"""No input brings the process down: what Embree cannot take (rays starting beyond +-1.8e18, which its ray.valid()
assertion answers with SIGABRT) is refused with a ValueError at every public entry point. Each case runs in a
subprocess, so that an abort fails the test instead of killing pytest."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

import splatray as sr

PRELUDE = """
import numpy as np
import splatray as sr
cloud = sr.GaussianCloud(np.zeros((1, 3)), np.full((1, 3), 0.1), [[1, 0, 0, 0]], [0.8], np.zeros((1, 1, 3)))
def refused(make, message):
    try:
        make()
    except ValueError as error:
        assert message in str(error), str(error)
        print("refused:", error)
    else:
        raise SystemExit("accepted")
"""

CASES = {
    "far camera (the fuzz's minimal case)":
        "refused(lambda: sr.render(cloud, sr.Camera.look_at((0, 0, -1e19), (0, 0, 0), (0, -1, 0), 45, 32, 32)), "
        "'beyond +-1e18')",
    "far orthographic view":
        "refused(lambda: sr.Camera.orthographic((0, 0, -1), (0, 0, 0), (0, -1, 0), 1e19, 32, 32), 'beyond +-1e18')",
    "huge lens":
        "refused(lambda: sr.Camera.look_at((0, 0, -1), (0, 0, 0), (0, -1, 0), 45, 8, 8, aperture_radius=1e19), "
        "'beyond +-1e18')",
    "camera matrix of scale 1e30":
        "refused(lambda: sr.Camera(np.diag([1e30, 1e30, 1e30, 1.0]), 8, 8), 'within +-1e18')",
    "singular camera matrix":
        "refused(lambda: sr.Camera(np.diag([1.0, 0.0, 1.0, 1.0]), 8, 8), 'singular')",
    "engine camera set directly":
        "from splatray import _core\n"
        "scene = sr.Scene(); scene.add_cloud(cloud); scene._native.prepare(1 / 255, 1.0)\n"
        "c = _core.Camera(); m = np.eye(4, dtype=np.float32); m[2, 3] = 1e19; c.set_camera_to_world(m)\n"
        "refused(lambda: _core.render_tiles(scene._native, c, _core.RenderSettings(), "
        "{'rgba': np.zeros((1, 1, 4), np.float32)}, 0, 1), 'beyond +-1e18')",
    "cloud beyond reach":
        "far = sr.GaussianCloud([[0, 0, 3e38]], [[0.1] * 3], [[1, 0, 0, 0]], [0.8], np.zeros((1, 1, 3)))\n"
        "refused(lambda: sr.render(far, sr.Camera.look_at((0, 0, -2), (0, 0, 0), (0, -1, 0), 45, 8, 8)), "
        "'reaches beyond')",
    "instance placed beyond reach":
        "scene = sr.Scene(); m = np.eye(4); m[0, 3] = 1e19\n"
        "refused(lambda: scene.add_cloud(cloud, m), 'beyond +-1e18')",
    "non-finite instance":
        "scene = sr.Scene(); m = np.eye(4); m[0, 0] = np.nan\n"
        "refused(lambda: scene.add_cloud(cloud, m), 'finite')",
    "mesh vertex beyond reach":
        "scene = sr.Scene()\n"
        "refused(lambda: scene.add_mesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1e30, 0]], np.float32), "
        "np.array([[0, 1, 2]], np.uint32)), 'beyond +-1e18')",
}


@pytest.mark.parametrize("case", CASES)
def test_refused_without_an_abort(case):
    script = PRELUDE + textwrap.dedent(CASES[case])
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, f"{case}: exit {run.returncode}\n{run.stdout}\n{run.stderr}"
    assert "refused:" in run.stdout


def absurd_cloud(n=200, absurd=40, seed=0):
    """n Gaussians of which the first `absurd` sit at +-3e38, as a PLY whose x is misread gives."""
    rng = np.random.default_rng(seed)
    means = rng.normal(0, 0.3, (n, 3))
    means[:absurd, 0] = rng.choice([-3e38, 3e38], absurd)
    return sr.GaussianCloud(means, np.full((n, 3), 0.05), np.tile([1.0, 0, 0, 0], (n, 1)), np.full(n, 0.7),
                            rng.normal(0, 0.3, (n, 1, 3)), source="misread.ply")


def test_sanitized_drops_the_outliers_and_counts_them():
    cloud = absurd_cloud()
    huge = sr.GaussianCloud([[0, 0, 0]], [[1e30] * 3], [[1, 0, 0, 0]], [0.8], np.zeros((1, 1, 3)), source="huge")
    with pytest.warns(sr.DegenerateGaussiansWarning, match=r"misread.ply: of 200 Gaussians, 40 with a position or "
                                                           r"scale beyond the ray tracer's reach"):
        kept = cloud.sanitized()
    assert len(kept) == 160 and np.abs(kept.means).max() < 10
    with pytest.warns(sr.DegenerateGaussiansWarning, match="1 with a position or scale beyond"):
        assert len(huge.sanitized()) == 0
    camera = sr.Camera.framing(kept.means, 32, 32)
    assert sr.render(kept, camera).alpha.max() > 0.5


def test_framing_ignores_outliers_and_falls_back_with_a_warning():
    cloud = absurd_cloud()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        camera = sr.Camera.framing(cloud.means, 32, 32)  # 20% outliers: beyond the percentiles' reach
    assert np.linalg.norm(camera.position) < 10
    every_absurd = absurd_cloud(absurd=200)
    with pytest.warns(sr.camera.FramingWarning, match="none of 200 points lies within"):
        camera = sr.Camera.framing(every_absurd.means, 32, 32)
    np.testing.assert_allclose(camera.position, (0, 0, -1))
    spread = np.array([[-5e17, 0, 0], [5e17, 0, 0]] * 50)  # within reach, but framed from beyond it
    with pytest.warns(sr.camera.FramingWarning, match="cannot be framed"):
        assert np.linalg.norm(sr.Camera.framing(spread, 32, 32).position) == pytest.approx(1)
