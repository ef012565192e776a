"""COLMAP and instant-ngp datasets, checked against the NeRF-synthetic loader and against COLMAP's own projection;
undistortion against analytic images; their errors; initialisation from points; the opacity-reset schedule
and its Adam restart.

The fixtures are written here: lego_200's cameras converted (by this file's own quaternion and axis code) into
COLMAP text and binary models and an instant-ngp transforms.json, with random points around the model.
"""

from __future__ import annotations

import json
import math
import struct

import numpy as np
import OpenImageIO as oiio
import pytest

import splatray as sr
from splatray.cli import main
from splatray.cloud import SH_C0
from splatray.datasets import load_colmap, load_dataset, load_instant_ngp, load_nerf_synthetic
from splatray.train.neighbours import neighbour_distances
from splatray.train.trainer import TrainConfig, Trainer

VIEWS = 6
POINTS = 300
MODEL_IDS = {"SIMPLE_PINHOLE": 0, "PINHOLE": 1, "SIMPLE_RADIAL": 2, "RADIAL": 3, "OPENCV": 4,
             "OPENCV_FISHEYE": 5, "FULL_OPENCV": 6, "FOV": 7}


# --- independent conversions ----------------------------------------------------------------------------------

def rotation_to_quaternion(r: np.ndarray) -> np.ndarray:
    """w, x, y, z of a rotation matrix (Shepperd's method)."""
    trace = np.trace(r)
    if trace > 0:
        s = 2 * math.sqrt(1 + trace)
        q = [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2 * math.sqrt(1 + r[i, i] - r[j, j] - r[k, k])
        q = [0.0] * 4
        q[0] = (r[k, j] - r[j, k]) / s
        q[1 + i], q[1 + j], q[1 + k] = s / 4, (r[j, i] + r[i, j]) / s, (r[k, i] + r[i, k]) / s
    return np.array(q) * (1 if q[0] >= 0 else -1)


def world_to_opencv(camera_to_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """COLMAP's R, t (x_cam = R x_world + t, camera x right, y down, z forward) of an OpenGL camera matrix."""
    rotation = camera_to_world[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    r = rotation.T
    return r, -r @ camera_to_world[:3, 3]


def colmap_project(r, t, fx, fy, cx, cy, points):
    """Pixel coordinates (continuous, top-left pixel centre at 0.5) and depths of points, COLMAP's way."""
    local = points @ r.T + t
    return fx * local[:, 0] / local[:, 2] + cx, fy * local[:, 1] / local[:, 2] + cy, local[:, 2]


# --- writers --------------------------------------------------------------------------------------------------

def write_text_model(model, cameras, images, points, colors) -> None:
    model.mkdir(parents=True, exist_ok=True)
    lines = ["# Camera list with one line of data per camera:", "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
             f"# Number of cameras: {len(cameras)}"]
    lines += [f"{cid} {model_name} {w} {h} " + " ".join(repr(float(p)) for p in params)
              for cid, model_name, w, h, params in cameras]
    (model / "cameras.txt").write_text("\n".join(lines) + "\n")
    lines = ["# Image list with two lines of data per image:", "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, "
             "NAME", "#   POINTS2D[] as (X, Y, POINT3D_ID)"]
    for iid, q, t, cid, name in images:
        lines.append(f"{iid} " + " ".join(repr(float(v)) for v in (*q, *t)) + f" {cid} {name}")
        lines.append("" if iid % 2 else "12.5 7.25 -1 30.0 40.0 2")  # empty and non-empty POINTS2D lines
    (model / "images.txt").write_text("\n".join(lines) + "\n")
    lines = ["# 3D point list with one line of data per point:",
             "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)"]
    lines += [f"{i + 1} {p[0]!r} {p[1]!r} {p[2]!r} {c[0]} {c[1]} {c[2]} 0.5 1 0 2 1"
              for i, (p, c) in enumerate(zip(points.tolist(), colors.tolist()))]
    (model / "points3D.txt").write_text("\n".join(lines) + "\n")


def write_binary_model(model, cameras, images, points, colors) -> None:
    model.mkdir(parents=True, exist_ok=True)
    data = struct.pack("<Q", len(cameras))
    for cid, model_name, w, h, params in cameras:
        data += struct.pack("<iiQQ", cid, MODEL_IDS[model_name], w, h) + struct.pack(f"<{len(params)}d", *params)
    (model / "cameras.bin").write_bytes(data)
    data = struct.pack("<Q", len(images))
    for iid, q, t, cid, name in images:
        data += struct.pack("<i7di", iid, *q, *t, cid) + name.encode() + b"\0"
        data += struct.pack("<Q", 2) + struct.pack("<ddqddq", 12.5, 7.25, -1, 30.0, 40.0, 2)
    (model / "images.bin").write_bytes(data)
    data = struct.pack("<Q", len(points))
    for i, (p, c) in enumerate(zip(points, colors)):
        data += struct.pack("<Q3d3BdQ", i + 1, *p, *c, 0.5, 2) + struct.pack("<iiii", 1, 0, 2, 1)
    (model / "points3D.bin").write_bytes(data)


@pytest.fixture(scope="module")
def lego(data_dir):
    """lego_200's first training views (NeRF-synthetic loader), its focal length, and random scene points."""
    folder = data_dir / "lego_200"
    views = load_nerf_synthetic(folder, "train", max_views=VIEWS)
    document = json.loads((folder / "transforms_train.json").read_text())
    files = [folder / (frame["file_path"] + ".png") for frame in document["frames"][:VIEWS]]
    focal = 100 / math.tan(document["camera_angle_x"] / 2)
    rng = np.random.default_rng(3)
    points = rng.uniform(-0.7, 0.7, (POINTS, 3))
    colors = rng.integers(0, 256, (POINTS, 3))
    return views, files, focal, points, colors


def make_colmap(folder, lego, binary=False, model_name="PINHOLE", params=None, edit_images=None):
    """A COLMAP dataset of the lego views: sparse/0/ and images/ (symlinks to the shared images)."""
    views, files, focal, points, colors = lego
    params = params or {"PINHOLE": [focal, focal, 100, 100], "SIMPLE_PINHOLE": [focal, 100, 100]}[model_name]
    cameras = [(1, model_name, 200, 200, params)]
    images = []
    for i, (view, path) in enumerate(zip(views, files)):
        r, t = world_to_opencv(view.camera.matrix)
        images.append((i + 1, rotation_to_quaternion(r), t, 1, path.name))
    images = images[::-1]  # the loader sorts by name
    if edit_images:
        edit_images(images)
    (folder / "images").mkdir(parents=True, exist_ok=True)
    for path in files:
        (folder / "images" / path.name).symlink_to(path)
    (write_binary_model if binary else write_text_model)(folder / "sparse" / "0", cameras, images, points, colors)
    return folder


def assert_same_cameras(loaded, reference):
    assert [v.name.split(".")[0] for v in loaded] == [v.name for v in reference]
    for a, b in zip(loaded, reference):
        np.testing.assert_allclose(a.camera.position, b.camera.position, atol=2e-6)  # lego: float32 poses
        (a_origin, a_dirs), (b_origin, b_dirs) = a.camera.pixel_rays(), b.camera.pixel_rays()
        np.testing.assert_allclose(a_origin, b_origin, atol=2e-6)
        np.testing.assert_allclose(a_dirs, b_dirs, atol=2e-6)


# --- the same cameras as NeRF-synthetic -----------------------------------------------------------------------

@pytest.mark.parametrize("binary", [False, True], ids=["text", "binary"])
@pytest.mark.parametrize("model_name", ["PINHOLE", "SIMPLE_PINHOLE"])
def test_colmap_matches_nerf_synthetic(lego, tmp_path, binary, model_name):
    folder = make_colmap(tmp_path / "colmap", lego, binary, model_name)
    scene = load_colmap(folder)
    views, _, _, points, colors = lego
    by_name = sorted(views, key=lambda v: v.name + ".png")
    assert_same_cameras(scene.views, by_name)
    for a, b in zip(scene.views, by_name):
        np.testing.assert_array_equal(a.image, b.image)  # a pinhole camera: the image is not resampled
    np.testing.assert_array_equal(scene.points, points)
    np.testing.assert_allclose(scene.colors, colors / 255, atol=1e-7)


def test_colmap_rays_go_through_colmap_projections(lego, tmp_path):
    """Off-centre principal point, fx == fy: the ray through COLMAP's projection of a point hits the point."""
    views, _, focal, points, _ = lego
    fx, cx, cy = 0.9 * focal, 83.0, 117.5
    folder = make_colmap(tmp_path / "colmap", lego, params=[fx, fx, cx, cy])
    scene = load_colmap(folder)
    images = {v.name for v in scene.views}
    checked = 0
    for view, reference in zip(scene.views, sorted(views, key=lambda v: v.name + ".png")):
        r, t = world_to_opencv(reference.camera.matrix)
        u, v, depth = colmap_project(r, t, fx, fx, cx, cy, points[:20])
        for ui, vi, point in zip(u, v, points[:20]):
            if not (0 <= ui < 200 and 0 <= vi < 200):
                continue
            col, row = int(ui), int(vi)
            origins, directions = view.camera.pixel_rays(offsets=(ui - col, vi - row))
            to_point = point - origins[row, col]
            to_point /= np.linalg.norm(to_point)
            # lego's float32 poses are orthonormal to about 1e-7: so are the two conversions of them.
            assert np.linalg.norm(np.cross(directions[row, col], to_point)) < 1e-6
            checked += 1
    assert checked > 50 and len(images) == VIEWS


def test_binary_model_equals_text_model(lego, tmp_path):
    text = load_colmap(make_colmap(tmp_path / "text", lego, params=[300.0, 300.0, 97.0, 104.0]))
    binary = load_colmap(make_colmap(tmp_path / "binary", lego, True, params=[300.0, 300.0, 97.0, 104.0]))
    for a, b in zip(text.views, binary.views):
        np.testing.assert_array_equal(a.camera.matrix, b.camera.matrix)
        assert (a.camera.fov_x_deg, a.camera.shift_x, a.camera.shift_y) == \
            (b.camera.fov_x_deg, b.camera.shift_x, b.camera.shift_y)
    np.testing.assert_array_equal(text.points, binary.points)


def make_instant_ngp(folder, lego, intrinsics=None, edit=None):
    views, files, focal, _, _ = lego
    folder.mkdir(parents=True, exist_ok=True)
    document = {"fl_x": focal, "fl_y": focal, "cx": 100.0, "cy": 100.0, "w": 200, "h": 200, "aabb_scale": 4,
                **(intrinsics or {}),
                "frames": [{"file_path": f"images/{path.name}", "transform_matrix": view.camera.matrix.tolist()}
                           for view, path in zip(views, files)]}
    if edit:
        edit(document)
    (folder / "images").mkdir(exist_ok=True)
    for path in files:
        if not (folder / "images" / path.name).exists():
            (folder / "images" / path.name).symlink_to(path)
    (folder / "transforms.json").write_text(json.dumps(document))
    return folder


def test_instant_ngp_matches_nerf_synthetic(lego, tmp_path):
    views = load_instant_ngp(make_instant_ngp(tmp_path / "ngp", lego))
    assert_same_cameras(views, lego[0])
    for a, b in zip(views, lego[0]):
        np.testing.assert_array_equal(a.image, b.image)


def test_load_dataset_detects_and_splits(lego, tmp_path):
    ngp = load_dataset(make_instant_ngp(tmp_path / "ngp", lego), test_every=3)
    assert ngp.format == "instant_ngp" and ngp.axes == "BLENDER" and ngp.points is None
    assert [v.name for v in ngp.test] == [lego[0][0].name + ".png", lego[0][3].name + ".png"]
    assert len(ngp.train) == 4 and ngp.test_split == "test"
    colmap = load_dataset(make_colmap(tmp_path / "colmap", lego, binary=True))
    assert colmap.format == "colmap" and colmap.axes == "RDF" and len(colmap.points) == POINTS
    assert len(colmap.train) == len(colmap.test) == VIEWS and colmap.test_split == "train"  # fewer than 8 views
    with pytest.raises(ValueError, match=r"not a dataset folder: transforms_train\.json: no such file"):
        load_dataset(tmp_path)


def test_downscaled_images_scale_the_intrinsics(lego, tmp_path):
    folder = make_colmap(tmp_path / "colmap", lego)
    reference = load_colmap(folder).views[0]
    (folder / "images_2").mkdir()
    for path in (folder / "images").iterdir():
        half = oiio.ImageBufAlgo.resize(oiio.ImageBuf(str(path)), roi=oiio.ROI(0, 100, 0, 100, 0, 1, 0, 4))
        assert half.write(str(folder / "images_2" / path.name), "uint8")
    view = load_colmap(folder, images="images_2").views[0]
    assert (view.camera.width, view.camera.height) == (100, 100)
    assert view.camera.fov_x_deg == pytest.approx(reference.camera.fov_x_deg, abs=1e-12)


# --- undistortion ---------------------------------------------------------------------------------------------

WIDTH, HEIGHT = 64, 48


def analytic_colour(directions: np.ndarray) -> np.ndarray:
    """A smooth colour for every world direction (the scene at infinity)."""
    d = directions / np.linalg.norm(directions, axis=-1, keepdims=True)
    return np.stack([0.5 + 0.35 * np.sin(6 * d[..., 0] + 2 * d[..., 1]),
                     0.5 + 0.35 * np.cos(5 * d[..., 1] - 3 * d[..., 2]),
                     0.5 + 0.3 * np.sin(4 * d[..., 2] + 4 * d[..., 0])], -1).astype(np.float32)


def test_distort(model, p, x, y):
    """This test's own implementation of the COLMAP / OpenCV distortion models (ideal -> distorted)."""
    if model == "OPENCV_FISHEYE":
        r = np.hypot(x, y)
        theta = np.arctan(r)
        theta_d = theta * (1 + p[0] * theta ** 2 + p[1] * theta ** 4 + p[2] * theta ** 6 + p[3] * theta ** 8)
        scale = np.where(r > 0, theta_d / np.where(r > 0, r, 1), 1)
        return x * scale, y * scale
    k1, k2, p1, p2 = (list(p) + [0, 0, 0, 0])[:4]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2
    return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)


test_distort.__test__ = False  # a helper, not a test


def undistort_points(model, p, xd, yd):
    """Newton's method on test_distort (numerical Jacobian): the ideal coordinates of distorted ones."""
    x, y = xd.copy(), yd.copy()
    h = 1e-7
    for _ in range(30):
        fx, fy = test_distort(model, p, x, y)
        ex, ey = fx - xd, fy - yd
        ax, ay = [(a - b) / (2 * h) for a, b in zip(test_distort(model, p, x + h, y), test_distort(model, p, x - h, y))]
        bx, by = [(a - b) / (2 * h) for a, b in zip(test_distort(model, p, x, y + h), test_distort(model, p, x, y - h))]
        det = ax * by - bx * ay
        x, y = x - (by * ex - bx * ey) / det, y - (ax * ey - ay * ex) / det
    assert np.max(np.abs(np.stack(test_distort(model, p, x, y)) - np.stack([xd, yd]))) < 1e-10
    return x, y


def distorted_image(camera_to_world, fx, fy, cx, cy, model, distortion):
    """What a camera with this lens photographs of the analytic scene (float, no quantisation)."""
    u, v = np.meshgrid(np.arange(WIDTH) + 0.5, np.arange(HEIGHT) + 0.5)
    x, y = undistort_points(model, distortion, (u - cx) / fx, (v - cy) / fy)
    r, _ = world_to_opencv(camera_to_world)
    directions = np.stack([x, y, np.ones_like(x)], -1) @ r  # camera (OpenCV axes) to world: R^T d
    return analytic_colour(directions)


def write_exr(path, image) -> None:
    output = oiio.ImageOutput.create(str(path))
    assert output.open(str(path), oiio.ImageSpec(image.shape[1], image.shape[0], 3, oiio.FLOAT))
    assert output.write_image(np.ascontiguousarray(image))
    output.close()


def assert_sees_the_analytic_scene(view):
    _, directions = view.camera.pixel_rays()
    expected = analytic_colour(directions)
    error = np.abs(view.image - expected)
    assert error.max() < 2e-3 and error.mean() < 4e-4, (error.max(), error.mean())


DISTORTED = {
    "SIMPLE_RADIAL": ([58.0, 33.0, 23.0], [0.12]),
    "RADIAL": ([60.0, 32.0, 24.5], [-0.18, 0.03]),
    "OPENCV": ([62.0, 57.0, 31.5, 24.5], [-0.15, 0.02, 0.002, -0.003]),
    "OPENCV_FISHEYE": ([45.0, 45.0, 32.0, 24.0], [0.05, -0.01, 0.002, 0.0]),
    "PINHOLE": ([60.0, 52.0, 32.0, 24.0], []),  # non-square pixels: resampled onto square ones
}


@pytest.mark.parametrize("model_name", sorted(DISTORTED))
def test_colmap_lens_is_undistorted(tmp_path, model_name):
    intrinsics, distortion = DISTORTED[model_name]
    fx, fy = (intrinsics[0], intrinsics[0]) if len(intrinsics) == 3 else intrinsics[:2]
    cx, cy = intrinsics[-2:]
    model_for_test = "OPENCV_FISHEYE" if model_name == "OPENCV_FISHEYE" else "OPENCV"
    (tmp_path / "images").mkdir()
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.5, 0.5, (50, 3))
    images = []
    for i in range(3):
        matrix = sr.Camera.look_at((3 * math.cos(i), 3 * math.sin(i), 1.0), (0, 0, 0), (0, 0, 1), 50, 1, 1).matrix
        write_exr(tmp_path / "images" / f"{i}.exr", distorted_image(matrix, fx, fy, cx, cy, model_for_test,
                                                                    distortion))
        r, t = world_to_opencv(matrix)
        images.append((i + 1, rotation_to_quaternion(r), t, 1, f"{i}.exr"))
    write_text_model(tmp_path / "sparse", [(1, model_name, WIDTH, HEIGHT, intrinsics + distortion)], images, points,
                     np.zeros((50, 3), int))
    views = load_colmap(tmp_path).views
    assert len(views) == 3
    for view in views:
        assert_sees_the_analytic_scene(view)


def test_instant_ngp_lens_is_undistorted(tmp_path):
    fx, fy, cx, cy, distortion = 61.0, 59.0, 33.0, 23.5, [-0.12, 0.015, 0.001, 0.002]
    (tmp_path / "images").mkdir()
    frames = []
    for i in range(3):
        matrix = sr.Camera.look_at((3 * math.cos(i), 3 * math.sin(i), 1.0), (0, 0, 0), (0, 0, 1), 50, 1, 1).matrix
        write_exr(tmp_path / "images" / f"{i}.exr", distorted_image(matrix, fx, fy, cx, cy, "OPENCV", distortion))
        frames.append({"file_path": f"images/{i}.exr", "transform_matrix": matrix.tolist()})
    (tmp_path / "transforms.json").write_text(json.dumps({
        "fl_x": fx, "fl_y": fy, "cx": cx, "cy": cy, "w": WIDTH, "h": HEIGHT,
        **dict(zip(("k1", "k2", "p1", "p2"), distortion)), "frames": frames}))
    for view in load_instant_ngp(tmp_path):
        assert_sees_the_analytic_scene(view)


# --- bad datasets ---------------------------------------------------------------------------------------------

def test_missing_image_names_the_image(lego, tmp_path):
    folder = make_colmap(tmp_path / "colmap", lego)
    (folder / "images" / "r_2.png").unlink()
    with pytest.raises(ValueError, match=r"images\.txt: image 'r_2\.png' \(IMAGE_ID \d\): .*r_2\.png not found"):
        load_colmap(folder)


def test_mismatched_image_size_names_image_and_camera(lego, tmp_path):
    folder = make_colmap(tmp_path / "colmap", lego)
    path = folder / "images" / "r_2.png"
    small = oiio.ImageBufAlgo.resize(oiio.ImageBuf(str(path)), roi=oiio.ROI(0, 150, 0, 120, 0, 1, 0, 4))
    path.unlink()
    assert small.write(str(path), "uint8")
    with pytest.raises(ValueError, match=r"r_2\.png: image is 150x120, its camera \(CAMERA_ID 1 in cameras\.txt\) "
                                         r"is 200x200"):
        load_colmap(folder)


@pytest.mark.parametrize("name, field", [("cameras.bin", "camera 0"), ("images.bin", "image 3"),
                                         ("points3D.bin", "300 points need|point")])
def test_truncated_binary_names_file_and_field(lego, tmp_path, name, field):
    folder = make_colmap(tmp_path / "colmap", lego, binary=True)
    path = folder / "sparse" / "0" / name
    data = path.read_bytes()
    cut = {"cameras.bin": 20, "images.bin": len(data) * 2 // 3, "points3D.bin": len(data) // 2}[name]
    path.write_bytes(data[:cut])
    with pytest.raises(ValueError, match=rf"{name}: truncated: ({field})"):
        load_colmap(folder)


def test_binary_with_bytes_left_over(lego, tmp_path):
    folder = make_colmap(tmp_path / "colmap", lego, binary=True)
    path = folder / "sparse" / "0" / "cameras.bin"
    path.write_bytes(path.read_bytes() + b"\0" * 5)
    with pytest.raises(ValueError, match=r"cameras\.bin: 5 bytes left over"):
        load_colmap(folder)


@pytest.mark.parametrize("name, edit, message", [
    ("cameras.txt", lambda lines: lines[3].rsplit(" ", 1)[0],
     r"cameras\.txt: line 4: camera model PINHOLE has 4 PARAMS, got 3"),
    ("cameras.txt", lambda lines: lines[3].replace("PINHOLE", "PINHOL"),
     r"cameras\.txt: line 4: MODEL 'PINHOL' is not a COLMAP camera model"),
    ("cameras.txt", lambda lines: lines[3].replace("PINHOLE", "FOV") + " 0.1",
     r"CAMERA_ID 1: camera model FOV is not supported"),
    ("images.txt", lambda lines: " ".join(["5", "abc"] + lines[3].split()[2:]),
     r"images\.txt: line 4: QW 'abc' is not a number"),
    ("images.txt", lambda lines: " ".join(lines[3].split()[:8] + ["7", "r_5.png"]),
     r"images\.txt: image 'r_5\.png' \(IMAGE_ID \d\): CAMERA_ID 7 is not in cameras\.txt"),
    ("images.txt", lambda lines: " ".join(lines[3].split()[:9]),
     r"images\.txt: line 4: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME"),
    ("points3D.txt", lambda lines: "17 0.1 0.2",
     r"points3D\.txt: line 3: expected POINT3D_ID X Y Z R G B ERROR TRACK\[\]"),
    ("points3D.txt", lambda lines: lines[2].replace(" 0.5 1 0 2 1", " 0.5 1 0 2"),
     r"points3D\.txt: line 3: expected POINT3D_ID"),
])
def test_malformed_text_line_names_file_line_and_field(lego, tmp_path, name, edit, message):
    folder = make_colmap(tmp_path / "colmap", lego)
    path = folder / "sparse" / "0" / name
    lines = path.read_text().splitlines()
    index = {"cameras.txt": 3, "images.txt": 3, "points3D.txt": 2}[name]
    lines[index] = edit(lines)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=message):
        load_colmap(folder)


def _turn_camera(turn: np.ndarray, index: int):
    """Turns image `index`'s camera in place by a rotation of its own axes (its centre stays)."""
    def edit(images):
        iid, q, t, cid, name = images[index]
        from splatray.datasets.colmap import quaternion_to_matrix
        r = turn @ quaternion_to_matrix(q)
        images[index] = (iid, rotation_to_quaternion(r), turn @ t, cid, name)
    return edit


def test_camera_with_every_point_behind_it(lego, tmp_path):
    folder = make_colmap(tmp_path / "colmap", lego, edit_images=_turn_camera(np.diag([-1.0, 1.0, -1.0]), 2))
    with pytest.raises(ValueError, match=rf"images\.txt: image 'r_\d+\.png' \(IMAGE_ID 4\): all {POINTS} points are "
                                         r"behind the camera"):
        load_colmap(folder)


def test_camera_looking_away_from_every_point(lego, tmp_path):
    sideways = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])  # 90 degrees about the camera's y axis
    folder = make_colmap(tmp_path / "colmap", lego, edit_images=_turn_camera(sideways, 1))
    with pytest.raises(ValueError, match=rf"image 'r_\d+\.png' \(IMAGE_ID 5\): the camera looks away from the scene:"
                                         rf" none of the {POINTS} points is in its field of view"):
        load_colmap(folder)


