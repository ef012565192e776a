"""Value encodings shared by the formats: log scales and logit opacities with their exact float32 inverses,
and the "smallest three" quaternion code.

Decoding computes in float64 and rounds once to float32. Encoding picks, for each float32 value, a float32 code
that decodes back to exactly that value where one exists, as it does for every value loaded from a PLY: so
PLY -> load -> save -> load is bit-exact. (A naive float32 log or logit is not: rounding the code to float32
moves its decoded value by up to a few ulps.)
"""

from __future__ import annotations

from typing import Callable

import numpy as np

# Logits outside this range decode to exactly 0.0 and 1.0 in float32 (sigmoid(-104) < 2^-150, half the
# smallest subnormal; sigmoid(17.5) > 1 - 2^-25, half an ulp below 1): the finite codes for the two ends.
_LOGIT_RANGE = (-104.0, 17.5)
# Decoded values are a few ulps from the naive code at most; the search stops well after that.
_MAX_SEARCH_STEPS = 64


def exp_f32(log_values) -> np.ndarray:
    """Linear scales from log scales; codes too large for float32 become inf, which sanitizing drops."""
    with np.errstate(over="ignore"):
        return np.exp(np.asarray(log_values, dtype=np.float64)).astype(np.float32)


def sigmoid_f32(logits) -> np.ndarray:
    """Opacities from logits, without overflow for logits of any size."""
    x = np.asarray(logits, dtype=np.float64)
    e = np.exp(-np.abs(x))
    return np.where(x >= 0, 1 / (1 + e), e / (1 + e)).astype(np.float32)


def log_f32(scales) -> np.ndarray:
    """Log-scale codes of positive scales: exp_f32(log_f32(s)) == s wherever such a code exists."""
    s = np.asarray(scales, dtype=np.float32)
    return _float32_preimage(s, exp_f32, np.log(s.astype(np.float64)))


def logit_f32(opacities) -> np.ndarray:
    """Logit codes of opacities in 0..1: sigmoid_f32(logit_f32(o)) == o wherever such a code exists."""
    o = np.asarray(opacities, dtype=np.float32)
    p = o.astype(np.float64)
    with np.errstate(divide="ignore"):
        naive = np.log(p) - np.log1p(-p)
    return _float32_preimage(o, sigmoid_f32, np.clip(naive, *_LOGIT_RANGE))


def _float32_preimage(target: np.ndarray, decode: Callable[[np.ndarray], np.ndarray],
                      guess: np.ndarray) -> np.ndarray:
    """Float32 codes c near `guess` with decode(c) == target, for a non-decreasing `decode`.

    Where no code decodes exactly to the target, the result is the smallest code that decodes above it, so a
    value at a loader's lower clamp (scales at MIN_SCALE) stays above the clamp and loads without a warning.
    """
    shape = target.shape
    target = target.ravel()
    code = np.asarray(guess, dtype=np.float32).ravel().copy()
    up, down = np.float32(np.inf), np.float32(-np.inf)

    pending = np.flatnonzero(decode(code) < target)
    for _ in range(_MAX_SEARCH_STEPS):
        if not pending.size:
            break
        code[pending] = np.nextafter(code[pending], up)
        pending = pending[decode(code[pending]) < target[pending]]

    pending = np.flatnonzero(decode(code) > target)
    for _ in range(_MAX_SEARCH_STEPS):
        if not pending.size:
            break
        step = np.nextafter(code[pending], down)
        decoded = decode(step)
        accept = decoded >= target[pending]
        code[pending[accept]] = step[accept]
        pending = pending[accept & (decoded > target[pending])]
    return code.reshape(shape)


def quaternions_from_smallest_three(largest: np.ndarray, smaller: np.ndarray) -> np.ndarray:
    """Quaternions (N,4) from "smallest three" codes: the index (N,) of the largest-magnitude component, taken
    as positive and rebuilt from the unit norm, and the other three components (N,3) in their order."""
    rebuilt = np.sqrt(np.maximum(0.0, 1 - (smaller * smaller).sum(axis=1)))
    others = np.array([[j for j in range(4) if j != i] for i in range(4)])
    rows = np.arange(len(largest))
    quaternions = np.empty((len(largest), 4))
    quaternions[rows, largest] = rebuilt
    quaternions[rows[:, None], others[largest]] = smaller
    return quaternions


def smallest_three(quaternions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The "smallest three" code of quaternions (N,4), inverse of quaternions_from_smallest_three: the index (N,)
    of each one's largest-magnitude component, and its other three components (N,3) in their order, of the
    unit quaternion signed so that the largest is positive."""
    q = np.asarray(quaternions, np.float64)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    largest = np.argmax(np.abs(q), axis=1)
    rows = np.arange(len(q))
    q *= np.where(q[rows, largest] < 0, -1.0, 1.0)[:, None]
    others = np.array([[j for j in range(4) if j != i] for i in range(4)])[largest]
    return largest, q[rows[:, None], others]
