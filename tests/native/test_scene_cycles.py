"""Meshes, materials, lights and the world against Cycles (Blender as the bpy module, CPU).

Every scene is described once (scene_fixtures.SceneSpec) and built in both renderers: same triangles and normals,
same Principled BSDF values, lights in Blender's units, the same camera matrix and horizontal field of view, the
same bounce limits, Russian roulette off on both sides, a one-pixel box filter in Cycles (what splatray's jittered
samples integrate). Images are compared in linear RGB.

Two bars per scene: the issue's PSNR floor (30 dB), and the mean over the image within 1.5% of Cycles': 30 dB
lets a 5% brightness error through, and unit conventions are exactly the bugs that are off by a constant factor.
Noise: each renderer's own noise is measured at these sample counts to sit 8+ dB above the floor (see
SAMPLES_* below); splatray's pure-random path sampling needs about twice Cycles' samples for the same noise.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import splatray as sr
from splatray.camera import look_at_matrix
from splatray.metrics import psnr

from scene_fixtures import (MeshSpec, SceneSpec, box, build_scene, plane, srgb_to_linear, uv_sphere,
                            write_image)

PSNR_FLOOR = 30.0
MEAN_TOLERANCE = 0.015
WIDTH, HEIGHT = 64, 48


@pytest.fixture(scope="module")
def cycles():
    pytest.importorskip("bpy", reason="the Cycles comparisons need Blender as a module (pip install bpy==5.0.1)")
    from cycles_reference import render_cycles
    return render_cycles


def compare(cycles, spec: SceneSpec, *, spp: int, cycles_spp: int, max_bounces: int, diffuse_bounces: int = 4,
            glossy_bounces: int = 4, transmission_bounces: int = 8, transparent_bounces: int = 8,
            transparent_background: bool = False, channels: int = 3, russian_roulette_after: int | None = None):
    """Renders `spec` in both; Russian roulette is off in both unless `russian_roulette_after` is given, and so are
    the firefly remedies (cycles_reference sets no clamp and no Filter Glossy)."""
    bounces = dict(max_bounces=max_bounces, diffuse_bounces=diffuse_bounces, glossy_bounces=glossy_bounces,
                   transmission_bounces=transmission_bounces, transparent_bounces=transparent_bounces)
    roulette = russian_roulette_after is not None
    reference = cycles(spec, samples=cycles_spp, transparent_background=transparent_background,
                       russian_roulette=roulette, **bounces)
    image = sr.render(build_scene(spec), spec.camera, spp=spp, transparent_background=transparent_background,
                      russian_roulette_after=russian_roulette_after if roulette else max_bounces,
                      sample_clamp_indirect=0.0, blur_glossy=0.0, **bounces)
    ours, theirs = image.rgba[..., :channels], reference[..., :channels]
    assert np.isfinite(ours).all()
    db, ratio = psnr(ours, theirs), float(ours.mean() / theirs.mean())
    print(f"PSNR {db:.2f} dB, mean ratio {ratio:.4f} (splatray {image.stats['seconds']:.2f} s)")
    return db, ratio


def check(db: float, ratio: float, what: str) -> None:
    assert db >= PSNR_FLOOR and abs(ratio - 1) <= MEAN_TOLERANCE, (
        f"{what}: {db:.2f} dB against Cycles (floor {PSNR_FLOOR}), mean splatray/Cycles = {ratio:.4f} "
        f"(tolerance {MEAN_TOLERANCE})")


# --- scenes -------------------------------------------------------------------------------------------------

def lambert(color) -> sr.Material:
    """Principled BSDF with Specular IOR Level 0: a pure Lambertian surface."""
    return sr.Material(base_color=color, specular=0.0)


def diffuse_room(lights, world=(0.0, 0.0, 0.0)) -> SceneSpec:
    """A floor and a back wall, a smooth red sphere and a green box, every surface Lambertian."""
    fv, ft, fn, fuv = plane(size=6)
    wv, wt, wn, _ = plane((0, 2, 1.5), (6, 3), "y")
    wt, wn = wt[:, ::-1].copy(), -wn  # the wall faces the camera (-y)
    sv, st, sn, suv = uv_sphere((-0.6, 0.2, 0.6), 0.6, 48, 24)
    bv, bt, bn = box((0.8, -0.1, 0.4), (0.8, 0.8, 0.8))
    cam = sr.Camera.look_at((0.5, -4.5, 2.2), (0, 0, 0.6), (0, 0, 1), 45, WIDTH, HEIGHT)
    return SceneSpec(cam, [MeshSpec(fv, ft, lambert((0.8, 0.8, 0.8)), fn, fuv, name="floor"),
                           MeshSpec(wv, wt, lambert((0.7, 0.7, 0.6)), wn, name="wall"),
                           MeshSpec(sv, st, lambert((0.8, 0.2, 0.1)), sn, suv, name="sphere"),
                           MeshSpec(bv, bt, lambert((0.2, 0.7, 0.3)), bn, name="box")],
                     lights, sr.World(color=world))


AREA_MATRIX = look_at_matrix((1.5, -1.5, 3.0), (0, 0, 0), (0, 0, 1))  # local -Z towards the scene
LIGHTS = {
    "point": sr.Light.point((1.0, -1.5, 3.0), power=300),
    "spot": sr.Light.spot((1.0, -1.5, 3.0), (-1.0, 1.5, -3.0), power=600, spot_size=math.radians(50),
                          spot_blend=0.3),
    "sun": sr.Light.sun((-0.3, 0.5, -1.0), strength=2.0),
    "area": sr.Light.area(AREA_MATRIX, power=120, size=1.0),
    "area_disk": sr.Light.area(AREA_MATRIX, power=120, shape="disk", size=1.5),
    "area_rectangle": sr.Light.area(AREA_MATRIX, power=120, shape="rectangle", size=2.0, size_y=0.5),
}


@pytest.mark.parametrize("kind", list(LIGHTS))
def test_diffuse_scene_lit_by(cycles, kind):
    """Blender's light units (point/spot/area power in W, sun strength in W/m^2), falloff, cones and shapes,
    shadows and three diffuse bounces of indirect light."""
    spec = diffuse_room([LIGHTS[kind]])
    db, ratio = compare(cycles, spec, spp=384, cycles_spp=128, max_bounces=3, diffuse_bounces=3)
    check(db, ratio, f"diffuse scene lit by a {kind} light")


def test_russian_roulette_on_both_sides(cycles):
    """Russian roulette on in both (Cycles from the first bounce, splatray after the first): unbiased, so the
    images still agree, with six diffuse bounces."""
    spec = diffuse_room([LIGHTS["point"]])
    db, ratio = compare(cycles, spec, spp=512, cycles_spp=128, max_bounces=6, diffuse_bounces=6,
                        russian_roulette_after=1)
    check(db, ratio, "diffuse scene with Russian roulette")


def floor_under_soft_light(light) -> SceneSpec:
    """A Lambertian floor seen from straight above; the light is out of view (Cycles hides lights from camera
    rays by default, splatray never draws a sphere or sun disk)."""
    fv, ft, fn, fuv = plane(size=8)
    cam = sr.Camera.look_at((0, 0, 4), (0, 0, 0), (0, 1, 0), 45, WIDTH, HEIGHT)
    return SceneSpec(cam, [MeshSpec(fv, ft, lambert((0.8, 0.8, 0.8)), fn, fuv, name="floor")], [light])


SOFT_LIGHTS = {
    # A sun of 60 degrees: its strength is the irradiance on a surface facing it, as for a sharp sun.
    "sun_angle": sr.Light.sun((0.5, 0.2, -1.0), strength=1.0, angle=math.radians(60)),
    # A point light of radius 0.9 m close to the floor: a sphere light.
    "sphere_light": sr.Light.point((2.4, 0.0, 1.0), power=100, radius=0.9),
}


@pytest.mark.parametrize("kind", list(SOFT_LIGHTS))
def test_soft_light_direct(cycles, kind):
    """Direct light only (max_bounces 0) from a sun with an angle and from a point light with a radius."""
    db, ratio = compare(cycles, floor_under_soft_light(SOFT_LIGHTS[kind]), spp=128, cycles_spp=64,
                        max_bounces=0)
    check(db, ratio, f"floor under a {kind}")


@pytest.mark.parametrize("kind", ["world", "area"])
def test_direct_light_only(cycles, kind):
    """max_bounces = 0: the light a surface receives directly, from the world and from a large area light.

    Both are sampled two ways and weighted by multiple importance sampling; at the last bounce the BSDF-sampled
    half must still be traced (for emission only), as Cycles does, or the surface loses that half."""
    if kind == "world":
        spec = diffuse_room([], world=(0.3, 0.35, 0.4))
    else:
        spec = diffuse_room([sr.Light.area(look_at_matrix((0.5, -1.0, 2.2), (0, 0, 0), (0, 0, 1)), power=60,
                                           size=3.0)])
    db, ratio = compare(cycles, spec, spp=512, cycles_spp=128, max_bounces=0)
    check(db, ratio, f"direct light from the {kind}")


def test_mirror_sphere(cycles):
    """Metallic 1, roughness 0 (Schlick Fresnel from the base colour) on a diffuse floor, an emissive box
    (Emission Strength 1: radiance = colour) seen directly and in the mirror, a sun and a sky colour."""
    fv, ft, fn, fuv = plane(size=8)
    sv, st, sn, suv = uv_sphere((0, 0, 0.7), 0.7, 64, 32)
    bv, bt, bn = box((1.2, 0.8, 0.4), (0.8, 0.8, 0.8))
    cam = sr.Camera.look_at((0, -4, 1.8), (0, 0, 0.6), (0, 0, 1), 45, WIDTH, HEIGHT)
    spec = SceneSpec(cam, [
        MeshSpec(fv, ft, lambert((0.7, 0.7, 0.7)), fn, fuv, name="floor"),
        MeshSpec(sv, st, sr.Material(base_color=(0.9, 0.7, 0.5), metallic=1.0, roughness=0.0), sn, suv,
                 name="mirror"),
        MeshSpec(bv, bt, sr.Material(base_color=(0.2, 0.3, 0.8), specular=0.0, emission=(0.6, 0.3, 0.1)), bn,
                 name="emitter"),
    ], [sr.Light.sun((-0.4, 0.6, -1.0), strength=1.5)], sr.World(color=(0.3, 0.35, 0.45)))
    db, ratio = compare(cycles, spec, spp=512, cycles_spp=128, max_bounces=4)
    check(db, ratio, "mirror sphere")


PRINCIPLED = {
    "rough_metal": sr.Material(base_color=(0.9, 0.7, 0.5), metallic=1.0, roughness=0.4),
    # Principled BSDF tints each refraction by sqrt(base colour), so a closed glass object tints by the colour.
    "tinted_glass": sr.Material(base_color=(0.9, 0.6, 0.3), transmission=1.0, roughness=0.0, ior=1.45),
    # The default dielectric: a GGX specular layer (Specular IOR Level 0.5, IOR 1.5) over the diffuse base.
    "plastic": sr.Material(base_color=(0.8, 0.2, 0.1), roughness=0.3, specular=0.5),
}


@pytest.mark.parametrize("kind", list(PRINCIPLED))
def test_principled_sphere(cycles, tmp_path, kind):
    """More of the Principled BSDF subset: rough GGX metal, tinted glass, a glossy dielectric over diffuse."""
    texture = write_image(tmp_path / "floor.png", smooth_texture())
    fv, ft, fn, fuv = plane(size=8)
    sv, st, sn, suv = uv_sphere((0, 0, 0.7), 0.7, 64, 32)
    cam = sr.Camera.look_at((0, -4, 1.8), (0, 0, 0.6), (0, 0, 1), 45, WIDTH, HEIGHT)
    spec = SceneSpec(cam, [
        MeshSpec(fv, ft, sr.Material(base_color_texture=texture, specular=0.0), fn, fuv, name="floor"),
        MeshSpec(sv, st, PRINCIPLED[kind], sn, suv, name=kind),
    ], [sr.Light.sun((-0.4, 0.6, -1.0), strength=1.5)], sr.World(color=(0.3, 0.35, 0.45)))
    db, ratio = compare(cycles, spec, spp=512, cycles_spp=128, max_bounces=6)
    check(db, ratio, f"{kind} sphere")


def smooth_texture(size: int = 128) -> np.ndarray:
    """An 8-bit sRGB texture, smooth at the texel scale, with no symmetry (a flipped u or v shows)."""
    u = (np.arange(size) + 0.5) / size
    uu, vv = np.meshgrid(u, 1 - u)  # row 0 is the top of the image, v = 1
    rgb = np.stack([0.5 + 0.4 * np.sin(2 * np.pi * uu),
                    0.5 + 0.4 * np.sin(2 * np.pi * vv),
                    0.5 + 0.4 * np.cos(2 * np.pi * (2 * uu + vv))], -1)
    return np.round(255 * rgb).astype(np.uint8)


def test_glass_sphere_over_textured_floor(cycles, tmp_path):
    """A smooth glass sphere (transmission 1, roughness 0, IOR 1.45) over a floor textured by an sRGB PNG.

    The texture is smooth at the texel scale on purpose: Cycles filters 8-bit sRGB images before decoding them
    to linear, splatray decodes first (test_texture_decoded_then_filtered); on a smooth texture both agree."""
    texture = write_image(tmp_path / "floor.png", smooth_texture())
    fv, ft, fn, fuv = plane(size=8, uv_scale=2.0)
    sv, st, sn, suv = uv_sphere((0, 0, 0.7), 0.7, 64, 32)
    cam = sr.Camera.look_at((0, -4, 1.8), (0, 0, 0.6), (0, 0, 1), 45, WIDTH, HEIGHT)
    spec = SceneSpec(cam, [
        MeshSpec(fv, ft, sr.Material(base_color_texture=texture, specular=0.0), fn, fuv, name="floor"),
        MeshSpec(sv, st, sr.Material(base_color=(1, 1, 1), transmission=1.0, roughness=0.0, ior=1.45), sn, suv,
                 name="glass"),
    ], [sr.Light.sun((-0.4, 0.6, -1.0), strength=1.5)], sr.World(color=(0.3, 0.35, 0.45)))
    db, ratio = compare(cycles, spec, spp=512, cycles_spp=128, max_bounces=8, transmission_bounces=8)
    check(db, ratio, "glass sphere over a textured floor")


def sky_image() -> np.ndarray:
    """A small equirectangular sky: a coloured gradient over a brown ground and a bright sun patch."""
    h, w = 32, 64
    yy, xx = np.meshgrid((np.arange(h) + 0.5) / h, (np.arange(w) + 0.5) / w, indexing="ij")
    sky = np.stack([0.3 + 0.5 * xx, 0.4 + 0.2 * np.sin(2 * np.pi * xx), 0.8 * (1 - yy) + 0.1], -1)
    sky[yy > 0.5] = (0.25, 0.2, 0.15)
    sky[(np.abs(xx - 0.3) < 0.04) & (np.abs(yy - 0.3) < 0.06)] = (8.0, 7.0, 5.0)
    return sky.astype(np.float32)


def test_world_hdri(cycles, tmp_path):
    """An equirectangular float EXR as the world (strength 0.7): seen as the background (its orientation),
    reflected by a metal sphere, and lighting a diffuse sphere and the floor (importance sampling)."""
    hdri = write_image(tmp_path / "sky.exr", sky_image())
    fv, ft, fn, fuv = plane(size=8)
    sv, st, sn, suv = uv_sphere((0, 0, 0), 1.0, 64, 32)
    cam = sr.Camera.look_at((0, -4, 1.8), (0, 0, 0.6), (0, 0, 1), 45, WIDTH, HEIGHT)
    spec = SceneSpec(cam, [
        MeshSpec(fv, ft, lambert((0.7, 0.7, 0.7)), fn, fuv, name="floor"),
        MeshSpec(sv * 0.7 + np.float32([-0.8, 0, 0.7]), st, lambert((0.8, 0.5, 0.3)), sn, suv, name="diffuse"),
        MeshSpec(sv * 0.42 + np.float32([0.8, 0, 0.42]), st,
                 sr.Material(base_color=(0.9, 0.7, 0.5), metallic=1.0, roughness=0.0), sn, suv, name="metal"),
    ], [], sr.World(hdri=hdri, strength=0.7))
    db, ratio = compare(cycles, spec, spp=512, cycles_spp=128, max_bounces=4)
    check(db, ratio, "world HDRI")


def test_alpha_over_transparent_film(cycles):
    """A quad of alpha 0.4 half over a floor, half over the empty background, film transparent: RGBA.
    The sun travels parallel to the quad, which therefore casts no shadow (test_shadow_through_alpha does)."""
    fv, ft, fn, fuv = plane(size=3)
    qv, qt, qn, quv = plane((0.8, -0.5, 0.8), (1.6, 1.2), "y")
    qt, qn = qt[:, ::-1].copy(), -qn  # faces the camera
    cam = sr.Camera.look_at((0, -4, 1.5), (0, 0, 0.4), (0, 0, 1), 45, WIDTH, HEIGHT)
    spec = SceneSpec(cam, [
        MeshSpec(fv, ft, lambert((0.7, 0.7, 0.7)), fn, fuv, name="floor"),
        MeshSpec(qv, qt, sr.Material(base_color=(0.9, 0.2, 0.2), specular=0.0, alpha=0.4), qn, quv, name="veil"),
    ], [sr.Light.sun((0.3, 0.0, -1.0), strength=2.0)])
    db, ratio = compare(cycles, spec, spp=512, cycles_spp=128, max_bounces=2, transparent_background=True,
                        channels=4)
    check(db, ratio, "alpha 0.4 over a transparent film (RGBA)")


def test_shadow_through_alpha(cycles):
    """A horizontal quad of alpha 0.4 over a floor in the sun: its shadow lets 60% of the light through (Cycles'
    transparent shadows), it is not black."""
    fv, ft, fn, fuv = plane(size=4)
    qv, qt, qn, quv = plane((0.3, 0.3, 0.6), (1.2, 1.2))
    cam = sr.Camera.look_at((0, -3.5, 2.5), (0, 0, 0.2), (0, 0, 1), 45, WIDTH, HEIGHT)
    spec = SceneSpec(cam, [
        MeshSpec(fv, ft, lambert((0.7, 0.7, 0.7)), fn, fuv, name="floor"),
        MeshSpec(qv, qt, sr.Material(base_color=(0.2, 0.4, 0.9), specular=0.0, alpha=0.4), qn, quv, name="veil"),
    ], [sr.Light.sun((0.2, -0.3, -1.0), strength=2.0)])
    db, ratio = compare(cycles, spec, spp=512, cycles_spp=128, max_bounces=1)
    check(db, ratio, "shadow of an alpha 0.4 quad")


# --- inputs both renderers must read alike (no Blender needed) -------------------------------------------

def test_texture_decoded_then_filtered(tmp_path):
    """An 8-bit sRGB PNG is decoded exactly to linear float (not requantised to 8 bits), then filtered
    bilinearly with texel centres at (i + 0.5) / width and v = 1 at the top row.

    Seen straight down through an orthographic camera, under a sun of strength pi with max_bounces 0, a
    Lambertian plane shows its albedo: each pixel is the model's bilinear value at the pixel's UV.
    (Cycles differs: it filters the 8-bit sRGB values and decodes afterwards.)"""
    texels = np.array([[[10, 200, 40], [250, 30, 90]], [[128, 64, 5], [60, 180, 255]]], np.uint8)
    path = write_image(tmp_path / "texels.png", texels)
    fv, ft, fn, fuv = plane(size=2)
    cam = sr.Camera.orthographic((0, 0, 1), (0, 0, 0), (0, 1, 0), 2.0, 16, 16)
    spec = SceneSpec(cam, [MeshSpec(fv, ft, sr.Material(base_color_texture=path, specular=0.0), fn, fuv)],
                     [sr.Light.sun((0, 0, -1), strength=math.pi)])
    image = sr.render(build_scene(spec), cam, spp=1, max_bounces=0, transparent_background=False)

    linear = srgb_to_linear(texels / 255.0)
    u = (np.arange(16) + 0.5) / 16
    uu, vv = np.meshgrid(u, 1 - u)
    x, y = uu * 2 - 0.5, (1 - vv) * 2 - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]

    def texel(r, c):
        return linear[r % 2, c % 2]

    expected = ((texel(y0, x0) * (1 - fx) + texel(y0, x0 + 1) * fx) * (1 - fy)
                + (texel(y0 + 1, x0) * (1 - fx) + texel(y0 + 1, x0 + 1) * fx) * fy)
    error = np.abs(image.rgba[..., :3] - expected)
    assert error.max() < 2e-4, (f"texture: max error {error.max():.5f} against exact sRGB decoding + bilinear "
                                f"(8-bit requantisation after decoding errs by up to 2e-3)")


def test_half_float_hdri_is_linear(tmp_path):
    """A half-float EXR is linear data, as a float EXR is: the same sky renders the same from either."""
    import OpenImageIO as oiio

    sky = sky_image()
    paths = {}
    for name, fmt in (("float", oiio.FLOAT), ("half", oiio.HALF)):
        paths[name] = str(tmp_path / f"sky_{name}.exr")
        out = oiio.ImageOutput.create(paths[name])
        assert out.open(paths[name], oiio.ImageSpec(sky.shape[1], sky.shape[0], 3, fmt))
        out.write_image(sky)
        out.close()
    cam = sr.Camera.look_at((0, 0, 0), (1, 0.3, 0.2), (0, 0, 1), 120, 32, 16)
    images = {}
    for name, path in paths.items():
        scene = sr.Scene()
        scene.world = sr.World(hdri=path)
        images[name] = sr.render(scene, cam, transparent_background=False).rgba[..., :3]
    ratio = images["half"].mean() / images["float"].mean()
    assert abs(ratio - 1) < 1e-3, f"a half-float EXR renders {ratio:.3f}x as bright as the float one"
