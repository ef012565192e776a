"""Mitsuba 3 as a peer: the `ellipsoids` shape rendered by the `volprim_rf_basic` integrator.

The integrator ray-traces the 3DGS model the way splatray does (alpha from the response at the peak along the
ray), but it orders hits by where the ray enters each ellipsoid shell, cuts every Gaussian at `extent` standard
deviations and stops a ray once its throughput falls below 0.01. Its alpha channel is always 1, so the image
it gives is the premultiplied RGB of the model over black.

Known to work: mitsuba 3.8.0 with drjit 1.3.1, variant `llvm_ad_rgb` on the system's LLVM 14 or 15 (Debian
12 packages `libllvm14` / `libllvm15`); mitsuba 3.9.1 aborts with them. Only the SH band-0 colour has been
checked against splatray; Dr.Jit's SH basis has the same order and signs as the 3DGS reference code.

Camera conversion: splatray cameras look down -Z with +Y up and +X right; Mitsuba's look down +Z with +Y up
and +X to the left of the image. The same camera in Mitsuba is therefore the camera-to-world matrix with its
X and Z axes negated. One stratified, unjittered sample per pixel and a box filter put every ray through its
pixel centre, as splatray's `Camera.pixel_rays` does.

Background: the integrator sees no emitters (a `constant` environment stays black) and an ellipsoid does not
report a hit to a ray that starts inside it, so a background colour is a box of six flat, opaque ellipsoids
(`backdrop_dict`) around the cameras and the Gaussians: a ray reaches a wall after every Gaussian on it and
adds the colour times the model's transmittance, unless the integrator stopped it first (throughput < 0.01).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from splatray.cloud import SH_C0

VARIANT = "llvm_ad_rgb"
EXTENT = 3.0  # Gaussians are cut at 3 standard deviations (Mitsuba's default shell)
MAX_DEPTH = 128  # at most this many Gaussians composited along a ray
RAY_STEP = 1e-4  # volprim_rf_basic restarts a ray this far past each hit
NEAR_CLIP_MIN = 1e-4  # Mitsuba needs a positive near clip distance
FAR_CLIP_MAX = 1e7  # ... and a finite far one
ALPHA_CAP = 0.9999  # volprim_rf_basic caps every alpha here
CLOUD_KEY = "gaussians"  # the cloud's name in the scene, and the prefix of its parameters in mi.traverse

# Splatray camera space -> Mitsuba camera space (flip X and Z).
_FLIP_X_Z = np.diag([-1.0, 1.0, -1.0, 1.0])


@dataclass
class MitsubaRender:
    """An image from Mitsuba and the time each stage took, in seconds."""

    rgb: np.ndarray  # (H,W,3) float32, linear, premultiplied (over black)
    scene_seconds: float  # scene construction: data upload and BVH build
    first_seconds: float  # first render of the scene, including Dr.Jit's kernel compilation
    warm_seconds: list[float] = field(default_factory=list)  # later renders of the same scene

    @property
    def warm_median_seconds(self) -> float:
        return float(np.median(self.warm_seconds)) if self.warm_seconds else self.first_seconds


def import_mitsuba(threads: int):
    """Mitsuba with the LLVM variant selected and Dr.Jit's thread pool set to `threads`."""
    import drjit as dr
    import mitsuba as mi

    mi.set_variant(VARIANT)
    dr.set_thread_count(threads)
    return mi, dr


def to_world_matrix(camera) -> np.ndarray:
    """Mitsuba's sensor-to-world matrix for a splatray camera-to-world matrix."""
    return np.asarray(camera.matrix, dtype=np.float64) @ _FLIP_X_Z


def check_supported(camera) -> None:
    unsupported = {
        "projection": camera.projection != "perspective",
        "shift_x": camera.shift_x != 0,
        "shift_y": camera.shift_y != 0,
        "aperture_radius": camera.aperture_radius != 0,
    }
    named = [name for name, bad in unsupported.items() if bad]
    if named:
        raise ValueError(f"mitsuba peer: only pinhole perspective cameras without shift are converted; "
                         f"unsupported camera settings: {', '.join(named)}")


