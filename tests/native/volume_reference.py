"""An independent reference of the volume method's image-formation model (docs/rendering_model.md), in numpy float64.

The Gaussians form one density field: Gaussian l adds sigma_l * G_l(x) inside its bounding ellipsoid (Mahalanobis
radius sqrt(2 ln(o / alpha_min)), the bound every method uses) and nothing outside, with
sigma_l = density_scale * -ln(1 - min(o, 0.9999)) / (sqrt(2 pi) (s_x s_y s_z)^(1/3)). The radiance at x is the
density-weighted mean of the Gaussians' SH colours (view direction: the ray's). A ray integrates by
emission-absorption over its clip range:

    C = int T(t) sum_l sigma_l G_l(t) c_l dt,   T(t) = exp(-int_0^t sigma),   alpha = 1 - T(t_far).

It is integrated here without any of the engine's machinery (no BVH, slabs, adaptive steps or early stop): per
ray, every interval end is a breakpoint (the density is smooth between them), each piece is cut into cells no
longer than `step` (default: an eighth of the narrowest profile along the ray), and each cell holds the density
and colour of its midpoint, composited exactly for that cell. The error falls as step^2; the tests check that
halving the step changes nothing visible (converged).

`render_volume_on_grid` integrates the same model on cells that tile a fixed interval of every ray, wherever the
Gaussians are: its image is then a smooth function of the Gaussians' parameters, as finite differences need
(tests/native/test_train_volume.py checks the volume backward pass against it).

Only what the tests need: one cloud, no instance transform, camera rays, sh_view = "ray".
"""

from __future__ import annotations

import numpy as np

from reference import ReferenceImage, clipped_pixel_rays, quaternion_to_matrix, scene_linear, sh_color

DENSITY_OPACITY_MAX = 0.9999


def peak_densities(cloud, density_scale: float = 1.0) -> np.ndarray:
    """sigma_l of every Gaussian, per unit length (the model's opacity to density mapping)."""
    opacities = np.minimum(np.asarray(cloud.opacities, np.float64), DENSITY_OPACITY_MAX)
    volume_scale = np.exp(np.log(np.asarray(cloud.scales, np.float64)).mean(axis=1))
    return density_scale * -np.log1p(-opacities) / (np.sqrt(2 * np.pi) * volume_scale)


def _composite(g, colour, dt, mid):
    """Composites cells front to back. g (..., cells, G): each Gaussian's density at a cell's midpoint; colour
    (..., G, 3); dt and mid (..., cells). Returns the radiance (..., 3), transmittance, depth sum and weight sum."""
    density = g.sum(axis=-1)
    optical = density * dt
    depth_in_front = np.cumsum(optical, axis=-1) - optical
    weight = np.exp(-depth_in_front) * -np.expm1(-optical)  # T alpha of each cell
    # colour of a cell: sum_l g_l c_l / sum_l g_l (the weight of an empty cell is zero)
    mixed = (g @ colour) / np.where(density > 0, density, 1.0)[..., None]
    transmittance = np.exp(-optical.sum(axis=-1))
    return (weight[..., None] * mixed).sum(axis=-2), transmittance, (weight * mid).sum(axis=-1), weight.sum(axis=-1)


def _march_ray(profile, t_near: float, t_far: float, step_fraction: float, step: float | None):
    """Integrates one ray; profile = (peak, d2, dd, radius2, sigma, colour) of the Gaussians it may meet."""
    peak, d2, dd, radius2, sigma, colour = profile
    half = np.sqrt(np.maximum(radius2 - d2, 0.0) / dd)
    enter, exit_ = np.maximum(peak - half, t_near), np.minimum(peak + half, t_far)
    keep = (radius2 > d2) & (enter < exit_)
    if not keep.any():
        return np.zeros(3), 1.0, 0.0, 0.0
    peak, dd, sigma, colour = peak[keep], dd[keep], sigma[keep], colour[keep]
    d2, enter, exit_ = d2[keep], enter[keep], exit_[keep]
    h = step if step is not None else step_fraction / np.sqrt(dd.max())
    breaks = np.unique(np.concatenate([enter, exit_]))
    lengths = np.diff(breaks)
    cells = np.maximum(1, np.ceil(lengths / h).astype(np.int64))
    dt = np.repeat(lengths / cells, cells)
    start = np.repeat(breaks[:-1], cells)
    index = np.arange(len(dt)) - np.repeat(np.cumsum(cells) - cells, cells)
    mid = start + (index + 0.5) * dt
    inside = (mid[:, None] >= enter[None]) & (mid[:, None] <= exit_[None])
    g = np.where(inside, sigma[None] * np.exp(-0.5 * (d2[None] + dd[None] * (mid[:, None] - peak[None]) ** 2)), 0.0)
    radiance, transmittance, depth_sum, weight = _composite(g, colour, dt, mid)
    return radiance, float(transmittance), float(depth_sum), float(weight)


