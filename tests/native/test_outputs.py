"""Named outputs (native/src/render/outputs.h): one table gives each output's channels and type; a render
computes the outputs asked for and no other, and each equals the same output of a render that asks for all."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import splatray as sr
from splatray import _core
from splatray.render import OUTPUTS


def small_scene():
    rng = np.random.default_rng(3)
    n = 300
    cloud = sr.GaussianCloud(rng.uniform(-0.5, 0.5, (n, 3)), rng.uniform(0.02, 0.08, (n, 3)),
                             rng.normal(size=(n, 4)), rng.uniform(0.2, 0.9, n), rng.normal(0, 0.3, (n, 4, 3)))
    scene = sr.Scene()
    scene.add_cloud(cloud)
    floor = np.array([[-2, 0.3, -2], [2, 0.3, -2], [2, 0.3, 2], [-2, 0.3, 2]], np.float32)
    scene.add_mesh(floor, np.array([[0, 1, 2], [0, 2, 3]], np.uint32))
    scene.add_light(sr.Light.point((0, -2, -1), power=200))
    camera = sr.Camera.look_at((0, -0.4, -2.5), (0, 0, 0), (0, -1, 0), 50, 40, 32)
    return scene, camera


def test_the_table_makes_the_image():
    assert tuple(OUTPUTS) == tuple(row[0] for row in _core.OUTPUTS)
    assert [f.name for f in dataclasses.fields(sr.Image)] == list(OUTPUTS) + ["stats"]
    assert {name: (o.channels, o.dtype.name) for name, o in OUTPUTS.items()} == {
        "rgba": (4, "float32"), "depth": (1, "float32"), "median_depth": (1, "float32"), "hits": (1, "int32"), "normal": (3, "float32"),
        "denoising_albedo": (3, "float32"), "denoising_normal": (3, "float32"), "samples": (1, "int32"), "gaussian_alpha": (1, "float32"),
        "surface_coverage": (1, "float32")}


def test_each_output_alone_equals_the_full_render():
    scene, camera = small_scene()
    full = sr.render(scene, camera, spp=4)
    for name, output in OUTPUTS.items():
        alone = sr.render(scene, camera, spp=4, outputs=(name,))
        array = getattr(alone, name)
        assert array.dtype == output.dtype and array.shape[:2] == (camera.height, camera.width)
        np.testing.assert_array_equal(array, getattr(full, name), err_msg=name)
        assert all(getattr(alone, other) is None for other in OUTPUTS if other != name)
    assert np.isinf(full.depth).any() and (full.hits > 0).any() and (full.surface_coverage > 0).any()


def test_training_asks_for_rgba_alone_and_gets_the_render():
    from splatray.train.differentiable import DifferentiableRender
    from splatray.train.parameters import GaussianParameters, logit
    rng = np.random.default_rng(5)
    n = 200
    parameters = GaussianParameters(means=rng.uniform(-0.5, 0.5, (n, 3)).astype(np.float32),
                                    log_scales=np.log(rng.uniform(0.02, 0.08, (n, 3))).astype(np.float32),
                                    rotations=rng.normal(size=(n, 4)).astype(np.float32),
                                    opacity_logits=logit(rng.uniform(0.2, 0.9, n)).astype(np.float32),
                                    sh=rng.normal(0, 0.3, (n, 1, 3)).astype(np.float32))
    camera = sr.Camera.look_at((0, -0.4, -2.5), (0, 0, 0), (0, -1, 0), 50, 40, 32)
    rgba = DifferentiableRender(parameters).forward(camera)
    scene = sr.Scene()
    scene.add_cloud(parameters.to_cloud(), spatial_order=False, color_space="linear")  # as training renders
    np.testing.assert_array_equal(rgba, sr.render(scene, camera).rgba)
    assert rgba[..., 3].max() > 0.5


def test_render_tiles_checks_the_named_arrays():
    scene, camera = small_scene()
    native, settings = camera.native(), sr.RenderSettings().native()
    native_scene = scene.prepare(settings)
    h, w = camera.height, camera.width
    cases = [({"colour": np.zeros((h, w, 4), np.float32)}, "unknown output 'colour'"),
             ({"rgba": np.zeros((h, w, 3), np.float32)}, "output 'rgba' must be a C-contiguous float32"),
             ({"hits": np.zeros((h, w), np.float32)}, "output 'hits' must be a C-contiguous int32"),
             ({"depth": np.zeros((h + 1, w), np.float32)}, "output 'depth'")]
    for arrays, message in cases:
        with pytest.raises(ValueError, match=message):
            _core.render_tiles(native_scene, native, settings, arrays, 0, native.tile_count)
    with pytest.raises(ValueError, match="outputs"):
        sr.render(scene, camera, outputs=("rgba", "position"))