def sensor_dict(mi, camera) -> dict:
    check_supported(camera)
    return {
        "type": "perspective",
        "fov": float(camera.fov_x_deg),
        "fov_axis": "x",
        "near_clip": max(float(camera.clip_start), NEAR_CLIP_MIN),
        "far_clip": min(float(camera.clip_end), FAR_CLIP_MAX),
        "to_world": mi.ScalarTransform4f(to_world_matrix(camera).tolist()),
        "sampler": {"type": "stratified", "sample_count": 1, "jitter": False},
        "film": {
            "type": "hdrfilm",
            "width": camera.width,
            "height": camera.height,
            "pixel_format": "rgb",
            "component_format": "float32",
            "rfilter": {"type": "box"},
        },
    }


def ellipsoids_dict(mi, cloud, extent: float = EXTENT) -> dict:
    """The `ellipsoids` shape of a splatray GaussianCloud (linear scales, w,x,y,z quaternions, activated opacity)."""
    n = len(cloud)
    quaternions_xyzw = np.roll(np.asarray(cloud.rotations, np.float32), -1, axis=1)
    sh = np.asarray(cloud.sh, np.float32).reshape(n, -1)  # coefficient-major: coefficient i, channel j at 3i+j
    return {
        "type": "ellipsoids",
        "extent": float(extent),
        "centers": mi.TensorXf(np.ascontiguousarray(cloud.means, np.float32)),
        "scales": mi.TensorXf(np.ascontiguousarray(cloud.scales, np.float32)),
        "quaternions": mi.TensorXf(np.ascontiguousarray(quaternions_xyzw)),
        "opacities": mi.TensorXf(np.ascontiguousarray(cloud.opacities, np.float32).reshape(n, 1)),
        "sh_coeffs": mi.TensorXf(np.ascontiguousarray(sh)),
    }


def backdrop_dict(mi, points: np.ndarray, color) -> dict:
    """Six flat ellipsoids of emitted colour `color` forming a box around `points` (the cameras and Gaussians).

    A ray inside the box meets exactly one wall before anything beyond it: the face it leaves through. Each
    wall is 10x wider than the box, so the Gaussian falls off by at most 1% inside the face, and opacity 2
    reaches the integrator's alpha cap (0.9999) there; the emission is raised by that cap so the wall adds
    exactly `color` times the ray's throughput.
    """
    points = np.asarray(points, np.float64).reshape(-1, 3)
    centre = 0.5 * (points.min(0) + points.max(0))
    half = 2.0 * float(np.max(np.linalg.norm(points - centre, axis=1)))
    centers, scales = [], []
    for axis in range(3):
        for side in (-1.0, 1.0):
            centers.append(centre + side * half * np.eye(3)[axis])
            scale = np.full(3, 10.0 * half)
            scale[axis] = 0.01 * half  # thin, but not so thin that float32 intersections degrade
            scales.append(scale)
    emitted = np.asarray(color, np.float64).reshape(3) / ALPHA_CAP
    sh_dc = (emitted - 0.5) / SH_C0
    return {
        "type": "ellipsoids",
        "extent": EXTENT,
        "centers": mi.TensorXf(np.asarray(centers, np.float32)),
        "scales": mi.TensorXf(np.asarray(scales, np.float32)),
        "quaternions": mi.TensorXf(np.tile(np.float32([0, 0, 0, 1]), (6, 1))),
        "opacities": mi.TensorXf(np.full((6, 1), 2.0, np.float32)),
        "sh_coeffs": mi.TensorXf(np.tile(sh_dc.astype(np.float32), (6, 1))),
    }


def scene_dict(mi, cloud, camera=None, extent: float = EXTENT, max_depth: int = MAX_DEPTH,
               backdrop: dict | None = None) -> dict:
    """The cloud with Mitsuba's integrator; with a sensor for `camera` (None: pass sensors to mi.render) and
    a `backdrop_dict` when the Gaussians are seen over a background colour (none: over black)."""
    scene = {
        "type": "scene",
        "integrator": {"type": "volprim_rf_basic", "max_depth": int(max_depth), "srgb_primitives": False},
        CLOUD_KEY: ellipsoids_dict(mi, cloud, extent),
    }
    if camera is not None:
        scene["sensor"] = sensor_dict(mi, camera)
    if backdrop is not None:
        scene["backdrop"] = backdrop
    return scene