def test_instant_ngp_camera_looking_away(lego, tmp_path):
    def turn(document):
        matrix = np.array(document["frames"][2]["transform_matrix"])
        matrix[:3, :3] = matrix[:3, :3] @ np.diag([-1.0, 1.0, -1.0])
        document["frames"][2]["transform_matrix"] = matrix.tolist()
    with pytest.raises(ValueError, match=r"transforms\.json: frame 2 \('r_\d+\.png'\): the camera looks away from "
                                         r"the scene"):
        load_instant_ngp(make_instant_ngp(tmp_path / "ngp", lego, edit=turn))


@pytest.mark.parametrize("intrinsics, edit, message", [
    ({"w": 100, "h": 100}, None, r"frame 0 \('images/r_\d+\.png'\): the image is 200x200, fields 'w' x 'h' say "
                                 r"100x100"),
    ({"fl_x": None, "fl_y": None}, None, r"frame 0 .*no focal length"),
    ({"fl_x": "wide"}, None, r"frame 0 .*field 'fl_x' is 'wide', not a finite number"),
    ({"k4": 0.1}, None, r"field 'k4' belongs to the fisheye model"),
    ({}, lambda d: d["frames"][1].update(file_path="images/missing"), r"frame 1: image 'images/missing' not found"),
    ({}, lambda d: d["frames"][1].update(transform_matrix=[[1, 0], [0, 1]]), r"frame 1: 'transform_matrix' is not"),
    ({}, lambda d: d.update(frames=[]), r"transforms\.json: field 'frames' is missing, empty or not a list"),
])
def test_instant_ngp_errors_name_frame_and_field(lego, tmp_path, intrinsics, edit, message):
    folder = make_instant_ngp(tmp_path / "ngp", lego, {k: v for k, v in intrinsics.items()}, edit)
    if intrinsics.get("fl_x", 0) is None:
        document = json.loads((folder / "transforms.json").read_text())
        del document["fl_x"], document["fl_y"]
        (folder / "transforms.json").write_text(json.dumps(document))
    with pytest.raises(ValueError, match=message):
        load_instant_ngp(folder)


