"""Random natural wind, ARMA(p, q) per world axis (paper Eq. 25): the wind channel's model of
gusty wind without a spatial law, and its stationary statistics."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from quad_rl.config import (ConfigError, field, require, require_finite, require_positive,
                            require_vector)
from quad_rl.disturbances.base import (DEFAULT_DT_S, HOVER_INPUT, DisturbanceInput,
                                       DisturbanceModel, NormalStream,
                                       require_non_negative_vector)


@dataclasses.dataclass
class ArmaWindConfig:
    p: int = field(1, 'AR order')
    q: int = field(0, 'MA order')
    ar: list[float] = field([], 'chi1_1..chi1_p of Eq. 25; empty with p = 1: chi1 = '
                                'exp(-dt / correlation_time_s)')
    ma: list[float] = field([], 'chi2_1..chi2_q of Eq. 25')
    correlation_time_s: float = field(2.0, 'correlation time of the default AR(1) (s)')
    mean_mps: list[float] = field([1.0, 0.0, 0.0], 'stationary mean per world axis (m/s); '
                                                   'Eq. 25 c = mean (1 - sum chi1)')
    std_mps: list[float] = field([1.0, 1.0, 0.3], 'stationary standard deviation per world axis '
                                                  '(m/s); sets the std of eps_t')

    def validate(self) -> None:
        for name in ('p', 'q'):
            value = getattr(self, name)
            require(isinstance(value, int) and value >= 0, name, value, 'an integer >= 0')
        require_finite('ar', list(self.ar))
        require_finite('ma', list(self.ma))
        require(len(self.ar) == self.p or (not self.ar and self.p == 1), 'ar', self.ar,
                f'p={self.p} coefficients (or [] with p=1 for the correlation-time AR(1))')
        require(len(self.ma) == self.q, 'ma', self.ma, f'q={self.q} coefficients')
        require_positive('correlation_time_s', self.correlation_time_s)
        require_vector('mean_mps', self.mean_mps, 3)
        require_non_negative_vector('std_mps', self.std_mps)
        if self.ar:
            # Stationary iff all roots of 1 - sum chi1_i z^i lie outside the unit circle, i.e.
            # all eigenvalues of the AR companion matrix lie inside it.
            largest = float(np.max(np.abs(np.roots([1.0, *(-np.asarray(self.ar))]))))
            if largest >= 1.0:
                raise ConfigError(
                    f'ar={self.ar!r} is invalid: expected stationary AR coefficients (all roots '
                    f'of 1 - sum ar_i z^i outside the unit circle; here the smallest root has '
                    f'|z| = {1.0 / largest:.4g})')


def arma_coefficients(config: ArmaWindConfig, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The coefficients of Eq. 25.

    Args:
        config: The model's parameters.
        dt_s: The step (s) that turns ``correlation_time_s`` into the default AR(1)'s
            chi1 = exp(-dt / correlation_time_s).

    Returns:
        (chi1 (p,), chi2 (q,)).
    """
    ar = list(config.ar) if config.ar or config.p == 0 else [
        math.exp(-dt_s / config.correlation_time_s)]
    return np.asarray(ar, dtype=float), np.asarray(config.ma, dtype=float)


def _lyapunov(a: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The stationary covariance X = a X a^T + q; SciPy is imported only here, when an ARMA
    model is built (0.2 s that every command's --help and every node start would pay)."""
    from scipy.linalg import solve_discrete_lyapunov
    return solve_discrete_lyapunov(a, q)


def arma_unit_variance(ar: np.ndarray, ma: np.ndarray) -> float:
    """Stationary variance of an ARMA process driven by unit-variance white noise.

    Args:
        ar: chi1 of Eq. 25 (stationary).
        ma: chi2 of Eq. 25.
    """
    a, b, c, _ = _arma_state_space(ar, ma)
    if a.size == 0:
        return 1.0
    cov = _lyapunov(a, b @ b.T)
    return float((c @ cov @ c.T).item()) + 1.0


def _arma_state_space(ar: np.ndarray, ma: np.ndarray) -> tuple:
    """Controllable-canonical (A, B, C, D = 1) form whose output obeys Eq. 25 with c = 0."""
    n = max(len(ar), len(ma))
    phi = np.zeros(n)
    theta = np.zeros(n)
    phi[:len(ar)] = ar
    theta[:len(ma)] = ma
    a = np.zeros((n, n))
    if n:
        a[0, :] = phi
        a[1:, :-1] = np.eye(n - 1)
    b = np.zeros((n, 1))
    if n:
        b[0, 0] = 1.0
    c = (theta + phi)[None, :]
    return a, b, c, 1.0


class ArmaWind(DisturbanceModel):
    """Eq. 25 per world axis: n_t = c + sum chi1_i n_{t-i} + sum_{j<=q} chi2_j eps_{t-j} + eps_t,
    with c and std(eps) set from the stationary mean_mps and std_mps (m/s)."""

    model_name = 'arma_wind'
    channel = 'wind'
    config_class = ArmaWindConfig

    def __init__(self, config: ArmaWindConfig | None = None, dt_s: float = DEFAULT_DT_S) -> None:
        config = ArmaWindConfig() if config is None else config
        config.validate()
        self.ar, self.ma = arma_coefficients(config, dt_s)
        # The default AR(1)'s chi1 = exp(-dt / correlation_time_s) is 1.0 in floating point
        # once dt / correlation_time_s is below half an ulp: a random walk, not stationary.
        require(bool(config.ar) or config.p == 0 or self.ar[0] < 1.0, 'correlation_time_s',
                config.correlation_time_s, f'exp(-dt / correlation_time_s) < 1 at dt = {dt_s:g} s '
                f'(a correlation time below about {dt_s * 2.0 ** 54:.3g} s)')
        self._a, self._b, self._c, _ = _arma_state_space(self.ar, self.ma)
        unit_variance = arma_unit_variance(self.ar, self.ma)
        self.innovation_std_mps = np.asarray(config.std_mps, dtype=float) / math.sqrt(
            unit_variance)
        self.mean_mps = np.asarray(config.mean_mps, dtype=float)
        self.constant_mps = self.mean_mps * (1.0 - float(np.sum(self.ar)))
        if self._a.size:
            cov = _lyapunov(self._a, self._b @ self._b.T)
            values, vectors = np.linalg.eigh(cov)
            # A symmetric square root, since the stationary covariance can be singular.
            self._stationary_root = vectors * np.sqrt(np.clip(values, 0.0, None))
        super().__init__(config, dt_s)

    def _reset_state(self) -> None:
        n = self._a.shape[0]
        # Per-axis state (n, 3) in unit-noise scale, started from the stationary law.
        self._x = self._stationary_root @ self.rng.standard_normal((n, 3)) if n else \
            np.zeros((0, 3))
        self._noise = NormalStream(self.rng, 3)

    def sample(self, t_s: float, state: DisturbanceInput = HOVER_INPUT) -> np.ndarray:
        eps = self._noise.draw()
        if self._x.shape[0]:
            unit = (self._c @ self._x)[0] + eps
            self._x = self._a @ self._x + self._b @ eps[None, :]
        else:
            unit = eps
        return self.mean_mps + self.innovation_std_mps * unit