class MitsubaRenderer:
    """A Mitsuba scene of one cloud seen by one camera, built once and rendered as often as asked.

    Construction (data upload and BVH build) is timed as `scene_seconds`. The first render compiles Dr.Jit's
    kernels (or loads them from its on-disk cache); later ones are warm. Renders can be interleaved with
    other work, so that a noisy machine slows both sides of a comparison alike.
    """

    def __init__(self, cloud, camera, threads: int = 2, extent: float = EXTENT, max_depth: int = MAX_DEPTH):
        self._mi, self._dr = import_mitsuba(threads)
        start = time.perf_counter()
        self._scene = self._mi.load_dict(scene_dict(self._mi, cloud, camera, extent, max_depth))
        self._dr.sync_thread()
        self.scene_seconds = time.perf_counter() - start

    def render(self) -> tuple[np.ndarray, float]:
        """(RGB image, seconds of the render alone)."""
        start = time.perf_counter()
        image = self._mi.render(self._scene, spp=1, seed=0)
        self._dr.eval(image)
        self._dr.sync_thread()
        seconds = time.perf_counter() - start
        return np.array(image, dtype=np.float32), seconds


def render(cloud, camera, threads: int = 2, warm_runs: int = 3, extent: float = EXTENT,
           max_depth: int = MAX_DEPTH) -> MitsubaRender:
    """Render `cloud` through `camera` with Mitsuba; time scene construction, the first and the warm renders."""
    renderer = MitsubaRenderer(cloud, camera, threads, extent, max_depth)
    rgb, first_seconds = renderer.render()
    warm_seconds = [renderer.render()[1] for _ in range(warm_runs)]
    return MitsubaRender(rgb=rgb, scene_seconds=renderer.scene_seconds, first_seconds=first_seconds,
                         warm_seconds=warm_seconds)


@dataclass
class HitCounts:
    hits: int  # ray-Gaussian hits over all rays, before any throughput cut
    repeats: int  # hits on the same Gaussian as the ray's previous hit


def count_repeated_hits(cloud, camera, threads: int = 2, max_depth: int = MAX_DEPTH,
                        extent: float = EXTENT) -> HitCounts:
    """Traces the pixel-centre rays the way volprim_rf_basic does, counting hits that repeat the previous one.

    volprim_rf_basic restarts each ray RAY_STEP past the intersection Mitsuba reports; where the float32
    intersection of a flat ellipsoid is off by more than that, the restarted ray hits the same Gaussian again
    and the integrator composites it twice. No throughput cut here: every hit up to max_depth is counted.
    """
    mi, dr = import_mitsuba(threads)
    scene = mi.load_dict(scene_dict(mi, cloud, camera, extent, max_depth))
    origins, directions = (np.ascontiguousarray(a.reshape(-1, 3), np.float32) for a in camera.pixel_rays())
    ray = mi.Ray3f(mi.Point3f(*(mi.Float(origins[:, i]) for i in range(3))),
                   mi.Vector3f(*(mi.Float(directions[:, i]) for i in range(3))))
    previous = dr.full(mi.UInt32, 0xFFFFFFFF, len(origins))
    active = dr.full(mi.Bool, True, len(origins))
    counts = HitCounts(0, 0)
    for _ in range(max_depth):
        hit = scene.ray_intersect_preliminary(ray, coherent=False, active=active)
        active &= hit.is_valid()
        repeat = active & (hit.prim_index == previous)
        previous = dr.select(active, hit.prim_index, previous)
        ray.o = dr.select(active, ray(hit.t) + ray.d * RAY_STEP, ray.o)
        dr.eval(ray.o, previous, active, repeat)  # one traversal per step, in one kernel
        hits = int(dr.count(active)[0])
        if hits == 0:
            break
        counts.hits += hits
        counts.repeats += int(dr.count(repeat)[0])
    return counts