def test_instant_ngp_corrupt_json(lego, tmp_path):
    folder = make_instant_ngp(tmp_path / "ngp", lego)
    (folder / "transforms.json").write_text('{"fl_x": 300, "frames": [')
    with pytest.raises(ValueError, match=r"transforms\.json: not valid JSON"):
        load_instant_ngp(folder)


# --- initialisation from points, and the opacity-reset schedule -----------------------------------------------

def brute_force_neighbours(points, k=3):
    distances = np.linalg.norm(points[:, None] - points[None], axis=-1)
    np.fill_diagonal(distances, np.inf)
    return np.sort(distances, axis=1)[:, :k]


def test_neighbour_distances_match_brute_force():
    rng = np.random.default_rng(5)
    points = np.concatenate([rng.normal(0, 1, (1500, 3)), rng.uniform(-0.1, 0.1, (500, 3)) + 3])
    points = np.concatenate([points, points[:10], [[40.0, 0, 0], [-30, 5, 0]]])  # duplicates, far outliers
    np.testing.assert_allclose(neighbour_distances(points), brute_force_neighbours(points), rtol=1e-12)
    np.testing.assert_array_equal(neighbour_distances(points[:2], k=3)[:, 1:], np.inf)  # fewer than k others


def test_points_initialise_the_gaussians(lego):
    views, _, _, points, colors = lego
    trainer = Trainer(views, TrainConfig(sh_degree=1), points, colors / 255)
    p = trainer.parameters
    np.testing.assert_allclose(p.means, points, atol=1e-6)
    np.testing.assert_allclose(p.sh[:, 0] * SH_C0 + 0.5, colors / 255, atol=1e-6)
    assert np.all(p.sh[:, 1:] == 0) and np.allclose(p.opacities(), 0.1)
    expected = np.sqrt((brute_force_neighbours(points) ** 2).mean(1))
    np.testing.assert_allclose(p.scales(), np.repeat(expected[:, None], 3, 1), rtol=1e-5)
    budget = Trainer(views, TrainConfig(budget=100), points, colors / 255).parameters
    assert len(budget) == 100 and np.isin(budget.means[:, 0], p.means[:, 0]).all()


