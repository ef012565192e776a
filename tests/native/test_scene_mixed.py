"""Gaussians and meshes in one scene, on seal.splat (tests/data/splats), and mesh hits against embreex.

The seal is 3DGS data (RDF: y down, z forward); it is placed Z-up with splatray.transform.RDF_TO_BLENDER as
its instance matrix, and cropped to its central box so that the tests can put meshes clear of every Gaussian.
Each test compares the mixed scene with a render that must equal it by construction (a clipped render, a
mirrored camera, the same cloud without the mesh, a brute-force transmittance) so that the expected image is
exact, not a tolerance guess.
"""

from __future__ import annotations

import numpy as np
import pytest

import splatray as sr
from splatray.metrics import psnr
from splatray.transform import RDF_TO_BLENDER, quaternions_to_matrices, transform_cloud

from scene_fixtures import mirror_matrix, plane, quad, random_triangle_soup, uv_sphere

W, H = 64, 48
# Half-extent of a Gaussian's BVH box in standard deviations: sqrt(2 ln(255)) = 3.33 at opacity 1.
BOUND_SIGMAS = 3.4


def translate(x, y, z) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


@pytest.fixture(scope="module")
def seal(data_dir) -> sr.GaussianCloud:
    """seal.splat cropped to the box that holds its statue, pedestal and captured ground (Blender axes), without
    its few hundred huge (> 20 cm) Gaussians, so that meshes can be put clear of every Gaussian."""
    cloud = sr.load(data_dir / "splats" / "seal.splat")
    world = np.asarray(cloud.means, np.float64) @ RDF_TO_BLENDER[:3, :3].T
    keep = ((world > (-1.5, -1.5, -0.7)) & (world < (1.5, 1.6, 1.9))).all(1)
    keep &= np.asarray(cloud.scales).max(1) < 0.2
    assert keep.sum() > 80_000
    return sr.GaussianCloud(cloud.means[keep], cloud.scales[keep], cloud.rotations[keep], cloud.opacities[keep],
                            cloud.sh[keep], source=cloud.source)


def bounds(cloud: sr.GaussianCloud, matrix) -> tuple[np.ndarray, np.ndarray]:
    """World-space box around every Gaussian's reach (alpha_min = 1/255; isotropic over-estimate)."""
    m = np.asarray(matrix, np.float64)
    centers = np.asarray(cloud.means, np.float64) @ m[:3, :3].T + m[:3, 3]
    sigmas = np.sqrt(2 * np.log(np.maximum(np.asarray(cloud.opacities, np.float64) * 255, 1.0)))
    radius = sigmas * np.asarray(cloud.scales, np.float64).max(1) * np.linalg.svd(m[:3, :3])[1].max()
    return (centers - radius[:, None]).min(0), (centers + radius[:, None]).max(0)


def cloud_scene(cloud, matrix=RDF_TO_BLENDER, color_space: str = "srgb") -> sr.Scene:
    scene = sr.Scene()
    scene.add_material(sr.Material())
    scene.add_cloud(cloud, matrix=matrix, color_space=color_space)
    return scene


def add_mesh(scene: sr.Scene, mesh, material: sr.Material, matrix=None) -> None:
    vertices, triangles = mesh[0], mesh[1]
    normals = mesh[2] if len(mesh) > 2 else None
    uvs = mesh[3] if len(mesh) > 3 else None
    mid = scene.add_material(material)
    scene.add_mesh(vertices, triangles, normals=normals, uvs=uvs, material_ids=np.full(len(triangles), mid),
                   matrix=matrix)


def ray_quad_hits(camera: sr.Camera, matrix, width: float, height: float, margin: float = 0.0):
    """Per pixel: whether the pixel-centre ray hits the quad (shrunk by `margin`), and the distance."""
    o, d = camera.pixel_rays()
    m = np.asarray(matrix, np.float64)
    n, c = m[:3, 2] / np.linalg.norm(m[:3, 2]), m[:3, 3]
    t = ((c - o) @ n) / (d @ n)
    p = o + t[..., None] * d - c
    a = p @ (m[:3, 0] / np.linalg.norm(m[:3, 0]))
    b = p @ (m[:3, 1] / np.linalg.norm(m[:3, 1]))
    inside = (t > 0) & (np.abs(a) < width / 2 - margin) & (np.abs(b) < height / 2 - margin)
    return inside, t


