"""Disturbance models (paper §4.2, docs/design.md §9): seeded force and wind generators, ROS-free.

World frame ENU; force channel in N at the centre of mass, wind channel in m/s.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar, Mapping, Sequence

import numpy as np

from quad_rl.config import (ConfigError, field, from_mapping, require, require_finite,
                            require_non_negative, require_positive, require_vector)

DEFAULT_DT_S = 1.0 / 30.0
FT_PER_M = 1.0 / 0.3048
MPS_PER_KT = 1852.0 / 3600.0
# MIL-F-8785C's low-altitude Dryden model is defined between these heights.
DRYDEN_MIN_ALTITUDE_FT = 10.0
DRYDEN_MAX_ALTITUDE_FT = 1000.0
CHANNELS = ('force', 'wind')
_AXES = {'x': (0,), 'y': (1,), 'z': (2,)}
_NOISE_BLOCK = 1024


@dataclasses.dataclass
class DisturbanceInput:
    """The vehicle state a model may depend on (world frame)."""
    position_m: np.ndarray = dataclasses.field(
        default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    velocity_mps: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))


HOVER_INPUT = DisturbanceInput()


def _require_axis(name: str, value: Any, allowed: Sequence[str]) -> None:
    require(value in allowed, name, value, f'one of {", ".join(repr(a) for a in allowed)}')


def _require_range(name: str, value: Any, positive: bool = False) -> None:
    require_vector(name, value, 2)
    require(value[0] <= value[1], name, value, '[min, max] with min <= max')
    if positive:
        require(value[0] > 0, name, value, '[min, max] with min > 0')


def _require_non_negative_vector(name: str, value: Any) -> None:
    require_vector(name, value, 3)
    require(all(v >= 0 for v in value), name, value, 'values >= 0')


class _NormalStream:
    """Standard normal draws fetched in blocks: one Generator call per block, not per step,
    while the sequence stays a pure function of the seed. Rows are lists of floats when
    ``as_floats`` (for scalar arithmetic), else arrays."""

    def __init__(self, rng: np.random.Generator, width: int, as_floats: bool = False) -> None:
        self._rng = rng
        self._width = width
        self._as_floats = as_floats
        self._block: Any = []
        self._next = 0

    def draw(self) -> Any:
        if self._next >= len(self._block):
            block = self._rng.standard_normal((_NOISE_BLOCK, self._width))
            self._block = block.tolist() if self._as_floats else block
            self._next = 0
        row = self._block[self._next]
        self._next += 1
        return row


class DisturbanceModel:
    """Base class. ``sample`` is called once per control step with ``t_s`` = time since the
    last ``reset`` (s); stateful models advance by ``dt_s`` per call."""

    model_name: ClassVar[str] = ''
    channel: ClassVar[str] = 'force'
    config_class: ClassVar[type] = type(None)

    def __init__(self, config: Any = None, dt_s: float = DEFAULT_DT_S) -> None:
        require_positive('dt_s', dt_s)
        self.config = self.config_class() if config is None else config
        self.config.validate()
        self.dt_s = float(dt_s)
        self.reset(0)

    def reset(self, seed: int) -> None:
        """Re-seed the generator and clear all state (start of an episode)."""
        require(isinstance(seed, (int, np.integer)) and seed >= 0, 'seed', seed,
                'an integer >= 0')
        self.rng = np.random.default_rng(int(seed))
        self._reset_state()

    def _reset_state(self) -> None:
        pass

    def sample(self, t_s: float, state: DisturbanceInput = HOVER_INPUT) -> np.ndarray:
        """The disturbance (3,) in the world frame: N for 'force', m/s for 'wind'."""
        raise NotImplementedError


# --- general disturbance types (paper §4.2.1, Fig. 3): force channel ---------------------------

@dataclasses.dataclass
class SineConfig:
    amplitude_n: float = field(0.05, 'peak force (N); 0.05 N is ~19 % of the CF2X weight')
    period_s: float = field(2.0, 'period (s)')
    phase_rad: float = field(0.0, 'phase at t = 0 (rad)')
    axis: str = field('x', "world axis the force acts along: 'x', 'y' or 'z'")

    def validate(self) -> None:
        require_non_negative('amplitude_n', self.amplitude_n)
        require_positive('period_s', self.period_s)
        require_finite('phase_rad', self.phase_rad)
        _require_axis('axis', self.axis, tuple(_AXES))


class SineDisturbance(DisturbanceModel):
    """F = amplitude_n * sin(2 pi t / period_s + phase_rad) along one world axis (N)."""

    model_name = 'sine'
    config_class = SineConfig

    def sample(self, t_s: float, state: DisturbanceInput = HOVER_INPUT) -> np.ndarray:
        c = self.config
        out = np.zeros(3)
        out[_AXES[c.axis][0]] = c.amplitude_n * math.sin(2 * math.pi * t_s / c.period_s
                                                         + c.phase_rad)
        return out


@dataclasses.dataclass
class SquareConfig:
    amplitude_n: float = field(0.05, 'force level, +amplitude then -amplitude (N)')
    period_s: float = field(4.0, 'period (s); the level switches every period_s / 2')
    phase_rad: float = field(0.0, 'phase (rad): the level is the sign of '
                                  'sin(2 pi t / period_s + phase_rad)')
    axis: str = field('x', "world axis the force acts along: 'x', 'y' or 'z'")

    def validate(self) -> None:
        require_non_negative('amplitude_n', self.amplitude_n)
        require_positive('period_s', self.period_s)
        require_finite('phase_rad', self.phase_rad)
        _require_axis('axis', self.axis, tuple(_AXES))


class SquareDisturbance(DisturbanceModel):
    """F = amplitude_n * sign(sin(2 pi t / period_s + phase_rad)) along one world axis (N)."""

    model_name = 'square'
    config_class = SquareConfig

    def sample(self, t_s: float, state: DisturbanceInput = HOVER_INPUT) -> np.ndarray:
        c = self.config
        cycle = (t_s / c.period_s + c.phase_rad / (2 * math.pi)) % 1.0
        out = np.zeros(3)
        out[_AXES[c.axis][0]] = c.amplitude_n if cycle < 0.5 else -c.amplitude_n
        return out


@dataclasses.dataclass
class RandomStepConfig:
    hold_range_s: list[float] = field([0.5, 2.0], 'each level is held U[min, max] seconds')
    amplitude_range_n: list[float] = field([-0.06, 0.06], 'each level is U[min, max] (N)')
    axis: str = field('x', "'x', 'y' or 'z'; 'xyz' gives each axis its own levels and holds")

    def validate(self) -> None:
        _require_range('hold_range_s', self.hold_range_s, positive=True)
        _require_range('amplitude_range_n', self.amplitude_range_n)
        _require_axis('axis', self.axis, (*_AXES, 'xyz'))


class RandomStepDisturbance(DisturbanceModel):
    """Piecewise-constant force: uniform random levels held for uniform random times (N)."""

    model_name = 'random_step'
    config_class = RandomStepConfig

    def _reset_state(self) -> None:
        axes = (0, 1, 2) if self.config.axis == 'xyz' else _AXES[self.config.axis]
        self._axes = axes
        self._level = np.zeros(3)
        # Switch times accumulate exact holds (not t_s + hold) so sampling never drifts them.
        self._next_switch_s = {a: 0.0 for a in axes}

    def sample(self, t_s: float, state: DisturbanceInput = HOVER_INPUT) -> np.ndarray:
        c = self.config
        for a in self._axes:
            while t_s >= self._next_switch_s[a]:
                self._level[a] = self.rng.uniform(*c.amplitude_range_n)
                self._next_switch_s[a] += self.rng.uniform(*c.hold_range_s)
        return self._level.copy()


@dataclasses.dataclass
class GaussianConfig:
    sigma_n: list[float] = field([0.03, 0.03, 0.03],
                                 'standard deviation per world axis x, y, z (N)')

    def validate(self) -> None:
        _require_non_negative_vector('sigma_n', self.sigma_n)


class GaussianNoiseDisturbance(DisturbanceModel):
    """Zero-mean Gaussian white noise force, independent per step and per axis (N)."""

    model_name = 'gaussian'
    config_class = GaussianConfig

    def _reset_state(self) -> None:
        self._noise = _NormalStream(self.rng, 3)
        self._sigma = np.asarray(self.config.sigma_n, dtype=float)

    def sample(self, t_s: float, state: DisturbanceInput = HOVER_INPUT) -> np.ndarray:
        return self._sigma * self._noise.draw()


# --- Dryden turbulence, mean wind, shear and gust (paper Eq. 24): wind channel ----------------

@dataclasses.dataclass
class DrydenConfig:
    w20_kt: float = field(15.0, 'wind speed at 20 ft (kt): 15 light, 30 moderate, 45 severe; '
                                'sets sigma_w = 0.1 W20 and the shear profile')
    wind_direction_rad: float = field(0.0, 'azimuth the mean wind blows toward, from +x toward '
                                           '+y (rad); the turbulence u axis')
    mean_wind_mps: list[float] = field([0.0, 0.0, 0.0],
                                       'A in Eq. 24: constant wind, world frame (m/s)')
    shear_enabled: bool = field(True, 'add the MIL-F-8785C log-law shear profile')
    shear_roughness_ft: float = field(0.15, 'z0 of the shear law (ft): 0.15 terminal flight '
                                            'phase (category C), 2.0 other phases')
    shear_min_altitude_ft: float = field(3.0, 'the shear law is evaluated at max(h, this) (ft); '
                                              'the MIL-F-8785C profile starts at 3 ft')
    turbulence_enabled: bool = field(True, 'add the Dryden turbulence')
    min_airspeed_mps: float = field(0.5, 'V = |v| + this (m/s): frozen turbulence needs V > 0 '
                                         'at hover')
    gust_amplitude_mps: list[float] = field([1.0, 0.0, 0.0], 'V_m of the 1-cos gust along u '
                                                             '(downwind), v (left), w (up) (m/s)')
    gust_length_m: float = field(2.0, 'd_m: distance over which the gust ramps up (m)')
    gust_start_s: float = field(2.0, 'time after reset at which the gust starts (s)')

    def validate(self) -> None:
        require_non_negative('w20_kt', self.w20_kt)
        require_finite('wind_direction_rad', self.wind_direction_rad)
        require_vector('mean_wind_mps', self.mean_wind_mps, 3)
        require_positive('shear_roughness_ft', self.shear_roughness_ft)
        require_positive('shear_min_altitude_ft', self.shear_min_altitude_ft)
        require(self.shear_roughness_ft < min(self.shear_min_altitude_ft, 20.0),
                'shear_roughness_ft', self.shear_roughness_ft,
                f'a value below shear_min_altitude_ft={self.shear_min_altitude_ft} and 20 ft')
        require_positive('min_airspeed_mps', self.min_airspeed_mps)
        require_vector('gust_amplitude_mps', self.gust_amplitude_mps, 3)
        require_positive('gust_length_m', self.gust_length_m)
        require_non_negative('gust_start_s', self.gust_start_s)


@dataclasses.dataclass(frozen=True)
class DrydenScales:
    """MIL-F-8785C low-altitude scale lengths (m) and intensities (m/s) at one altitude."""
    length_u_m: float
    length_v_m: float
    length_w_m: float
    sigma_u_mps: float
    sigma_v_mps: float
    sigma_w_mps: float


def dryden_scales(altitude_m: float, w20_kt: float) -> DrydenScales:
    """Scale lengths and intensities, h in ft clipped to [10, 1000] ft (MIL-F-8785C)."""
    h_ft = min(max(altitude_m * FT_PER_M, DRYDEN_MIN_ALTITUDE_FT), DRYDEN_MAX_ALTITUDE_FT)
    k = 0.177 + 0.000823 * h_ft
    length_uv_m = h_ft / k ** 1.2 / FT_PER_M
    sigma_w = 0.1 * w20_kt * MPS_PER_KT
    sigma_uv = sigma_w / k ** 0.4
    return DrydenScales(length_uv_m, length_uv_m, h_ft / FT_PER_M, sigma_uv, sigma_uv, sigma_w)


def shear_wind_mps(altitude_m: float, w20_kt: float, roughness_ft: float,
                   min_altitude_ft: float) -> float:
    """Mean wind speed of the MIL-F-8785C shear law W20 ln(h/z0)/ln(20/z0) (m/s)."""
    h_ft = max(altitude_m * FT_PER_M, min_altitude_ft)
    return w20_kt * MPS_PER_KT * math.log(h_ft / roughness_ft) / math.log(20.0 / roughness_ft)


# Stationary covariance of the normalised 2-state Dryden cascade x1' = a(w - x1),
# x2' = a(x1 - x2), y = sqrt(3) x1 + (1 - sqrt(3)) x2 with white-noise intensity 1/a: it does
# not depend on a = V/L, so the process stays stationary while V and h change.
DRYDEN_VW_OUTPUT = (math.sqrt(3.0), 1.0 - math.sqrt(3.0))
DRYDEN_VW_COVARIANCE = ((0.5, 0.25), (0.25, 0.25))


def _regularised_gamma_123(x: float) -> tuple[float, float, float]:
    """P(1, x), P(2, x), P(3, x) = 1 - exp(-x) sum_{k<n} x^k / k!, accurate for small x."""
    if x >= 0.5:
        e = math.exp(-x)
        return 1.0 - e, 1.0 - e * (1.0 + x), 1.0 - e * (1.0 + x + 0.5 * x * x)
    # The series e^-x sum_{k>=n} x^k/k! avoids the cancellation of the closed forms.
    term2 = 0.5 * x * x
    term, k, tail = term2 * x / 3.0, 3, 0.0
    while term > 1e-17 * tail:
        tail += term
        k += 1
        term *= x / k
    e = math.exp(-x)
    p3 = e * tail
    p2 = p3 + e * term2
    return p2 + e * x, p2, p3


def dryden_vw_discretisation(a_dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation (transition, noise covariance) over one step of the normalised
    v/w cascade, for a_dt = V dt / L.

    The noise covariance Q = P - Phi P Phi^T (P the stationary covariance) is the Van Loan
    integral in closed form; its entries are regularised incomplete gamma functions of
    x = 2 a dt."""
    rho = math.exp(-a_dt)
    transition = np.array([[rho, 0.0], [a_dt * rho, rho]])
    p1, p2, p3 = _regularised_gamma_123(2.0 * a_dt)
    covariance = np.array([[p1 / 2, p2 / 4], [p2 / 4, p3 / 4]])
    return transition, covariance