def _opacity_after_control(views, iteration, **config):
    settings = dict(opacity_reset_interval=100, opacity_reset_recovery=1000, densify_from=10 ** 6,
                    densify_until=10 ** 6, initial_count=50)
    trainer = Trainer(views, TrainConfig(**{**settings, **config}))
    trainer.parameters.opacity_logits[:] = 3.0
    for moments in (trainer.adam.first, trainer.adam.second):
        for array in moments.values():
            array[...] = 1.0
    trainer.iteration = iteration
    return trainer


def _check_reset(trainer, resets: bool) -> None:
    """The opacities are reset, and their Adam moments zeroed (3DGS's restart), or neither; the other moments
    stay as they were."""
    assert (trainer.parameters.opacities().max() < 0.02) == resets
    for moments in (trainer.adam.first, trainer.adam.second):
        assert np.all(moments["opacity_logits"] == (0.0 if resets else 1.0))
        assert all(np.all(array == 1.0) for name, array in moments.items() if name != "opacity_logits")


@pytest.mark.parametrize("iterations, iteration, resets", [(5000, 100, True), (5000, 4000, True),
                                                           (5000, 4100, False), (1000, 100, False)])
def test_opacity_reset_never_fires_in_the_last_iterations(lego, iterations, iteration, resets):
    trainer = _opacity_after_control(lego[0], iteration, iterations=iterations)
    trainer.control_density()
    _check_reset(trainer, resets)