# --- a mesh in front of, or through, the splats ------------------------------------------------------------

def camera_facing_seal(width=W, height=H) -> sr.Camera:
    return sr.Camera.look_at((0.2, -4.5, 1.2), (0.0, 0.0, 0.2), (0, 0, 1), 45, width, height)


def wall_matrix(camera: sr.Camera, axial_distance: float) -> np.ndarray:
    """A plane across the view axis at `axial_distance`, shifted to cover the right part of the frame, facing
    the camera."""
    return camera.matrix @ translate(0.9, 0.0, -axial_distance)


def test_mesh_in_front_hides_splats(seal):
    """An opaque black wall in front of every Gaussian: where it covers, nothing of the splats is left, the depth
    is the wall's distance along the ray and no Gaussian was composited."""
    cam = camera_facing_seal()
    lower, upper = bounds(seal, RDF_TO_BLENDER)
    axial = 2.0
    corners = np.array([[x, y, z] for x in (lower[0], upper[0]) for y in (lower[1], upper[1])
                        for z in (lower[2], upper[2])])
    assert ((corners - cam.position) @ -cam.matrix[:3, 2]).min() > axial + 0.1, "the wall must be before the cloud"
    m = wall_matrix(cam, axial)
    scene = cloud_scene(seal)
    add_mesh(scene, quad(m, 2.0, 4.0), sr.Material(base_color=(0, 0, 0), specular=0.0))
    image = sr.render(scene, cam, max_bounces=0)
    plain = sr.render(cloud_scene(seal), cam)

    covered, t = ray_quad_hits(cam, m, 2.0, 4.0, margin=1e-3)
    edge, _ = ray_quad_hits(cam, m, 2.0, 4.0, margin=-1e-3)
    assert 0.2 < covered.mean() < 0.8
    assert (plain.alpha[covered] > 0.5).mean() > 0.3, "the wall must hide a visible part of the seal"
    np.testing.assert_allclose(image.depth[covered], t[covered], rtol=2e-6)
    assert (image.rgba[covered][:, :3] == 0).all() and (image.alpha[covered] == 1).all()
    assert (image.hits[covered] == 0).all()
    # Beside the wall the splats render as without it.
    np.testing.assert_allclose(image.rgba[~edge], plain.rgba[~edge], atol=1e-6)


def test_mesh_through_splats_cuts_them_at_its_depth(seal):
    """A black wall through the middle of the cloud, across the view axis at axial distance D: on it the image
    is the splats in front of D (a render with clip_end = D, which cuts at the same distance along each ray),
    and the depth pass mixes the splats' depth with the wall's distance by coverage."""
    cam = camera_facing_seal()
    axial = 4.5  # the cloud's centre lies about 4.6 m down the view axis
    m = wall_matrix(cam, axial)
    scene = cloud_scene(seal)
    add_mesh(scene, quad(m, 2.0, 4.0), sr.Material(base_color=(0, 0, 0), specular=0.0))
    image = sr.render(scene, cam, max_bounces=0)
    clipped = sr.render(cloud_scene(seal), sr.Camera(cam.matrix, W, H, fov_x_deg=cam.fov_x_deg, clip_end=axial))
    plain = sr.render(cloud_scene(seal), cam)

    covered, t = ray_quad_hits(cam, m, 2.0, 4.0, margin=1e-3)
    partial = covered & (clipped.alpha > 0.05) & (clipped.alpha < plain.alpha - 0.05)
    assert partial.sum() > 50, "the wall must cut through visible splats"
    np.testing.assert_allclose(image.rgba[covered][:, :3], clipped.rgba[covered][:, :3], atol=1e-5)
    # Opaque (a ray through splats that leave under transmittance_min = 1e-4 stops before the wall).
    assert (image.alpha[covered] >= 1 - 1e-4).all()
    a = clipped.alpha[covered]
    expected = np.where(a > 0, a * np.where(np.isfinite(clipped.depth[covered]), clipped.depth[covered], 0)
                        + (1 - a) * t[covered], t[covered])
    np.testing.assert_allclose(image.depth[covered], expected, rtol=1e-4)
    assert (image.hits[covered] <= plain.hits[covered]).all()
    assert (image.hits[partial] < plain.hits[partial]).mean() > 0.9


