"""An independent brute-force renderer of the rendering model (docs/rendering_model.md), in numpy float64.

Every Gaussian is tested against every ray (no BVH, no bounds, no k-buffer), hits are fully sorted by
(t*, index) and composited front to back. It is written from the model's definition, not from the native
engine, so that the engine's tests compare two independent implementations. It deliberately uses nothing of
splatray but the data classes (GaussianCloud's arrays and Camera.pixel_rays, the definition of the rays).

Only what the tests need: one cloud, no instance transform (object space is world space), camera rays.

Two switches exist only to prove that the tests have teeth (a renderer with that bug would fail them):
`order` ("sorted"; "index": hits composited in index order; "reversed": hits composited far to near) and
`max_hits` (composite at most that many of the nearest hits, as a k-buffer that never started a second pass
would).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154, -0.4570457994644658,
         1.445305721320277, -0.5900435899266435)

# Rays x Gaussians handled at once; keeps each (chunk, 3, N) float64 temporary at 1.5 MiB.
PAIRS_PER_CHUNK = 1 << 16


@dataclass
class ReferenceImage:
    rgba: np.ndarray   # (H,W,4) float64, premultiplied over transparent black
    depth: np.ndarray  # (H,W) float64, alpha-weighted mean t along the unit ray; inf where nothing composited
    hits: np.ndarray   # (H,W) int64, Gaussians composited


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """(N,4) quaternions w,x,y,z (normalised here) -> (N,3,3) rotation matrices."""
    q = np.asarray(q, np.float64)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def sh_basis(v: np.ndarray, degree: int) -> np.ndarray:
    """(P,3) unit directions -> (P,(degree+1)^2) basis values of the 3DGS reference code (computeColorFromSH)."""
    x, y, z = np.asarray(v, np.float64).T
    out = [np.full_like(x, SH_C0)]
    if degree >= 1:
        out += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if degree >= 2:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        out += [SH_C2[0] * xy, SH_C2[1] * yz, SH_C2[2] * (2 * zz - xx - yy), SH_C2[3] * xz, SH_C2[4] * (xx - yy)]
    if degree >= 3:
        out += [SH_C3[0] * y * (3 * xx - yy), SH_C3[1] * xy * z, SH_C3[2] * y * (4 * zz - xx - yy),
                SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy), SH_C3[4] * x * (4 * zz - xx - yy),
                SH_C3[5] * z * (xx - yy), SH_C3[6] * x * (xx - 3 * yy)]
    return np.stack(out, -1)


def sh_color(sh: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Colour max(0, 0.5 + sum_k c_k Y_k(v)) for coefficients sh (P,K,3) and directions v (P,3), normalised here."""
    sh = np.asarray(sh, np.float64)
    degree = int(round(np.sqrt(sh.shape[1]))) - 1
    v = np.asarray(v, np.float64)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    return np.maximum(0.0, 0.5 + np.einsum("pk,pkc->pc", sh_basis(v, degree), sh))


_erfc = np.frompyfunc(math.erfc, 1, 1)


def profile_share_beyond(z: np.ndarray) -> np.ndarray:
    """P(Z > -z) for a standard normal Z: the share of a Gaussian's profile beyond a start z of its standard
    deviations before the peak (1 from z = 8 on and 0 up to z = -8, to double precision: erfc is evaluated
    between)."""
    share = (z >= 8).astype(np.float64)
    near = np.abs(z) < 8
    share[near] = 0.5 * _erfc(-z[near] / math.sqrt(2)).astype(np.float64)
    return share