@pytest.mark.parametrize("densify_until, resets", [(3500, False), (4000, True)])
def test_opacity_reset_needs_density_control_after_it(lego, densify_until, resets):
    """A reset is for pruning what stays transparent: at iteration 3000 it fires only if density control runs
    for another opacity_reset_recovery (1000) iterations (the 20-minute lego run gained 1 dB without the reset
    that came 500 iterations before density control ended)."""
    trainer = _opacity_after_control(lego[0], 3000, iterations=7000, densify_until=densify_until,
                                     opacity_reset_interval=3000)
    trainer.control_density()
    _check_reset(trainer, resets)


@pytest.mark.parametrize("seconds, step_seconds, resets", [(10.0, 0.01, True), (95.0, 0.01, False),
                                                           (50.0, 0.1, False), (50.0, None, True)])
def test_opacity_reset_in_time_limited_runs(lego, seconds, step_seconds, resets):
    """A 100 s run that densifies throughout: a reset needs 1000 iterations' worth of the time left, at the recent
    step time, or at the average one (50 s over 3000 iterations) before any step was timed."""
    trainer = _opacity_after_control(lego[0], 3000 if step_seconds is None else 100, iterations=10 ** 6,
                                     max_seconds=100.0, opacity_reset_interval=100)
    trainer.seconds, trainer.step_seconds = seconds, step_seconds
    trainer.control_density()
    _check_reset(trainer, resets)