# --- mirror and glass ------------------------------------------------------------------------------------

def test_mirror_shows_splats_as_the_mirrored_camera_sees_them(seal):
    """A planar perfect mirror (metallic 1, roughness 0, white: Schlick Fresnel is 1) beside the cloud, the
    camera between them facing the mirror: on the mirror's pixels the image equals a direct render of the cloud
    from the camera mirrored through the mirror plane (a left-handed camera matrix: no image flip)."""
    lower, upper = bounds(seal, RDF_TO_BLENDER)
    plane_x = upper[0] + 0.6
    cam = sr.Camera.look_at((plane_x - 0.4, 0.2, 0.5), (plane_x, 0.25, 0.45), (0, 0, 1), 60, W, H)
    # Local +Z of the quad faces -x, towards the camera and the cloud.
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = (0, -1, 0), (0, 0, 1), (-1, 0, 0), (plane_x, 0.2, 0.5)
    scene = cloud_scene(seal)
    add_mesh(scene, quad(m, 8.0, 6.0), sr.Material(base_color=(1, 1, 1), metallic=1.0, roughness=0.0))
    image = sr.render(scene, cam, max_bounces=2)
    mirrored = sr.Camera(mirror_matrix(m[:3, 3], (1, 0, 0)) @ cam.matrix, W, H, fov_x_deg=cam.fov_x_deg)
    assert np.linalg.det(mirrored.matrix[:3, :3]) < 0
    direct = sr.render(cloud_scene(seal), mirrored)

    on_mirror, _ = ray_quad_hits(cam, m, 8.0, 6.0, margin=1e-3)
    assert on_mirror.mean() > 0.9
    assert (image.hits[on_mirror] == 0).all(), "camera rays must reach the mirror unobstructed"
    assert (direct.alpha[on_mirror] > 0.5).mean() > 0.3, "the mirror must show the seal"
    db = psnr(image.rgba[on_mirror][:, :3], direct.rgba[on_mirror][:, :3])
    print(f"mirror vs mirrored camera: {db:.1f} dB")
    assert db >= 35.0


def test_splats_through_a_glass_pane(seal):
    """A thin parallel glass pane (IOR 1.45, smooth) between the camera and the seal: the splats show through it
    as a direct render does, times the pane's transmittance (1 - F)/(1 + F) at each ray's incidence (Fresnel at
    both faces and the internal reflections; the lateral offset through 2 cm of glass is a tenth of a pixel)."""
    cam = camera_facing_seal()
    axial = 2.0
    front = cam.matrix @ translate(0, 0, -axial)
    back = cam.matrix @ translate(0, 0, -axial - 0.02) @ np.diag([1.0, -1.0, -1.0, 1.0])  # faces away
    glass = sr.Material(base_color=(1, 1, 1), transmission=1.0, roughness=0.0, ior=1.45)
    scene = cloud_scene(seal)
    add_mesh(scene, quad(front, 6.0, 6.0), glass)
    add_mesh(scene, quad(back, 6.0, 6.0), glass)
    spp = 32
    image = sr.render(scene, cam, spp=spp, max_bounces=8, transmission_bounces=8)
    direct = sr.render(cloud_scene(seal), cam, spp=spp)

    _, d = cam.pixel_rays()
    cos_i = np.abs(d @ cam.matrix[:3, 2])
    sin_t = np.sqrt(1 - cos_i ** 2) / 1.45
    cos_t = np.sqrt(1 - sin_t ** 2)
    rs = ((cos_i - 1.45 * cos_t) / (cos_i + 1.45 * cos_t)) ** 2
    rp = ((1.45 * cos_i - cos_t) / (1.45 * cos_i + cos_t)) ** 2
    f = (rs + rp) / 2
    transmittance = ((1 - f) / (1 + f))[..., None]
    seen = direct.alpha > 0.05
    assert seen.mean() > 0.2 and np.isfinite(image.rgba).all()
    expected = transmittance * direct.rgba[..., :3]
    db = psnr(image.rgba[..., :3], expected)
    ratio = image.rgba[seen][:, :3].mean() / expected[seen].mean()
    print(f"through glass: {db:.1f} dB against T_fresnel x direct, mean ratio {ratio:.4f}")
    assert db >= 30.0 and abs(ratio - 1) < 0.02
    # The pane is not invisible: without the Fresnel factor the match is measurably worse.
    assert abs(image.rgba[seen][:, :3].mean() / direct.rgba[seen][:, :3].mean() - 1) > 0.04