def thin_lens_rays(camera, pixel_offset, lens_point) -> tuple[np.ndarray, np.ndarray]:
    """Origins and unit directions (H,W,3) in float64 of a thin-lens camera's rays through each pixel at
    `pixel_offset` ([0,1)^2 within the pixel) from one point of the lens, picked by `lens_point` ((u, v) in
    [0,1)^2, uniform by area: radius aperture_radius·sqrt(u), angle 2πv, in the plane across the view axis).

    A thin lens focuses on a plane: every ray from the lens through a pixel meets the pinhole ray of that pixel
    on the plane across the view axis at focus_distance in front of the camera."""
    eye_origins, pinhole = camera.pixel_rays(pixel_offset)
    rot = np.asarray(camera.matrix, np.float64)[:3, :3]
    right, up, backward = (rot[:, i] / np.linalg.norm(rot[:, i]) for i in range(3))
    focus = eye_origins + pinhole * (camera.focus_distance / (pinhole @ -backward))[..., None]
    radius, angle = camera.aperture_radius * math.sqrt(lens_point[0]), 2 * math.pi * lens_point[1]
    origins = eye_origins + radius * (math.cos(angle) * right + math.sin(angle) * up)
    dirs = focus - origins
    return origins, dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)


def clipped_pixel_rays(camera, rays=None):
    """(H, W), origins and unit directions (H*W, 3) in float64, and each ray's clip interval: of the camera's
    pixel rays, or of `rays` ((H,W,3) origins and directions) taken from its position.

    Clip planes lie across the view axis, as in Blender: a ray at angle θ to it is clipped at clip / cos θ."""
    origins, dirs = camera.pixel_rays() if rays is None else rays
    shape = origins.shape[:2]
    origins = origins.reshape(-1, 3).astype(np.float64)
    dirs = dirs.reshape(-1, 3).astype(np.float64)
    forward = -camera.matrix[:3, 2] / np.linalg.norm(camera.matrix[:3, 2])
    axial = dirs @ forward
    return shape, origins, dirs, camera.clip_start / axial, camera.clip_end / axial


def scene_linear(rgba: np.ndarray, color_space: str) -> np.ndarray:
    """A camera ray's composite (premultiplied RGBA) as light: an sRGB cloud's composite, unpremultiplied,
    sRGB-decoded (IEC 61966-2-1) and premultiplied again; a linear cloud's as it is."""
    if color_space == "linear":
        return rgba
    if color_space != "srgb":
        raise ValueError(f"color_space '{color_space}'")
    alpha = rgba[..., 3:]
    with np.errstate(invalid="ignore", divide="ignore"):
        display = np.clip(np.where(alpha > 0, rgba[..., :3] / alpha, 0.0), 0, 1)
    decoded = np.where(display <= 0.04045, display / 12.92, ((display + 0.055) / 1.055) ** 2.4)
    return np.concatenate([decoded * alpha, alpha], axis=-1)