@pytest.mark.parametrize("seconds, densifying", [(0.0, True), (49.0, True), (51.0, False), (100.0, False)])
def test_time_limited_runs_anneal_and_densify_in_proportion(lego, seconds, densifying):
    """A 100 s run that will not reach its 7000 iterations: its schedules follow the time. Density control stops
    at half of it (densify_until / iterations = 3500 / 7000), and the means' learning rate decays to its final
    value at the time limit, as an iteration-limited run does at its last iteration."""
    trainer = Trainer(lego[0], TrainConfig(iterations=7000, max_seconds=100.0, initial_count=50))
    trainer.iteration, trainer.seconds = 1000, seconds
    assert trainer.densifying() == densifying
    progress = max(1000 / 6999, seconds / 100)
    expected = math.exp((1 - progress) * math.log(1.6e-4) + progress * math.log(1.6e-6))
    assert trainer.learning_rates()["means"] / trainer.extent == pytest.approx(expected, rel=1e-9)
    unlimited = Trainer(lego[0], TrainConfig(iterations=7000, initial_count=50))
    unlimited.iteration, unlimited.seconds = 1000, seconds
    assert unlimited.densifying()
    assert unlimited.learning_rates()["means"] / unlimited.extent == pytest.approx(
        math.exp((1 - 1000 / 6999) * math.log(1.6e-4) + 1000 / 6999 * math.log(1.6e-6)), rel=1e-9)