def test_mixed_scene_with_floor_mirror_and_glass_sphere(seal):
    """The seal on a mesh floor beside a mirror and a glass sphere, lit by a sun and the sky: finite, the same
    image for the same seed, and for a BVH built quickly (Scene's quick_build, as training's), and the splats are
    seen through the glass sphere (it changes when they go)."""
    lower, upper = bounds(seal, RDF_TO_BLENDER)
    floor = plane((0, 0, -0.62), 10.0)
    sphere = uv_sphere((1.0, -2.0, 0.1), 0.6, 48, 24)
    mirror_m = np.eye(4)
    mirror_m[:3, 0], mirror_m[:3, 1], mirror_m[:3, 2], mirror_m[:3, 3] = (0, -1, 0), (0, 0, 1), (-1, 0, 0), \
        (upper[0] + 0.5, 0.0, 0.6)

    def build(with_cloud: bool, quick_build: bool = False) -> sr.Scene:
        scene = sr.Scene(quick_build=quick_build)
        scene.add_material(sr.Material())
        if with_cloud:
            scene.add_cloud(seal, matrix=RDF_TO_BLENDER)
        add_mesh(scene, floor, sr.Material(base_color=(0.6, 0.6, 0.6), specular=0.0))
        add_mesh(scene, sphere, sr.Material(base_color=(1, 1, 1), transmission=1.0, roughness=0.0, ior=1.45))
        add_mesh(scene, quad(mirror_m, 3.0, 2.5), sr.Material(base_color=(0.95, 0.95, 0.95), metallic=1.0,
                                                               roughness=0.0))
        scene.add_light(sr.Light.sun((0.3, 0.4, -1.0), strength=2.0))
        scene.world = sr.World(color=(0.2, 0.22, 0.25))
        return scene

    cam = sr.Camera.look_at((1.6, -5.0, 0.6), (0.4, 0.0, 0.1), (0, 0, 1), 50, W, H)
    a = sr.render(build(True), cam, spp=8, transparent_background=False)
    b = sr.render(build(True), cam, spp=8, transparent_background=False)
    empty = sr.render(build(False), cam, spp=8, transparent_background=False)
    assert np.isfinite(a.rgba).all() and np.array_equal(a.rgba, b.rgba)
    quick = sr.render(build(True, quick_build=True), cam, spp=8, transparent_background=False)
    np.testing.assert_allclose(quick.rgba, a.rgba, atol=1e-5)
    on_sphere, _ = _sphere_pixels(cam, (1.0, -2.0, 0.1), 0.6)
    assert on_sphere.sum() > 30
    change = np.abs(a.rgba[on_sphere] - empty.rgba[on_sphere])[:, :3].mean()
    assert change > 0.02, f"the glass sphere should show the splats behind it (mean change {change:.4f})"


