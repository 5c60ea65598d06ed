"""RBF network of eq (11) with the online update laws of eq (19) / (22).

Input normalisation (a decision, see docs/paper.md): the network's 9 inputs
``kappa = [e (3), e_dot (3), ref (3)]`` (Sec IV: ``[e_p, e_p_dot, Gamma_d]``) reach 25 m in
Sec IV-A while the centres lie in [-0.5, 0.5]^9; fed raw, every Gaussian is below 1e-20 there and the
network does nothing. Each input therefore enters as ``tanh(x / scale)`` with one scale per group
(``input_scale = (e, e_dot, ref)`` in the config): bounded in (-1, 1) however large the error,
linear for small errors. With width h = 1, max(Phi) stays above exp(-9 * 1.5**2 / 2) ~ 4e-5 for
any input, and is 0.44-0.88 at the start and the end of each Sec IV-A setpoint (up to 25 m;
tests/control/test_rbfn.py).

Features ``phi_j = exp(-|kn - c_j|^2 / (2 h^2))`` use ``|kn - c|^2 = |kn|^2 - 2 c.kn + |c|^2``
(one 70x9 mat-vec per step). One vehicle (`RBFN.features_of`, the control loop's path): the
normalisation on Python floats and the exponent in one mat-vec of the augmented matrix
``[C / h^2 | -|c|^2 / (2 h^2) | -1]`` with ``[kn, 1, |kn|^2 / (2 h^2)]``, then one ``exp`` in place
(the same formula; equal to :meth:`RBFN.features_raw` to rounding, tests/control/test_rbfn.py).
"""

from __future__ import annotations

import math

import numpy as np

from companion.control.params import RbfParams


class RBFN:
    """``neurons`` Gaussian units over 9 normalised inputs, ``n_out`` = 3 outputs (one per axis).

    Parameters
    ----------
    params : RbfParams
        Width, initial weight, centre range, input scales.
    seed : int
        Seed of the generator that draws the centres, uniform in [-half_range, half_range].
    """

    N_IN = 9

    def __init__(self, params: RbfParams, seed: int, n_out: int = 3):
        rng = np.random.default_rng(seed)
        a = params.centre_half_range
        self.centres = rng.uniform(-a, a, size=(params.neurons, self.N_IN))
        self.centres.setflags(write=False)
        h2 = params.width**2
        self._c_over_h2 = self.centres / h2
        self._cc_over_2h2 = np.einsum("ij,ij->i", self.centres, self.centres) / (2.0 * h2)
        self._inv_2h2 = 1.0 / (2.0 * h2)
        self._inv_scale = 1.0 / np.repeat(np.asarray(params.input_scale, dtype=float), 3)
        self._inv_scale_floats = tuple(self._inv_scale.tolist())
        # [C / h^2 | -|c|^2 / (2 h^2) | -1]: eq (11)'s exponent as one mat-vec (`features_of`)
        self._c_aug = np.ascontiguousarray(np.column_stack(
            (self._c_over_h2, -self._cc_over_2h2, -np.ones(params.neurons))))
        self.weight_init = float(params.weight_init)
        self.n_out = n_out

    def initial_weights(self) -> np.ndarray:
        """``(neurons, n_out)`` array filled with ``weight_init`` (Sec IV: 0.01)."""
        return np.full((self.centres.shape[0], self.n_out), self.weight_init)

    def features(self, e: np.ndarray, e_dot: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """Phi of eq (11) for inputs ``[e, e_dot, ref]``: ``(neurons,)`` activations in (0, 1]."""
        return self.features_raw(np.concatenate((e, e_dot, ref)))

    def features_of(self, kappa, out: np.ndarray | None = None) -> np.ndarray:
        """Phi of eq (11), ``(neurons,)``, for one raw input ``kappa = [e, e_dot, ref]`` given as 9
        Python floats (one vehicle: numpy's per-call cost dominates on 9 numbers). A new array, or
        written into ``out`` (a contiguous (neurons,) float64 array, e.g. a row of a buffer) and
        returned; the same values either way."""
        k0, k1, k2, k3, k4, k5, k6, k7, k8 = kappa
        s0, s1, s2, s3, s4, s5, s6, s7, s8 = self._inv_scale_floats
        t = math.tanh
        n0, n1, n2, n3, n4, n5, n6, n7, n8 = (t(k0 * s0), t(k1 * s1), t(k2 * s2), t(k3 * s3), t(k4 * s4), t(k5 * s5),
                                              t(k6 * s6), t(k7 * s7), t(k8 * s8))  # normalised inputs
        kk = n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3 + n4 * n4 + n5 * n5 + n6 * n6 + n7 * n7 + n8 * n8  # |kn|^2
        phi = np.dot(self._c_aug, np.array((n0, n1, n2, n3, n4, n5, n6, n7, n8, 1.0, kk * self._inv_2h2)), out)
        return np.exp(phi, phi)  # eq (11), in place

    def features_raw(self, kappa: np.ndarray) -> np.ndarray:
        """Phi of eq (11) for the raw 9-vector ``kappa = [e, e_dot, ref]`` (or (n, 9) -> (n, neurons))."""
        kn = np.tanh(kappa * self._inv_scale)
        if kn.ndim == 1:
            return np.exp(np.dot(self._c_over_h2, kn) - (self._cc_over_2h2 + np.dot(kn, kn) * self._inv_2h2))  # eq (11)
        # a batch (n, 9) -> (n, neurons): the same formula row by row
        kk = np.einsum("ni,ni->n", kn, kn)[:, None]
        return np.exp(np.matmul(kn, self._c_over_h2.T) - (self._cc_over_2h2 + kk * self._inv_2h2))  # eq (11)

    def features_t(self, kappa_t: np.ndarray) -> np.ndarray:
        """Phi of eq (11) for a batch given axis-major: ``kappa_t`` (9, n) -> (neurons, n) (the
        batch simulator's layout, companion.control.neural_fxsmc_batch): :meth:`features_of`'s
        formula (the augmented matrix, one matrix product) for every column at once; equal to
        it to rounding (the sums in another order)."""
        n = kappa_t.shape[1]
        aug = np.empty((self.N_IN + 2, n))  # [kn; 1; |kn|^2 / (2 h^2)] per column
        kn = aug[:self.N_IN]
        np.multiply(kappa_t, self._inv_scale[:, None], out=kn)
        np.tanh(kn, out=kn)  # normalised inputs
        aug[self.N_IN] = 1.0
        np.multiply(np.einsum("in,in->n", kn, kn), self._inv_2h2, out=aug[self.N_IN + 1])
        z = np.dot(self._c_aug, aug)  # the exponent of eq (11), (neurons, n)
        return np.exp(z, out=z)  # eq (11)


def update_weights(w: np.ndarray, phi: np.ndarray, s_xi: np.ndarray, gain, varsigma: float) -> np.ndarray:
    """One explicit-Euler step of ``W_dot = (1/rho1)(Phi S^T Xi - varsigma W)`` (eq 19 / 22).

    ``s_xi`` = ``S * diag(Xi)`` (3,); ``gain`` = ``dt / rho1`` (scalar, or (3,) with 0 on axes whose
    adaptation is held: anti-windup). Returns a new ``(neurons, 3)`` array (``w`` is not modified).
    """
    return w * (1.0 - gain * varsigma) + phi[:, None] * (gain * s_xi)