def _dryden_vw_step(a_dt: float) -> tuple[float, float, float, float, float]:
    """(rho, a_dt rho, l11, l21, l22): transition and Cholesky factor of the step noise."""
    rho = math.exp(-a_dt)
    p1, p2, p3 = _regularised_gamma_123(2.0 * a_dt)
    l11 = math.sqrt(p1 / 2)
    l21 = p2 / 4 / l11
    l22 = math.sqrt(max(p3 / 4 - l21 * l21, 0.0))
    return rho, a_dt * rho, l11, l21, l22


def dryden_psd(frequency_hz: np.ndarray, length_m: float, sigma_mps: float, airspeed_mps: float,
               component: str) -> np.ndarray:
    """One-sided MIL-F-8785C Dryden PSD in (m/s)^2/Hz of component 'u', 'v' or 'w'."""
    t = length_m / airspeed_mps
    omega_t = 2 * np.pi * np.asarray(frequency_hz, dtype=float) * t
    if component == 'u':
        per_rad = sigma_mps ** 2 * 2 * t / np.pi / (1 + omega_t ** 2)
    else:
        per_rad = sigma_mps ** 2 * t / np.pi * (1 + 3 * omega_t ** 2) / (1 + omega_t ** 2) ** 2
    return 2 * np.pi * per_rad