def _sphere_pixels(camera: sr.Camera, center, radius):
    o, d = camera.pixel_rays()
    oc = o - np.asarray(center, np.float64)
    b = np.einsum("hwc,hwc->hw", oc, d)
    disc = b * b - (np.einsum("hwc,hwc->hw", oc, oc) - radius ** 2)
    return disc > 0.05 * radius ** 2, -b - np.sqrt(np.maximum(disc, 0))


# --- shadows of splats on meshes ----------------------------------------------------------------------------

def shadow_reference(cloud: sr.GaussianCloud, matrix, origins, direction, alpha_min=1 / 255, alpha_max=0.99):
    """Transmittance from each origin along `direction` through the cloud, brute force in float64: the product
    of (1 - alpha) over every Gaussian whose peak lies ahead with alpha >= alpha_min."""
    inverse = np.linalg.inv(np.asarray(matrix, np.float64))
    o_obj = origins @ inverse[:3, :3].T + inverse[:3, 3]
    d_obj = inverse[:3, :3] @ np.asarray(direction, np.float64)
    mu = np.asarray(cloud.means, np.float64)
    scales = np.asarray(cloud.scales, np.float64)
    whitening = np.swapaxes(quaternions_to_matrices(cloud.rotations), 1, 2) / scales[:, :, None]
    log_opacity = np.log(np.maximum(np.asarray(cloud.opacities, np.float64), 1e-30))
    reach = BOUND_SIGMAS * scales.max(1)
    dw = np.einsum("nkj,j->nk", whitening, d_obj)
    dd = np.einsum("nk,nk->n", dw, dw)
    unit = d_obj / np.linalg.norm(d_obj)
    out = np.empty(len(origins))
    for i, o in enumerate(o_obj):
        rel = mu - o
        along = rel @ unit
        near = np.linalg.norm(rel - along[:, None] * unit, axis=1) < reach  # cheap pre-filter, then exact
        ow = np.einsum("nkj,nj->nk", whitening[near], -rel[near])
        t = -np.einsum("nk,nk->n", ow, dw[near]) / dd[near]
        closest = ow + t[:, None] * dw[near]
        alpha = np.minimum(alpha_max, np.exp(log_opacity[near] - 0.5 * np.einsum("nk,nk->n", closest, closest)))
        hit = (t > 0) & (alpha >= alpha_min)
        out[i] = np.prod(1 - alpha[hit])
    return out


def test_floor_is_darker_under_the_splats(seal):
    """The seal lifted 1 m above a floor in a low sun: the floor is darker where the sun's rays cross the splats,
    by exactly their transmittance (soft, not a yes/no test), and untouched beside them.

    Sun light only, one pixel-centre sample: a floor pixel's sunlight with the cloud over the same without it is
    the shadow ray's transmittance; only pixels whose camera ray meets no Gaussian count. The splats also light
    the floor themselves (their colour is emitted radiance, met by the floor's bounce rays): that part is the
    same at any sun strength (same seed, same rays), so the sunlight is the difference of two sun strengths."""
    lift = translate(0, 0, 1.0) @ RDF_TO_BLENDER
    floor = plane((1.5, 0, 0), (9.0, 6.0))
    sun_direction = (0.8, 0.0, -1.0)

    def build(with_cloud: bool, strength: float) -> sr.Scene:
        scene = sr.Scene()
        scene.add_material(sr.Material())
        if with_cloud:
            scene.add_cloud(seal, matrix=lift)
        add_mesh(scene, floor, sr.Material(base_color=(0.8, 0.8, 0.8), specular=0.0))
        scene.add_light(sr.Light.sun(sun_direction, strength=strength))
        return scene

    def sunlight(with_cloud: bool):
        images = [sr.render(build(with_cloud, strength), cam, max_bounces=0) for strength in (1.0, 3.0)]
        return images[1].rgba[..., 0] - images[0].rgba[..., 0], images[1]

    cam = sr.Camera.look_at((5.0, -2.5, 3.5), (2.0, 0.0, 0.0), (0, 0, 1), 50, W, H)
    lit, _ = sunlight(False)
    shadowed, shaded = sunlight(True)
    floor_seen = (shaded.hits == 0) & np.isfinite(shaded.depth) & (lit > 0.1)
    assert floor_seen.sum() > 500
    ratio = shadowed[floor_seen] / lit[floor_seen]
    assert ratio.max() <= 1 + 1e-6, "Gaussians may only take light away"
    assert (ratio < 0.5).mean() > 0.05, "a shadow of the seal must fall on the visible floor"
    assert ((ratio > 0.1) & (ratio < 0.9)).sum() > 20, "the shadow must be soft: partial transmittance"
    assert (ratio > 0.999).mean() > 0.3, "beside the shadow the floor is lit as without the splats"

    # Against a brute-force transmittance along the sun's direction, at a sample of floor pixels.
    o, d = cam.pixel_rays()
    points = (o + shaded.depth[..., None] * d)[floor_seen]
    rng = np.random.default_rng(0)
    pick = np.concatenate([rng.choice(np.flatnonzero(ratio < 0.999), 60, replace=False),
                           rng.choice(np.flatnonzero(ratio >= 0.999), 20, replace=False)])
    towards_sun = -np.asarray(sun_direction, np.float64) / np.linalg.norm(sun_direction)
    # Shadow rays leave 1e-4 (1 + max |p|) above the surface (path.cpp, offset_origin). That offset matters:
    # 3DGS Gaussians can be needle-thin, and moving a shadow ray by 0.3 mm changes its transmittance by percents.
    origins = points[pick] + np.array([0, 0, 1.0]) * (1e-4 * (1 + np.abs(points[pick]).max(1)))[:, None]
    expected = shadow_reference(seal, lift, origins, towards_sun)
    # Shadow rays stop (transmittance 0) once under transmittance_min = 1e-4.
    expected = np.where(expected < 1e-4, 0.0, expected)
    np.testing.assert_allclose(ratio[pick], expected, atol=1e-3)