def _field(cloud, alpha_min: float, bound_scale: float, density_scale: float):
    """The Gaussians that have a bound: means, whitening S^-1 R^T, SH, peak densities, squared bound radii."""
    opac = np.asarray(cloud.opacities, np.float64)
    live = opac >= alpha_min  # the others never reach alpha_min anywhere: they have no bound
    scales = np.asarray(cloud.scales, np.float64)[live]
    whitening = np.swapaxes(quaternion_to_matrix(np.asarray(cloud.rotations)[live]), 1, 2) / scales[:, :, None]
    return (np.asarray(cloud.means, np.float64)[live], whitening, np.asarray(cloud.sh, np.float64)[live],
            peak_densities(cloud, density_scale)[live], bound_scale ** 2 * 2 * np.log(opac[live] / alpha_min))


def _profiles(field, origins, dirs):
    """Per ray (R) and Gaussian (G): peak, squared distance there, dd, squared bound radius, density, colour."""
    means, whitening, sh, sigma, radius2 = field
    o = np.einsum("gij,rgj->rgi", whitening, origins[:, None] - means[None])
    d = np.einsum("gij,rj->rgi", whitening, dirs)
    dd = (d * d).sum(-1)
    peak = -(o * d).sum(-1) / dd
    c = o + peak[..., None] * d
    colour = sh_color(np.broadcast_to(sh, (len(dirs),) + sh.shape).reshape(-1, *sh.shape[1:]),
                      np.repeat(dirs, len(sh), axis=0)).reshape(len(dirs), len(sh), 3)
    shape = peak.shape
    return peak, (c * c).sum(-1), dd, np.broadcast_to(radius2, shape), np.broadcast_to(sigma, shape), colour


def render_volume_reference(cloud, camera, *, alpha_min: float = 1 / 255, bound_scale: float = 1.0,
                            density_scale: float = 1.0, step_fraction: float = 1 / 8,
                            step: float | None = None, color_space: str = "srgb") -> ReferenceImage:
    """Render `cloud` through `camera` as the volume model defines. `step` (in t) overrides `step_fraction`
    (a fraction of the narrowest standard deviation along each ray). hits is 0 (the model has no hit count).
    color_space as render_reference's."""
    (h, w), origins, dirs, t_near, t_far = clipped_pixel_rays(camera)
    field = _field(cloud, alpha_min, bound_scale, density_scale)
    rgba = np.zeros((len(origins), 4))
    depth = np.full(len(origins), np.inf)
    for r in range(len(origins)):
        profile = [a[0] for a in _profiles(field, origins[r:r + 1], dirs[r:r + 1])]
        radiance, transmittance, depth_sum, weight = _march_ray(profile, t_near[r], t_far[r], step_fraction, step)
        rgba[r, :3], rgba[r, 3] = radiance, 1 - transmittance
        if weight > 0:
            depth[r] = depth_sum / weight
    return ReferenceImage(scene_linear(rgba.reshape(h, w, 4), color_space), depth.reshape(h, w),
                          np.zeros((h, w), np.int64))


def render_volume_on_grid(cloud, camera, grid: tuple[float, float], step: float, *, alpha_min: float = 1 / 255,
                          bound_scale: float = 1.0, density_scale: float = 1.0, color_space: str = "srgb") -> np.ndarray:
    """The premultiplied RGBA (H, W, 4) of the volume model (its colours in `color_space`), integrated on cells of length at most `step` that tile
    [grid[0], grid[1]] on every ray, which must lie inside every ray's clip range and hold the Gaussians' bounds."""
    (h, w), origins, dirs, t_near, t_far = clipped_pixel_rays(camera)
    if not (t_near <= grid[0]).all() or not (grid[1] <= t_far).all():
        raise ValueError(f"render_volume_on_grid: the grid {grid} is not inside every ray's clip range")
    field = _field(cloud, alpha_min, bound_scale, density_scale)
    peak, d2, dd, radius2, sigma, colour = _profiles(field, origins, dirs)
    cells = int(np.ceil((grid[1] - grid[0]) / step))
    dt = (grid[1] - grid[0]) / cells
    mid = grid[0] + (np.arange(cells) + 0.5) * dt
    offset = mid[None, :, None] - peak[:, None]  # (R, cells, G)
    inside = dd[:, None] * offset ** 2 <= (radius2 - d2)[:, None]
    g = np.where(inside, sigma[:, None] * np.exp(-0.5 * (d2[:, None] + dd[:, None] * offset ** 2)), 0.0)
    radiance, transmittance, _, _ = _composite(g, colour, np.full(cells, dt), mid)
    return scene_linear(np.concatenate([radiance, 1 - transmittance[:, None]], axis=1).reshape(h, w, 4), color_space)