def render_reference(cloud, camera, *, alpha_min: float = 1 / 255, alpha_max: float = 0.99,
                     transmittance_min: float = 1e-4, sh_view: str = "ray", pairs_per_chunk: int = PAIRS_PER_CHUNK,
                     order: str = "sorted", max_hits: int | None = None, color_space: str = "srgb",
                     rays=None) -> ReferenceImage:
    """Render `cloud` (a GaussianCloud) seen by `camera` (a Camera) exactly as the rendering model defines, its
    colours in `color_space` (color_space="linear" gives the composite itself); `rays` ((H,W,3) origins and
    unit directions, such as thin_lens_rays') replace the camera's pixel rays."""
    if sh_view not in ("ray", "center"):
        raise ValueError(f"sh_view '{sh_view}' is not 'ray' or 'center'")
    if order not in ("sorted", "index", "reversed"):
        raise ValueError(f"order '{order}'")
    (h, w), origins, dirs, t_near, t_far = clipped_pixel_rays(camera, rays)

    n = len(cloud)
    rgba = np.zeros((len(origins), 4))
    depth = np.full(len(origins), np.inf)
    hits = np.zeros(len(origins), np.int64)
    if n == 0:
        return ReferenceImage(scene_linear(rgba.reshape(h, w, 4), color_space), depth.reshape(h, w), hits.reshape(h, w))

    means = np.asarray(cloud.means, np.float64)
    scales = np.asarray(cloud.scales, np.float64)
    opac = np.asarray(cloud.opacities, np.float64)
    sh = np.asarray(cloud.sh, np.float64)
    # M = S^-1 R^T maps world offsets into the Gaussian's unit-sphere frame.
    m = np.swapaxes(quaternion_to_matrix(cloud.rotations), 1, 2) / scales[:, :, None]
    m_mean = np.einsum("gij,gj->ig", m, means)                # (3,N)
    m_flat = np.swapaxes(m, 0, 1).reshape(3 * n, 3).T         # (x @ m_flat)[i*N + g] = (M_g x)_i

    rays_per_chunk = max(1, pairs_per_chunk // n)
    for start in range(0, len(origins), rays_per_chunk):
        sl = slice(start, start + rays_per_chunk)
        o, d = origins[sl], dirs[sl]
        op = (o @ m_flat).reshape(len(o), 3, n) - m_mean[None]  # o' (R,3,N)
        dp = (d @ m_flat).reshape(len(o), 3, n)                 # d' (R,3,N)
        (ox, oy, oz), (dx, dy, dz) = op.transpose(1, 0, 2), dp.transpose(1, 0, 2)
        dd = dx * dx + dy * dy + dz * dz
        t = -(ox * dx + oy * dy + oz * dz) / dd
        cx, cy, cz = ox + t * dx, oy + t * dy, oz + t * dz        # o' + t* d'
        d2 = cx * cx + cy * cy + cz * cz
        alpha = np.minimum(alpha_max, opac[None] * np.exp(-0.5 * d2))
        # A ray that starts inside a Gaussian sees the share of its optical depth -ln(1 - alpha) that lies beyond
        # the start: the probability mass beyond t_near of the profile along the ray, N(t*, 1/dd); a peak behind
        # the start is seen at the start.
        start = t_near[sl, None]
        alpha = 1 - (1 - alpha) ** profile_share_beyond((t - start) * np.sqrt(dd))
        t = np.maximum(t, start)
        hit = (t >= start) & (t < t_far[sl, None]) & (alpha >= alpha_min)
        del op, dp, ox, oy, oz, dx, dy, dz, cx, cy, cz, d2, dd

        # The hits of this chunk, sorted by (ray, t*, index), then laid out one row per ray.
        rows, gauss = np.nonzero(hit)                       # row-major: index ascending within a ray
        t_hit, alpha_hit = t[rows, gauss], alpha[rows, gauss]
        del t, alpha, hit
        if order == "sorted":
            sort = np.lexsort((gauss, t_hit, rows))
        elif order == "index":
            sort = np.lexsort((gauss, rows))
        else:
            sort = np.lexsort((-gauss, -t_hit, rows))
        rows, gauss, t_hit, alpha_hit = rows[sort], gauss[sort], t_hit[sort], alpha_hit[sort]
        count = np.bincount(rows, minlength=len(o))
        first = np.concatenate([[0], np.cumsum(count)[:-1]])
        pos = np.arange(len(rows)) - first[rows]
        width = max(1, int(count.max()) if len(count) else 1)
        alpha_s = np.zeros((len(o), width))
        alpha_s[rows, pos] = alpha_hit

        # Front to back: a hit is composited iff the ray had not stopped, i.e. T before it >= T_min
        # (T only decreases, so "T >= T_min after every earlier hit" is "T >= T_min before this one").
        t_after = np.cumprod(1.0 - alpha_s, axis=1)
        t_before = np.concatenate([np.ones((len(o), 1)), t_after[:, :-1]], 1)[rows, pos]
        used = t_before >= transmittance_min
        if max_hits is not None:
            used &= pos < max_hits
        rows, gauss, t_hit, weight = rows[used], gauss[used], t_hit[used], (t_before * alpha_hit)[used]

        view = dirs[sl][rows] if sh_view == "ray" else means[gauss] - o[rows]
        contrib = weight[:, None] * sh_color(sh[gauss], view)
        for c in range(3):
            rgba[sl, c] = np.bincount(rows, contrib[:, c], minlength=len(o))
        wsum = np.bincount(rows, weight, minlength=len(o))
        rgba[sl, 3] = wsum
        hits[sl] = np.bincount(rows, minlength=len(o))
        with np.errstate(invalid="ignore", divide="ignore"):
            depth[sl] = np.where(hits[sl] > 0, np.bincount(rows, weight * t_hit, minlength=len(o)) / wsum, np.inf)

    return ReferenceImage(scene_linear(rgba.reshape(h, w, 4), color_space), depth.reshape(h, w), hits.reshape(h, w))