# --- instancing ------------------------------------------------------------------------------------------

def test_cloud_instanced_twice_renders_twice_stored_once(seal):
    """One cloud added twice at two places renders both (each as when alone), and is stored once."""
    left, right = translate(-2.2, 0, 0) @ RDF_TO_BLENDER, translate(2.2, 0, 0) @ RDF_TO_BLENDER
    cam = sr.Camera.look_at((0, -9.0, 2.0), (0, 0, 0.3), (0, 0, 1), 50, W, H)
    twice = sr.Scene()
    twice.add_cloud(seal, matrix=left)
    twice.add_cloud(seal, matrix=right)
    alone = [cloud_scene(seal, left), cloud_scene(seal, right)]
    images = [sr.render(s, cam) for s in alone]
    both = sr.render(twice, cam)
    assert min((img.alpha > 0.5).sum() for img in images) > 50
    assert ((images[0].alpha > 0) & (images[1].alpha > 0)).sum() == 0, "the two copies must not overlap on screen"
    np.testing.assert_allclose(both.rgba, images[0].rgba + images[1].rgba, atol=1e-6)
    assert both.hits.sum() == images[0].hits.sum() + images[1].hits.sum()

    once = cloud_scene(seal, left)
    copied = sr.GaussianCloud(seal.means.copy(), seal.scales.copy(), seal.rotations.copy(), seal.opacities.copy(),
                              seal.sh.copy())
    separate = sr.Scene()
    separate.add_cloud(seal, matrix=left)
    separate.add_cloud(copied, matrix=right)
    assert twice.memory_bytes == once.memory_bytes > 0
    assert twice.gaussian_count == len(seal)
    assert separate.memory_bytes >= 2 * once.memory_bytes * 0.99


