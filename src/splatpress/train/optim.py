"""Adam over the splat parameters, with the row operations densification needs (Kingma & Ba 2015; the optimiser
of Kerbl et al. 2023, §5).

One :class:`Adam` holds the first and second moments of every parameter array, shaped like the array. As in
``torch.optim.Adam`` (the reference trainer's optimiser): m ← β1·m + (1 − β1)·g, v ← β2·v + (1 − β2)·g²,
θ ← θ − lr/(1 − β1ᵗ) · m / (√v/√(1 − β2ᵗ) + ε), with β = (0.9, 0.999), ε = 1e-15, every row updated every step
(rows a view did not see move on their momentum), and the step count t shared by all rows, so rows appended by
densification start with zero moments under the running bias correction, as the reference's
``cat_tensors_to_optimizer`` leaves them.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import prange

BETA1 = 0.9
BETA2 = 0.999
EPS = 1e-15


_BLOCK = 16384


@numba.njit(parallel=True, cache=True)
def _adam_kernel(param, grad, m, v, step_size, beta1, beta2, bc2_sqrt, eps):
    """One Adam step on flat float32 arrays; ``step_size`` (K,) is lr/(1 − β1ᵗ) of each of the K columns of a
    row. Blocks of contiguous elements run in parallel; each element's update is independent."""
    k = step_size.shape[0]
    rows = param.shape[0] // k
    one = np.float32(1.0)
    b1c = one - beta1
    b2c = one - beta2
    inv_bc2 = one / bc2_sqrt
    per_block = max(1, _BLOCK // k)
    for blk in prange((rows + per_block - 1) // per_block):
        lo = blk * per_block
        hi = min(rows, lo + per_block)
        if k == 1:
            s = step_size[0]
            for e in range(lo, hi):
                g = grad[e]
                mj = beta1 * m[e] + b1c * g
                vj = beta2 * v[e] + b2c * (g * g)
                m[e] = mj
                v[e] = vj
                param[e] -= s * mj / (np.sqrt(vj) * inv_bc2 + eps)
        else:
            for i in range(lo, hi):
                base = i * k
                for j in range(k):
                    e = base + j
                    g = grad[e]
                    mj = beta1 * m[e] + b1c * g
                    vj = beta2 * v[e] + b2c * (g * g)
                    m[e] = mj
                    v[e] = vj
                    param[e] -= step_size[j] * mj / (np.sqrt(vj) * inv_bc2 + eps)


class Adam:
    """Adam state for a dict of parameter arrays (first axis = splats), updated in place."""

    def __init__(self, params: dict[str, np.ndarray]) -> None:
        self.m = {name: np.zeros_like(p) for name, p in params.items()}
        self.v = {name: np.zeros_like(p) for name, p in params.items()}
        self.step_count = 0

    def step(self, params: dict[str, np.ndarray], grads: dict[str, np.ndarray], lrs: dict[str, np.ndarray]) -> None:
        """One step for every array; ``lrs[name]`` is a scalar or one rate per element of a row."""
        self.step_count += 1
        t = self.step_count
        bc1 = 1.0 - BETA1**t
        bc2_sqrt = float(np.sqrt(1.0 - BETA2**t))
        for name, p in params.items():
            lr = np.asarray(lrs[name], np.float64).reshape(-1)
            k = 1 if lr.size == 1 else p.size // max(1, p.shape[0])
            lr = np.broadcast_to(lr, (k,))
            step_size = (lr / bc1).astype(np.float32)
            _adam_kernel(p.reshape(-1), np.ascontiguousarray(grads[name], np.float32).reshape(-1),
                         self.m[name].reshape(-1), self.v[name].reshape(-1), step_size, np.float32(BETA1),
                         np.float32(BETA2), np.float32(bc2_sqrt), np.float32(EPS))

    def keep(self, index: np.ndarray) -> None:
        """Keep only the rows ``index`` (a mask or indices), in that order (pruning, reordering)."""
        for state in (self.m, self.v):
            for name in state:
                state[name] = np.ascontiguousarray(state[name][index])

    def append(self, count: int) -> None:
        """Append ``count`` rows of zero moments (new splats)."""
        for state in (self.m, self.v):
            for name, arr in state.items():
                state[name] = np.concatenate([arr, np.zeros((count, *arr.shape[1:]), arr.dtype)])

    def reset(self, name: str) -> None:
        """Zero the moments of one parameter (the reference's opacity reset replaces the tensor's state)."""
        self.m[name][...] = 0.0
        self.v[name][...] = 0.0
