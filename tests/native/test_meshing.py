"""Splats to a textured mesh (splatray.meshing, `python -m splatray mesh`): the engine's median depth and given-ray
cameras it stands on; the surface of flat Gaussians laid on a sphere and a box against the analytic surface; the
xatlas atlas; the baked colours; bad input."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy.sparse import coo_matrix
from scipy.spatial import cKDTree
from scipy.sparse.csgraph import connected_components
from skimage.draw import polygon

import splatray as sr
from splatray.cli import main
from splatray.meshing import MeshSettings, mesh_cloud, save_mesh
from splatray.meshing.texture import unwrap

from mesh_fixtures import box_points, flat_cloud, sphere_points

# Colours on the 8-bit grid, one per quadrant of (sign x, sign z) on the sphere.
PATCH_COLOURS = np.array([[200, 40, 30], [30, 160, 60], [40, 60, 210], [230, 210, 50]]) / 255


def layers(opacities, depths=(5.0, 6.0)):
    """Wide flat Gaussians facing a camera at z = 5 on the z axis, one per layer at distance `depths`."""
    n = len(opacities)
    means = np.array([[0, 0, 5 - d] for d in depths[:n]], float)
    return sr.GaussianCloud.from_colors(means, np.tile([5.0, 5.0, 1e-3], (n, 1)), np.tile([1.0, 0, 0, 0], (n, 1)),
                                        np.array(opacities, float), np.full((n, 3), 0.5))


def test_median_depth_is_where_the_transmittance_crosses_one_half():
    camera = sr.Camera.look_at((0, 0, 5), (0, 0, 0), (0, 1, 0), 20, 8, 8)
    along = 1 / -camera.pixel_rays()[1][..., 2]  # distance along each pixel's ray per unit of depth
    for method in ("kbuffer", "exact"):
        # 0.4 then 0.4: T = 0.6 after the first layer, 0.36 after the second; 0.6 alone: T = 0.4 at once.
        crossed_second = sr.render(layers([0.4, 0.4]), camera, method=method, outputs=("median_depth", "depth"))
        np.testing.assert_allclose(crossed_second.median_depth, 6.0 * along, rtol=1e-5)
        assert (crossed_second.depth < 5.7 * along).all()  # the alpha-weighted mean depth is another thing
        np.testing.assert_allclose(sr.render(layers([0.6, 0.4]), camera, method=method,
                                             outputs=("median_depth",)).median_depth, 5.0 * along, rtol=1e-5)
        assert np.isinf(sr.render(layers([0.3]), camera, method=method, outputs=("median_depth",)).median_depth).all()
    # The volume method, through a thin dense layer: its median lies with its mean depth, inside the layer.
    thick = sr.GaussianCloud.from_colors([[0, 0, 0]], [[5.0, 5.0, 0.05]], [[1.0, 0, 0, 0]], [0.99], [[0.5] * 3])
    volume = sr.render(thick, camera, method="volume", density_scale=50, outputs=("median_depth", "depth"))
    assert (np.abs(volume.median_depth - volume.depth) < 0.01).all()
    assert (np.abs(volume.median_depth - 5.0 * along) < 0.1).all()


def test_a_camera_of_given_rays_traces_them():
    points, normals, spacing = sphere_points(2000)
    cloud = flat_cloud(points, normals, spacing)
    pinhole = sr.Camera.look_at((0.3, 0.2, 3.5), (0, 0, 0), (0, 1, 0), 45, 24, 16)
    origins, directions = pinhole.pixel_rays()
    given = sr.Camera.from_rays(origins, directions)
    np.testing.assert_allclose(sr.render(cloud, given).rgba, sr.render(cloud, pinhole).rgba, atol=2e-5)
    # Each ray's range is its own: rays stopped before the sphere see nothing of it.
    far = np.where(np.arange(24)[None, :] < 12, 1.0, np.inf) * np.ones((16, 1))
    stopped = sr.render(cloud, sr.Camera.from_rays(origins, directions, 0.0, far), outputs=("rgba",)).rgba
    assert (stopped[:, :12, 3] == 0).all() and stopped[:, 12:, 3].max() > 0.9
    with pytest.raises(ValueError, match="1e18"):
        sr.Camera.from_rays(origins + 2e18, directions).native()
    with pytest.raises(ValueError, match="tnear <= tfar"):
        sr.Camera.from_rays(origins, directions, 2.0, 1.0)
    with pytest.raises(ValueError, match="not zero"):
        sr.Camera.from_rays(origins, 0 * directions)


def sample_surface(mesh: trimesh.Trimesh, count: int) -> np.ndarray:
    return trimesh.sample.sample_surface(mesh, count, seed=1)[0]


def chamfer(mesh: trimesh.Trimesh, distance_to_surface, surface_samples: np.ndarray) -> float:
    """Mean of accuracy (mesh -> analytic surface, exact) and completeness (analytic surface -> mesh, exact)."""
    accuracy = np.abs(distance_to_surface(sample_surface(mesh, 20000))).mean()
    return (accuracy + distance_to_mesh(mesh, surface_samples).mean()) / 2


def distance_to_mesh(mesh: trimesh.Trimesh, points: np.ndarray, candidates: int = 12) -> np.ndarray:
    """Exact distance from each point to the nearest of the `candidates` triangles whose centroids are nearest."""
    _, nearest = cKDTree(mesh.triangles_center).query(points, candidates)
    corners = mesh.triangles[nearest.ravel()]
    closest = trimesh.triangles.closest_point(corners, np.repeat(points, candidates, 0))
    return np.linalg.norm(closest - np.repeat(points, candidates, 0), axis=1).reshape(-1, candidates).min(1)


@pytest.fixture(scope="module")
def painted_sphere():
    points, normals, spacing = sphere_points(6000)
    patch = (points[:, 0] > 0).astype(int) + 2 * (points[:, 2] > 0)
    cloud = flat_cloud(points, normals, spacing, colors=PATCH_COLOURS[patch])
    settings = MeshSettings(resolution=96, views=24, triangles=8000, texture=256)
    return mesh_cloud(cloud, settings), settings


def welded(mesh) -> trimesh.Trimesh:
    return trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)


def test_the_sphere_is_found(painted_sphere):
    mesh = welded(painted_sphere[0])
    assert len(mesh.faces) <= 8000
    samples = sphere_points(4000)[0]
    assert chamfer(mesh, lambda p: np.linalg.norm(p, axis=1) - 1, samples) <= 0.01
    assert mesh.area == pytest.approx(4 * np.pi, rel=0.02)
    assert mesh.volume > 0  # the faces wind outward


def test_the_box_is_found():
    points, normals, spacing = box_points(40)
    mesh = welded(mesh_cloud(flat_cloud(points, normals, spacing),
                             MeshSettings(resolution=96, views=24, triangles=20000, texture=128)))

    def box_distance(p):
        q = np.abs(p) - 1
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)

    rng = np.random.default_rng(2)
    on_box = rng.uniform(-1, 1, (4000, 3))
    axis = rng.integers(0, 3, 4000)
    on_box[np.arange(4000), axis] = np.sign(rng.uniform(-1, 1, 4000))
    assert chamfer(mesh, box_distance, on_box) <= 0.01
    assert mesh.area == pytest.approx(24, rel=0.02)


def overlapping_texels(faces, uvs, size) -> int:
    """Texels that two charts claim: charts are triangles joined through shared UV vertices, each triangle drawn
    by scikit-image."""
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(len(uvs),) * 2)
    count, vertex_chart = connected_components(graph, directed=False)
    assert count > 1
    owner = np.full((size, size), -1)
    overlaps = 0
    for face in faces:
        uv = uvs[face]
        rows, columns = polygon((1 - uv[:, 1]) * size - 0.5, uv[:, 0] * size - 0.5, (size, size))
        chart = vertex_chart[face[0]]
        overlaps += int(((owner[rows, columns] != -1) & (owner[rows, columns] != chart)).sum())
        owner[rows, columns] = chart
    assert (owner >= 0).mean() > 0.3  # the packing uses the image
    return overlaps


def test_the_charts_lie_in_the_image_and_do_not_overlap(painted_sphere):
    mesh, settings = painted_sphere
    assert (mesh.uvs >= 0).all() and (mesh.uvs <= 1).all()
    assert overlapping_texels(mesh.faces, mesh.uvs, settings.texture) == 0
    # A mesh unwrapped in blocks (3 x 3 tiles here), as large ones are.
    welded_mesh = welded(mesh)
    source, faces, uvs = unwrap(welded_mesh.vertices, welded_mesh.faces, welded_mesh.vertex_normals, 512, 4,
                                block_triangles=1000)
    assert (uvs >= 0).all() and (uvs <= 1).all()
    np.testing.assert_array_equal(welded_mesh.vertices[source][faces].shape, (len(welded_mesh.faces), 3, 3))
    assert overlapping_texels(faces, uvs, 512) == 0


def test_the_texture_shows_the_patch_colours(painted_sphere, tmp_path):
    mesh, settings = painted_sphere
    save_mesh(mesh, tmp_path / "sphere.glb")
    loaded = trimesh.load(tmp_path / "sphere.glb", force="mesh", process=False)
    texture = np.asarray(loaded.visual.material.baseColorTexture.convert("RGB"), float) / 255
    size = texture.shape[0]
    # The texel under each triangle's centroid, for the triangles that cover a texel or more (xatlas gives the
    # slivers that decimation leaves no area in the atlas).
    uv = loaded.visual.uv[loaded.faces]
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    uv_area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]) * size * size
    centre, position = uv.mean(1), loaded.vertices[loaded.faces].mean(1)
    texel = texture[np.clip(((1 - centre[:, 1]) * size).astype(int), 0, size - 1),
                    np.clip((centre[:, 0] * size).astype(int), 0, size - 1)]
    away = (np.minimum(np.abs(position[:, 0]), np.abs(position[:, 2])) > 0.15) & (uv_area >= 1)
    patch = (position[:, 0] > 0).astype(int) + 2 * (position[:, 2] > 0)
    assert away.sum() > 1000
    assert np.abs(texel[away] - PATCH_COLOURS[patch[away]]).max() <= 2 / 255


def test_a_linear_cloud_s_texture_is_srgb_encoded():
    # A linear cloud's composite is scene-referred: the texture, an 8-bit colour image, holds it sRGB-encoded.
    linear = np.array([0.5, 0.2, 0.05])
    points, normals, spacing = sphere_points(1500)
    cloud = flat_cloud(points, normals, spacing, colors=np.tile(linear, (len(points), 1)))
    mesh = mesh_cloud(cloud, MeshSettings(resolution=32, views=8, triangles=500, texture=64), "linear")
    encoded = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1 / 2.4) - 0.055)
    assert np.abs(mesh.texture / 255 - encoded).max() <= 2 / 255


def small_sphere_file(tmp_path, opacity=0.95):
    points, normals, spacing = sphere_points(1500)
    path = tmp_path / "sphere.ply"
    sr.save(flat_cloud(points, normals, spacing, opacity=opacity), path)
    return path


QUICK = ["--resolution", "32", "--views", "8", "--texture", "64", "--quiet"]


def test_the_command_writes_each_format(tmp_path):
    cloud = small_sphere_file(tmp_path)
    for name in ("m.glb", "m.obj", "m.ply"):
        assert main(["mesh", str(cloud), "--out", str(tmp_path / name), "--triangles", "500"] + QUICK) == 0
    glb = trimesh.load(tmp_path / "m.glb", force="mesh")
    assert len(glb.faces) <= 500 and glb.visual.material.baseColorTexture.size == (64, 64)
    obj = trimesh.load(tmp_path / "m.obj", force="mesh")
    assert obj.visual.uv.shape == (len(obj.vertices), 2) and Image.open(tmp_path / "m.png").size == (64, 64)
    assert "map_Kd m.png" in (tmp_path / "m.mtl").read_text()
    ply = trimesh.load(tmp_path / "m.ply", force="mesh")
    assert ply.is_watertight and ply.visual.vertex_colors.shape == (len(ply.vertices), 4)


@pytest.mark.parametrize("arguments, message", [
    (["--triangles", "99"], "triangles 99 must be at least 100"),
    (["--texture", "16385"], "texture 16385 must be in"),
    (["--voxel", "-1"], "voxel -1.0 must be a positive size"),
])
def test_bad_settings_are_refused_before_any_work(tmp_path, capsys, arguments, message):
    cloud = small_sphere_file(tmp_path)
    assert main(["mesh", str(cloud), "--out", str(tmp_path / "m.obj")] + QUICK + arguments) == 1
    assert message in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sphere.ply"]


def test_a_cloud_without_a_surface_is_an_error_and_writes_nothing(tmp_path, capsys):
    faint = small_sphere_file(tmp_path, opacity=0.05)  # no ray's transmittance ever falls to one half
    assert main(["mesh", str(faint), "--out", str(tmp_path / "m.glb")] + QUICK) == 1
    assert "no surface at voxel size" in capsys.readouterr().err
    empty = sr.GaussianCloud.from_colors(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4)), np.zeros(0),
                                         np.zeros((0, 3)))
    with pytest.raises(ValueError, match="the cloud is empty"):
        mesh_cloud(empty)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sphere.ply"]


def test_a_cancel_stops_the_work(tmp_path):
    points, normals, spacing = sphere_points(1500)
    stages = []

    def progress(stage, fraction):
        stages.append(stage)
        return stage != "unwrap"

    with pytest.raises(sr.RenderCancelled, match="unwrap"):
        mesh_cloud(flat_cloud(points, normals, spacing), MeshSettings(resolution=32, views=8, texture=64),
                   progress=progress)
    assert "views" in stages and "bake" not in stages