def test_instance_matrix_is_exact_under_non_uniform_scale(seal):
    """A rotated, non-uniformly scaled instance renders as the cloud with that transform baked into its
    Gaussians (splatray.transform; the seal's colours are view-independent, SH degree 0)."""
    assert seal.sh.shape[1] == 1
    angle = np.radians(30)
    rotation = np.eye(4)
    rotation[:2, :2] = [[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]
    matrix = translate(0.3, 0.2, 0.1) @ rotation @ np.diag([1.4, 0.8, 1.1, 1.0]) @ RDF_TO_BLENDER
    cam = camera_facing_seal()
    instanced = sr.render(cloud_scene(seal, matrix), cam)
    baked = sr.render(cloud_scene(transform_cloud(seal, matrix), np.eye(4)), cam)
    assert (baked.alpha > 0.5).mean() > 0.1
    db = psnr(instanced.rgba, baked.rgba)
    print(f"instanced vs baked: {db:.1f} dB")
    assert db > 50.0


@pytest.mark.skipif("stochastic" not in sr.METHODS, reason="method 'stochastic' is not in this build")
def test_stochastic_converges_to_kbuffer(seal):
    """`stochastic` (each Gaussian accepted with probability alpha) averages to `kbuffer` at high spp: the
    composite itself (a linear cloud; for a display-referred one each sample decodes one splat, which converges to
    the splats decoded one by one, docs/rendering_model.md)."""
    cam = camera_facing_seal(48, 36)
    scene = cloud_scene(seal, color_space="linear")
    # The same spp for the reference: both then integrate the pixel over the same sub-pixel positions.
    low = psnr(sr.render(scene, cam, method="stochastic", spp=8).rgba, sr.render(scene, cam, spp=8).rgba)
    high = psnr(sr.render(scene, cam, method="stochastic", spp=128).rgba, sr.render(scene, cam, spp=128).rgba)
    print(f"stochastic vs kbuffer: {low:.1f} dB at 8 spp, {high:.1f} dB at 128 spp")
    # Unbiased Monte Carlo: the error's variance falls as 1/spp, 12 dB for 16x the samples.
    assert high > low + 9 and high > 36


# --- meshes alone: hit distances against embreex --------------------------------------------------------

def test_mesh_depth_matches_embreex():
    """The depth pass of a random triangle soup (distance along the unit ray, pixel-centre rays) equals the
    hit distance embreex (Embree 4) reports for the same rays, and both miss the same pixels; also through an
    instance matrix with non-uniform scale, against the pre-transformed triangles."""
    rtcore_scene = pytest.importorskip("embreex.rtcore_scene", reason="pip install embreex==4.4.0.post1")
    from embreex.mesh_construction import TriangleMesh

    vertices, triangles = random_triangle_soup(3000, seed=3)
    matrix = translate(0.2, -0.1, 0.3) @ np.diag([1.3, 0.7, 1.0, 1.0])
    cam = sr.Camera.look_at((5, -6, 4), (0, 0, 0), (0, 0, 1), 50, 96, 72)
    o, d = cam.pixel_rays()
    for m in (np.eye(4), matrix):
        world = (vertices.astype(np.float64) @ m[:3, :3].T + m[:3, 3]).astype(np.float32)
        oracle = rtcore_scene.EmbreeScene()
        TriangleMesh(oracle, world, triangles.astype(np.int32))
        result = oracle.run(o.reshape(-1, 3).astype(np.float32), d.reshape(-1, 3).astype(np.float32), output=1)
        hit = (result["primID"] >= 0).reshape(cam.height, cam.width)
        tfar = result["tfar"].reshape(cam.height, cam.width)

        scene = sr.Scene()
        scene.add_material(sr.Material())
        scene.add_mesh(vertices, triangles, matrix=m)
        image = sr.render(scene, cam, max_bounces=0)
        assert 0.3 < hit.mean() < 0.95
        assert np.array_equal(np.isfinite(image.depth), hit)
        np.testing.assert_allclose(image.depth[hit], tfar[hit], rtol=1e-5)
        # The normal pass is the face normal turned towards the camera (flat mesh).
        ng = result["Ng"].reshape(cam.height, cam.width, 3)[hit].astype(np.float64)
        ng /= np.linalg.norm(ng, axis=1, keepdims=True)
        ng *= -np.sign(np.einsum("nc,nc->n", ng, d[hit]))[:, None]
        agree = np.einsum("nc,nc->n", ng, image.normal[hit]) > 0.9999
        assert agree.mean() > 0.999