class DrydenTurbulence(DisturbanceModel):
    """Eq. 24 wind n = A + n_shear + n_dryden + n_gust (m/s, world frame).

    u is along the mean wind azimuth, v to its left, w up. V = |v| + min_airspeed_mps; the
    gust's distance x integrates V from gust_start_s (so it also ramps at hover)."""

    model_name = 'dryden'
    channel = 'wind'
    config_class = DrydenConfig

    def _reset_state(self) -> None:
        c = self.config
        self._noise = _NormalStream(self.rng, 5, as_floats=True)
        z = self._noise.draw()
        # Drawn from the stationary law so the variance is sigma^2 from the first step; the
        # Cholesky factor of DRYDEN_VW_COVARIANCE is [[1/sqrt(2), 0], [1/sqrt(8), 1/sqrt(8)]].
        self._u = z[0]
        self._v = (math.sqrt(0.5) * z[1], math.sqrt(0.125) * z[1] + math.sqrt(0.125) * z[2])
        self._w = (math.sqrt(0.5) * z[3], math.sqrt(0.125) * z[3] + math.sqrt(0.125) * z[4])
        self._gust_distance_m = 0.0
        self._cache_key: tuple[float, float] | None = None
        self._cos = math.cos(c.wind_direction_rad)
        self._sin = math.sin(c.wind_direction_rad)
        gu, gv, gw = c.gust_amplitude_mps
        self._gust = (self._cos * gu - self._sin * gv, self._sin * gu + self._cos * gv, gw)

    def _coefficients(self, altitude_m: float, airspeed_mps: float) -> tuple:
        key = (altitude_m, airspeed_mps)
        if key != self._cache_key:
            s = dryden_scales(altitude_m, self.config.w20_kt)
            a_u = airspeed_mps * self.dt_s / s.length_u_m
            self._cache = (s, math.exp(-a_u), math.sqrt(-math.expm1(-2.0 * a_u)),
                           _dryden_vw_step(airspeed_mps * self.dt_s / s.length_v_m),
                           _dryden_vw_step(airspeed_mps * self.dt_s / s.length_w_m))
            self._cache_key = key
        return self._cache

    def sample(self, t_s: float, state: DisturbanceInput = HOVER_INPUT) -> np.ndarray:
        c = self.config
        altitude_m = float(state.position_m[2])
        vx, vy, vz = (float(v) for v in state.velocity_mps)
        airspeed_mps = math.sqrt(vx * vx + vy * vy + vz * vz) + c.min_airspeed_mps
        along, left, up = 0.0, 0.0, 0.0
        if c.shear_enabled:
            along = shear_wind_mps(altitude_m, c.w20_kt, c.shear_roughness_ft,
                                   c.shear_min_altitude_ft)
        if c.turbulence_enabled:
            s, rho_u, gain_u, (rv, bv, v11, v21, v22), (rw, bw, w11, w21, w22) = \
                self._coefficients(altitude_m, airspeed_mps)
            cv, cw = DRYDEN_VW_OUTPUT
            along += s.sigma_u_mps * self._u
            left += s.sigma_v_mps * (cv * self._v[0] + cw * self._v[1])
            up += s.sigma_w_mps * (cv * self._w[0] + cw * self._w[1])
            e0, e1, e2, e3, e4 = self._noise.draw()
            self._u = rho_u * self._u + gain_u * e0
            v1, v2 = self._v
            self._v = (rv * v1 + v11 * e1, bv * v1 + rv * v2 + v21 * e1 + v22 * e2)
            w1, w2 = self._w
            self._w = (rw * w1 + w11 * e3, bw * w1 + rw * w2 + w21 * e3 + w22 * e4)
        wind = [c.mean_wind_mps[0] + self._cos * along - self._sin * left,
                c.mean_wind_mps[1] + self._sin * along + self._cos * left,
                c.mean_wind_mps[2] + up]
        if t_s >= c.gust_start_s:
            x = self._gust_distance_m
            ramp = 0.5 * (1.0 - math.cos(math.pi * x / c.gust_length_m)) \
                if x < c.gust_length_m else 1.0
            wind = [wi + ramp * gi for wi, gi in zip(wind, self._gust)]
            self._gust_distance_m += airspeed_mps * self.dt_s
        return np.array(wind)


