"""Adam over the Gaussian parameters, with a learning rate per parameter array and moments that follow the
Gaussians through densification, pruning and reordering."""

from __future__ import annotations

import numpy as np

from .parameters import PARAMETER_NAMES, GaussianParameters


class Adam:
    def __init__(self, parameters: GaussianParameters, beta1: float = 0.9, beta2: float = 0.999,
                 epsilon: float = 1e-15):
        self.beta1, self.beta2, self.epsilon = beta1, beta2, epsilon
        self.steps = 0
        self.first = {name: np.zeros_like(a) for name, a in parameters.arrays().items()}
        self.second = {name: np.zeros_like(a) for name, a in parameters.arrays().items()}

    def step(self, parameters: GaussianParameters, gradients: dict[str, np.ndarray],
             learning_rates: dict[str, float | np.ndarray], rows: np.ndarray | None = None) -> None:
        """Updates `parameters` in place; a learning rate may be an array broadcasting to its parameter.

        rows: only these Gaussians are updated and their moments advanced (a sparse Adam, as 3DGS's: a patch
        sees a fraction of the scene, and the others' zero gradients would only decay their moments).
        """
        self.steps += 1
        correction1 = 1 - self.beta1 ** self.steps
        correction2 = 1 - self.beta2 ** self.steps
        select = slice(None) if rows is None else rows
        for name in PARAMETER_NAMES:
            g = gradients[name][select]
            m = self.beta1 * self.first[name][select] + (1 - self.beta1) * g
            v = self.beta2 * self.second[name][select] + (1 - self.beta2) * g * g
            self.first[name][select], self.second[name][select] = m, v
            update = (m / correction1) / (np.sqrt(v / correction2) + self.epsilon)
            getattr(parameters, name)[select] -= (learning_rates[name] * update).astype(np.float32)

    def restart(self, name: str) -> None:
        """Zeroes one array's moments (as 3DGS does for the opacities it resets): moments that remember the
        gradients from before would scale its next steps by them."""
        for moments in (self.first, self.second):
            moments[name][...] = 0

    def select(self, index) -> None:
        """Keeps the moments of the Gaussians `index` (a mask or indices, in that order)."""
        for moments in (self.first, self.second):
            for name in moments:
                moments[name] = moments[name][index]

    def extend(self, count: int) -> None:
        """Zero moments for `count` Gaussians appended to the parameters."""
        for moments in (self.first, self.second):
            for name, a in moments.items():
                moments[name] = np.concatenate([a, np.zeros((count,) + a.shape[1:], a.dtype)])

    def state(self) -> dict[str, np.ndarray]:
        out = {"adam_steps": np.array(self.steps)}
        for prefix, moments in (("adam_first_", self.first), ("adam_second_", self.second)):
            out.update({prefix + name: a for name, a in moments.items()})
        return out

    def load_state(self, state) -> None:
        self.steps = int(state["adam_steps"])
        for prefix, moments in (("adam_first_", self.first), ("adam_second_", self.second)):
            for name in PARAMETER_NAMES:
                moments[name] = np.array(state[prefix + name])
