"""Training losses, each returning its value and its gradient (numpy, no autodiff).

Image losses take (H,W,C) float arrays in [0,1]; regularisers take the parameters they penalise.
"""

from __future__ import annotations

import numpy as np

SSIM_WINDOW = 11
SSIM_SIGMA = 1.5
SSIM_C1 = 0.01 ** 2
SSIM_C2 = 0.03 ** 2


def _gaussian_window() -> np.ndarray:
    x = np.arange(SSIM_WINDOW) - SSIM_WINDOW // 2
    w = np.exp(-x * x / (2 * SSIM_SIGMA ** 2))
    return w / w.sum()


_WINDOW = _gaussian_window()
# The filter along one axis as matrix products, a block of outputs at a time: row i of the block's matrix holds the
# window over its padded inputs i .. i + SSIM_WINDOW - 1. BLAS then does the work that shifting the image tap by tap
# did (that, blurring map by map, was 10% of a lego training step; this is 1.5x to 3x faster).
_BLOCK = 64
_BLOCK_MATRIX = np.array([np.concatenate([np.zeros(i), _WINDOW, np.zeros(_BLOCK - 1 - i)]) for i in range(_BLOCK)])


def _blur_axis(image: np.ndarray, axis: int) -> np.ndarray:
    r = SSIM_WINDOW // 2
    moved = np.moveaxis(image, axis, 0)
    n = moved.shape[0]
    padded = np.pad(moved.reshape(n, -1), ((r, r), (0, 0)))
    out = np.empty((n, padded.shape[1]))
    for start in range(0, n, _BLOCK):
        rows = min(_BLOCK, n - start)
        out[start:start + rows] = _BLOCK_MATRIX[:rows, :rows + 2 * r] @ padded[start:start + rows + 2 * r]
    return np.moveaxis(out.reshape(moved.shape), 0, axis)


def _blur(image: np.ndarray) -> np.ndarray:
    """Separable Gaussian filter over the first two axes with zero padding (the 3DGS SSIM's convolution).

    With an odd symmetric window and zero padding the filter is a symmetric linear map: it is its own adjoint,
    which is what the SSIM gradient uses.
    """
    return _blur_axis(_blur_axis(image, 0), 1)


def _blur_each(*maps: np.ndarray) -> list[np.ndarray]:
    """_blur of each of `maps` (of one shape), stacked into one call."""
    return list(np.moveaxis(_blur(np.stack(maps, axis=-1)), -1, 0))


def l1(image: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray]:
    difference = image - target
    return float(np.abs(difference).mean()), np.sign(difference) / difference.size


def ssim(image: np.ndarray, target: np.ndarray, gradient: bool = False):
    """Mean SSIM (11x11 Gaussian window, sigma 1.5); with gradient=True also dSSIM/dimage."""
    x, y = np.asarray(image, np.float64), np.asarray(target, np.float64)
    mu_x, mu_y, blurred_xx, blurred_yy, blurred_xy = _blur_each(x, y, x * x, y * y, x * y)
    var_x = blurred_xx - mu_x * mu_x
    var_y = blurred_yy - mu_y * mu_y
    cov = blurred_xy - mu_x * mu_y
    luminance_num, luminance_den = 2 * mu_x * mu_y + SSIM_C1, mu_x * mu_x + mu_y * mu_y + SSIM_C1
    contrast_num, contrast_den = 2 * cov + SSIM_C2, var_x + var_y + SSIM_C2
    ssim_map = luminance_num * contrast_num / (luminance_den * contrast_den)
    value = float(ssim_map.mean())
    if not gradient:
        return value
    scale = 1.0 / ssim_map.size
    # Partial derivatives of each pixel's SSIM with respect to mu_x, var_x and cov.
    d_mu = scale * ssim_map * (2 * mu_y / luminance_num - 2 * mu_x / luminance_den)
    d_var = scale * -ssim_map / contrast_den
    d_cov = scale * 2 * ssim_map / contrast_num
    # var_x and cov depend on x through blur(x²), blur(xy) and mu_x.
    d_mu_total = d_mu - 2 * mu_x * d_var - mu_y * d_cov
    blurred_d_mu, blurred_d_var, blurred_d_cov = _blur_each(d_mu_total, d_var, d_cov)
    d_image = blurred_d_mu + 2 * x * blurred_d_var + y * blurred_d_cov
    return value, d_image.astype(np.float32)


def photometric(image: np.ndarray, target: np.ndarray, ssim_weight: float) -> tuple[float, np.ndarray]:
    """(1 − λ)·L1 + λ·(1 − SSIM), the 3DGS image loss (λ = 0.2), and its gradient."""
    l1_value, l1_grad = l1(image, target)
    ssim_value, ssim_grad = ssim(image, target, gradient=True)
    value = (1 - ssim_weight) * l1_value + ssim_weight * (1 - ssim_value)
    return value, ((1 - ssim_weight) * l1_grad - ssim_weight * ssim_grad).astype(np.float32)


def isotropy(log_scales: np.ndarray, max_ratio: float) -> tuple[float, np.ndarray]:
    """Mean over Gaussians of max(0, s_max/s_min − r) (RayGaussX's scale regularisation), and d/dlog_scales.

    Needle-like Gaussians have loose axis-aligned boxes (the BVH tests many rays that miss them); penalising
    anisotropy above the clamp r keeps the boxes tight without constraining ordinary ellipsoids.
    """
    n = len(log_scales)
    gradient = np.zeros_like(log_scales)
    if n == 0:
        return 0.0, gradient
    largest, smallest = log_scales.argmax(1), log_scales.argmin(1)
    rows = np.arange(n)
    ratio = np.exp(log_scales[rows, largest].astype(np.float64) - log_scales[rows, smallest])
    excess = ratio - max_ratio
    active = excess > 0
    # d ratio / d log s_max = ratio, d ratio / d log s_min = −ratio
    gradient[rows[active], largest[active]] += (ratio[active] / n).astype(np.float32)
    gradient[rows[active], smallest[active]] -= (ratio[active] / n).astype(np.float32)
    return float(np.where(active, excess, 0).sum() / n), gradient