# --- random natural wind, ARMA(p, q) (paper Eq. 25): wind channel -------------------------------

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
        _require_non_negative_vector('std_mps', self.std_mps)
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
    """(chi1, chi2) of Eq. 25, resolving the default correlation-time AR(1)."""
    ar = list(config.ar) if config.ar or config.p == 0 else [
        math.exp(-dt_s / config.correlation_time_s)]
    return np.asarray(ar, dtype=float), np.asarray(config.ma, dtype=float)


def _lyapunov(a: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The stationary covariance X = a X a^T + q; SciPy is imported only here, when an ARMA
    model is built (0.2 s that every command's --help and every node start would pay)."""
    from scipy.linalg import solve_discrete_lyapunov
    return solve_discrete_lyapunov(a, q)


def arma_unit_variance(ar: np.ndarray, ma: np.ndarray) -> float:
    """Stationary variance of an ARMA process driven by unit-variance white noise."""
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
        self._noise = _NormalStream(self.rng, 3)

    def sample(self, t_s: float, state: DisturbanceInput = HOVER_INPUT) -> np.ndarray:
        eps = self._noise.draw()
        if self._x.shape[0]:
            unit = (self._c @ self._x)[0] + eps
            self._x = self._a @ self._x + self._b @ eps[None, :]
        else:
            unit = eps
        return self.mean_mps + self.innovation_std_mps * unit


# --- composition, seeding, factory ---------------------------------------------------------------

MODELS: dict[str, type[DisturbanceModel]] = {
    m.model_name: m for m in (SineDisturbance, SquareDisturbance, RandomStepDisturbance,
                              GaussianNoiseDisturbance, DrydenTurbulence, ArmaWind)}
MODEL_NAMES = tuple(MODELS)


class ComposedDisturbance:
    """A sum of models, force and wind channels kept apart."""

    def __init__(self, models: Sequence[DisturbanceModel],
                 names: Sequence[str] | None = None) -> None:
        self.models = list(models)
        self.names = list(names) if names is not None else [m.model_name for m in self.models]
        require(len(self.names) == len(self.models), 'names', self.names,
                f'{len(self.models)} names, one per model')
        self.channels = [m.channel for m in self.models]
        for name, channel in zip(self.names, self.channels):
            require(channel in CHANNELS, f'{name}.channel', channel, f'one of {CHANNELS}')

    def reset(self, seed: int) -> None:
        """Seed every component with its own SeedSequence child of ``seed``."""
        require(isinstance(seed, (int, np.integer)) and seed >= 0, 'seed', seed,
                'an integer >= 0')
        children = np.random.SeedSequence(int(seed)).spawn(len(self.models))
        for model, child in zip(self.models, children):
            model.reset(int(child.generate_state(1, np.uint64)[0] >> np.uint64(1)))

    def sample_each(self, t_s: float, state: DisturbanceInput = HOVER_INPUT
                    ) -> list[np.ndarray]:
        """Each model's (3,) sample for this step, in model order (advances every model)."""
        return [m.sample(t_s, state) for m in self.models]

    def step(self, t_s: float, state: DisturbanceInput = HOVER_INPUT
             ) -> tuple[np.ndarray, np.ndarray]:
        """(total force (3,) N, total wind (3,) m/s), world frame, for this step."""
        return self.totals(self.sample_each(t_s, state))

    def totals(self, samples: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        force_n = np.zeros(3)
        wind_mps = np.zeros(3)
        for channel, value in zip(self.channels, samples):
            if channel == 'force':
                force_n += value
            else:
                wind_mps += value
        return force_n, wind_mps


def build_model(model: str, params: Mapping[str, Any] | None = None,
                dt_s: float = DEFAULT_DT_S, name: str | None = None) -> DisturbanceModel:
    """One model from its name and parameter mapping; errors name ``<name>.<parameter>``."""
    name = name or model
    require(isinstance(model, str) and model in MODELS, f'{name}.model' if name != model
            else 'model', model, f'one of {", ".join(MODEL_NAMES)}')
    cls = MODELS[model]
    try:
        config = from_mapping(cls.config_class, dict(params or {}))
    except ConfigError as exc:
        raise ConfigError(f'{name}.{exc}') from None
    return cls(config, dt_s)


def build_disturbance(spec: Sequence[Mapping[str, Any]] | Mapping[str, Any],
                      dt_s: float = DEFAULT_DT_S) -> ComposedDisturbance:
    """Models from ``{'model': 'sine', ...params}`` dicts (an optional ``name`` key labels one
    instance); duplicate names get a ``_2``, ``_3``... suffix."""
    require_positive('dt_s', dt_s)
    entries = [spec] if isinstance(spec, Mapping) else list(spec)
    models, names = [], []
    for entry in entries:
        require(isinstance(entry, Mapping), 'spec', entry,
                "a mapping like {'model': 'sine', ...parameters}")
        params = dict(entry)
        require('model' in params, 'model', None, f'one of {", ".join(MODEL_NAMES)}')
        model = params.pop('model')
        name = str(params.pop('name', model))
        unique, k = name, 2
        while unique in names:
            unique, k = f'{name}_{k}', k + 1
        models.append(build_model(model, params, dt_s, name))
        names.append(unique)
    return ComposedDisturbance(models, names)