def test_train_command_on_a_colmap_model(lego, tmp_path, capsys):
    folder = make_colmap(tmp_path / "colmap", lego, binary=True)
    out = tmp_path / "run"
    assert main(["train", str(folder), "--out", str(out), "--iterations", "3", "--patch", "16", "--sh-degree", "0",
                 "--progress", "json", "--test-every", "3"]) == 0
    events = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    start = next(e for e in events if e["event"] == "start")
    assert (start["format"], start["axes"], start["gaussians"], start["views"], start["test_views"]) == \
        ("colmap", "RDF", POINTS, 4, 2)
    assert [e["iteration"] for e in events if e["event"] == "step"][-1] == 3
    assert events[-1]["event"] == "done" and events[-1]["axes"] == "RDF"
    scores = json.loads((out / "eval.json").read_text())
    assert scores["format"] == "colmap" and scores["iterations"] == 3 and scores["views"] == 2
    assert len(sr.load(out / "point_cloud.ply")) == scores["gaussians"]


@pytest.mark.parametrize("ssim_weight", [0.0, 0.2])
def test_the_gradient_threshold_follows_the_pixels_of_a_step(lego, ssim_weight):
    """The loss is a mean over a step's pixels: a small Gaussian well inside two patches of a view, 64x64 and
    96x96, gets gradients in the ratio of their pixels, and density control's threshold follows that ratio."""
    from splatray.train.patches import crop_camera
    from splatray.train.trainer import THRESHOLD_PIXELS, isotropic_parameters, pixel_coordinates, scene_frame

    views = lego[0]
    view = views[0]
    trainer = Trainer(views, TrainConfig(initial_count=1, isotropy_weight=0.0, ssim_weight=ssim_weight))
    assert trainer.pixels_per_step() == 96 * 96  # the default patch, on lego's 200x200 views
    means = scene_frame(views)[0][None]
    trainer.parameters = isotropic_parameters(means, np.array([0.03]), np.array([[0.9, 0.2, 0.1]]), 3)
    u, v, visible = pixel_coordinates(view, means)
    assert visible[0]
    gradients = {}
    for size in (64, 96):
        x0, y0 = int(u[0]) - size // 2, int(v[0]) - size // 2
        camera = crop_camera(view.camera, x0, y0, size, size)
        gradients[size] = trainer.gradients(camera, view.image[y0:y0 + size, x0:x0 + size])[2].means[0]
    assert np.abs(gradients[64]).max() > 0
    np.testing.assert_allclose(gradients[64] * 64 ** 2, gradients[96] * 96 ** 2, rtol=1e-3)
    config = trainer.config
    assert config.density(THRESHOLD_PIXELS).gradient_threshold == config.gradient_threshold
    assert config.density(96 ** 2).gradient_threshold * 96 ** 2 == pytest.approx(config.gradient_threshold * 64 ** 2)
