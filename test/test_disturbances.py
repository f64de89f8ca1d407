"""Disturbance models against theory; tolerances are standard errors from the sample size."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.signal
import scipy.special

from quad_rl.config import ConfigError, episode_seed, load_ros_yaml
from quad_rl.disturbances import params as params_form
from quad_rl import disturbances as dist
from quad_rl.disturbances.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]
DT = 1.0 / 30.0
FS = 30.0
KT = 1852.0 / 3600.0
FT = 0.3048
# Two-sided z-score: every check below is a fixed-seed draw; 4.5 SE keeps the family-wise
# false-alarm rate of ~40 comparisons under 1e-3 for any seed.
Z = 4.5


def series(model, steps, state=dist.HOVER_INPUT, seed=0):
    model.reset(seed)
    return np.array([model.sample(k * DT, state) for k in range(steps)])


def variance_se(rho_sum_sq: float, sigma2: float, n: int) -> float:
    """SE of mean(x^2) for a zero-mean Gaussian series: var = 2 sigma^4 sum_k rho_k^2 / n."""
    return sigma2 * math.sqrt(2.0 * rho_sum_sq / n)


def bartlett_se(rho: np.ndarray, lag: int, n: int) -> float:
    """Bartlett's standard error of the sample autocorrelation at ``lag`` (rho: lags 0..M)."""
    m_max = len(rho) - 1 - lag
    full = np.concatenate([rho[:0:-1], rho])          # lags -M..M
    centre = len(rho) - 1

    def r(k):
        return full[centre + k]

    ms = np.arange(-m_max, m_max + 1)
    terms = (r(ms) ** 2 + r(ms + lag) * r(ms - lag) + 2 * r(lag) ** 2 * r(ms) ** 2
             - 4 * r(lag) * r(ms) * r(ms - lag))
    return math.sqrt(max(terms.sum(), 0.0) / n)


def sample_acf(x: np.ndarray, lags, demean: bool) -> np.ndarray:
    x = x - x.mean() if demean else x
    denom = float(np.dot(x, x))
    return np.array([np.dot(x[:len(x) - k], x[k:]) / denom for k in lags])


# --- general types ---------------------------------------------------------------------------

def test_gaussian_variance_and_whiteness():
    sigma = [0.03, 0.02, 0.0]
    n = 20000
    x = series(dist.GaussianNoiseDisturbance(dist.GaussianConfig(sigma_n=sigma), DT), n)
    assert dist.GaussianNoiseDisturbance.channel == 'force'
    for a in range(2):
        s2 = sigma[a] ** 2
        assert abs(np.mean(x[:, a] ** 2) - s2) < Z * variance_se(1.0, s2, n)
        assert abs(x[:, a].mean()) < Z * sigma[a] / math.sqrt(n)
        for lag in (1, 2, 5):
            assert abs(sample_acf(x[:, a], [lag], demean=False)[0]) < Z / math.sqrt(n)
    assert not x[:, 2].any()
    assert abs(np.corrcoef(x[:, 0], x[:, 1])[0, 1]) < Z / math.sqrt(n)


def test_sine_amplitude_period_phase():
    amplitude, period, phase = 0.05, 2.0, 0.3
    cfg = dist.SineConfig(amplitude_n=amplitude, period_s=period, phase_rad=phase, axis='y')
    per = round(period / DT)
    x = series(dist.SineDisturbance(cfg, DT), 10 * per)
    assert not x[:, [0, 2]].any()
    y = x[:, 1]
    assert y[0] == pytest.approx(amplitude * math.sin(phase), abs=1e-15)
    assert np.max(np.abs(y)) <= amplitude + 1e-15
    np.testing.assert_allclose(y[per:], y[:-per], atol=1e-12)
    # Equally spaced samples over whole periods: mean sin^2 = 1/2 exactly.
    assert math.sqrt(np.mean(y ** 2)) == pytest.approx(amplitude / math.sqrt(2), rel=1e-9)
    # The fundamental is the only spectral line.
    spectrum = np.abs(np.fft.rfft(y))
    assert int(np.argmax(spectrum)) == 10
    assert spectrum[11:].max() < 1e-9 * spectrum[10]


def test_square_levels_period_duty():
    amplitude, period = 0.04, 4.0
    quarter = math.pi / 2           # a quarter period phase advance
    cfg = dist.SquareConfig(amplitude_n=amplitude, period_s=period, phase_rad=quarter, axis='z')
    per = round(period / DT)
    x = series(dist.SquareDisturbance(cfg, DT), 8 * per)
    z = x[:, 2]
    assert not x[:, :2].any()
    assert set(np.unique(z)) == {-amplitude, amplitude}
    assert np.mean(z > 0) == pytest.approx(0.5, abs=1.0 / len(z))
    switches = np.flatnonzero(np.diff(z)) + 1
    # First switch after period/4 (phase pi/2), then every period/2, within one step.
    assert abs(switches[0] - per / 4) <= 1
    assert np.all(np.abs(np.diff(switches) - per / 2) <= 1)
    assert len(switches) == pytest.approx(2 * 8 - 1, abs=1)


def test_random_step_holds_and_levels():
    hold, amp = (0.2, 0.6), (-0.1, 0.05)
    cfg = dist.RandomStepConfig(hold_range_s=list(hold), amplitude_range_n=list(amp), axis='x')
    n = 30000
    x = series(dist.RandomStepDisturbance(cfg, DT), n)[:, 0]
    switches = np.flatnonzero(np.diff(x)) + 1
    holds_s = np.diff(switches) * DT
    count = len(holds_s)
    assert count > 1000
    # Switch instants are quantised to the step: each measured hold is off by < 1 step.
    assert holds_s.min() >= hold[0] - DT - 1e-9 and holds_s.max() <= hold[1] + DT + 1e-9
    assert holds_s.min() < hold[0] + 0.05 * (hold[1] - hold[0]) + DT
    assert holds_s.max() > hold[1] - 0.05 * (hold[1] - hold[0]) - DT
    # The quantisation telescopes: the mean is off by at most 2 dt / count.
    se_hold = (hold[1] - hold[0]) / math.sqrt(12 * count)
    assert abs(holds_s.mean() - np.mean(hold)) < Z * se_hold + 2 * DT / count
    levels = x[switches]
    assert levels.min() >= amp[0] and levels.max() <= amp[1]
    se_level = (amp[1] - amp[0]) / math.sqrt(12 * len(levels))
    assert abs(levels.mean() - np.mean(amp)) < Z * se_level


def test_random_step_per_axis_independent():
    cfg = dist.RandomStepConfig(axis='xyz')
    x = series(dist.RandomStepDisturbance(cfg, DT), 3000)
    changes = [set(np.flatnonzero(np.diff(x[:, a]))) for a in range(3)]
    assert all(len(c) > 20 for c in changes)
    assert changes[0] != changes[1] and changes[1] != changes[2]


# --- Dryden ------------------------------------------------------------------------------------

DRYDEN_STATE = dist.DisturbanceInput(np.array([0.0, 0.0, 5.0]), np.array([20.0, 0.0, 0.0]))
DRYDEN_V = 20.0 + 0.5           # |v| + min_airspeed_mps
DRYDEN_STEPS = int(2 * 3600 * FS)


def mil_scales(h_m: float, w20_kt: float):
    """MIL-F-8785C low altitude, restated from docs/design.md §9 (independent of the module)."""
    h = max(h_m / FT, 10.0)
    k = 0.177 + 0.000823 * h
    sigma_w = 0.1 * w20_kt * KT
    horizontal = (h / k ** 1.2 * FT, sigma_w / k ** 0.4)
    return {'u': horizontal, 'v': horizontal, 'w': (h * FT, sigma_w)}


def dryden_acf(component: str, tau_s: np.ndarray, length_m: float) -> np.ndarray:
    a = DRYDEN_V * np.abs(tau_s) / length_m
    return np.exp(-a) if component == 'u' else (1 - a / 2) * np.exp(-a)


def dryden_psd_one_sided(component: str, f_hz: np.ndarray, length_m: float, sigma: float):
    """(m/s)^2/Hz; MIL-F-8785C Phi(omega) over omega in [0, inf) times 2 pi."""
    t = length_m / DRYDEN_V
    wt = 2 * np.pi * f_hz * t
    if component == 'u':
        phi = sigma ** 2 * 2 * t / np.pi / (1 + wt ** 2)
    else:
        phi = sigma ** 2 * t / np.pi * (1 + 3 * wt ** 2) / (1 + wt ** 2) ** 2
    return 2 * np.pi * phi


@pytest.fixture(scope='module')
def dryden_series():
    cfg = dist.DrydenConfig(shear_enabled=False, gust_amplitude_mps=[0.0, 0.0, 0.0])
    model = dist.DrydenTurbulence(cfg, DT)
    assert model.channel == 'wind'
    return series(model, DRYDEN_STEPS, DRYDEN_STATE, seed=12345)


def test_dryden_scales_match_the_standard():
    s = dist.dryden_scales(1000 * FT, 15.0)
    # At 1000 ft the low-altitude model becomes isotropic: L = 1000 ft, sigma_u = sigma_w.
    assert s.length_u_m == pytest.approx(1000 * FT) and s.length_w_m == pytest.approx(1000 * FT)
    assert s.sigma_u_mps == pytest.approx(s.sigma_w_mps) == pytest.approx(1.5 * KT)
    assert dist.dryden_scales(0.0, 15.0) == dist.dryden_scales(10 * FT, 15.0)
    ref = mil_scales(5.0, 30.0)
    s = dist.dryden_scales(5.0, 30.0)
    assert (s.length_u_m, s.sigma_u_mps) == pytest.approx(ref['u'])
    assert (s.length_w_m, s.sigma_w_mps) == pytest.approx(ref['w'])


@pytest.mark.parametrize('a_dt', [0.01, 0.02, 0.4, 3.0])
def test_dryden_vw_discretisation_is_van_loan(a_dt):
    """The closed form equals the Van Loan matrix-exponential discretisation of the
    continuous cascade (time in units of L/V), and preserves the stationary covariance."""
    a_cont = np.array([[-1.0, 0.0], [1.0, -1.0]])
    b = np.array([[1.0], [0.0]])
    p = np.array(dist.DRYDEN_VW_COVARIANCE)
    intensity = -(a_cont @ p + p @ a_cont.T)[0, 0]
    m = np.block([[-a_cont, intensity * b @ b.T], [np.zeros((2, 2)), a_cont.T]]) * a_dt
    e = scipy.linalg.expm(m)
    phi = e[2:, 2:].T
    q = phi @ e[:2, 2:]
    phi_closed, q_closed = dist.dryden_vw_discretisation(a_dt)
    np.testing.assert_allclose(phi_closed, phi, rtol=1e-12, atol=1e-14)
    # expm loses ~1e-16 absolute on entries of order a_dt^3.
    np.testing.assert_allclose(q_closed, q, rtol=1e-6)
    np.testing.assert_allclose(phi_closed @ p @ phi_closed.T + q_closed, p, atol=1e-14)
    c = np.array(dist.DRYDEN_VW_OUTPUT)
    assert c @ p @ c == pytest.approx(1.0)
    # Forward Euler instead would inflate the variance by 1/(1 - a dt/2) (docs/design.md §9).


@pytest.mark.parametrize('a_dt', [1e-9, 1e-6, 7e-4, 0.3, 0.6, 5.0])
def test_dryden_vw_noise_for_tiny_steps(a_dt):
    """Q = [[P1/2, P2/4], [P2/4, P3/4]] (regularised incomplete gamma of 2 a dt) stays
    accurate where the Van Loan exponential cancels."""
    x = 2 * a_dt
    p1, p2, p3 = (scipy.special.gammainc(n, x) for n in (1, 2, 3))
    _, q = dist.dryden_vw_discretisation(a_dt)
    np.testing.assert_allclose(q, [[p1 / 2, p2 / 4], [p2 / 4, p3 / 4]], rtol=1e-12)
    assert np.linalg.eigvalsh(q).min() > 0


def test_dryden_psd_function_normalised():
    for comp in 'uvw':
        length, sigma = mil_scales(5.0, 15.0)[comp]
        total, _ = scipy.integrate.quad(
            lambda f: dist.dryden_psd(np.array(f), length, sigma, DRYDEN_V, comp), 0, np.inf,
            limit=400)
        assert total == pytest.approx(sigma ** 2, rel=1e-6)
        f = np.geomspace(1e-3, 10, 7)
        np.testing.assert_allclose(dist.dryden_psd(f, length, sigma, DRYDEN_V, comp),
                                   dryden_psd_one_sided(comp, f, length, sigma), rtol=1e-12)


@pytest.mark.parametrize('axis,comp', [(0, 'u'), (1, 'v'), (2, 'w')])
def test_dryden_variance_and_acf(dryden_series, axis, comp):
    x = dryden_series[:, axis]
    n = len(x)
    length, sigma = mil_scales(5.0, 15.0)[comp]
    lag_max = int(60 * length / DRYDEN_V / DT)
    rho = dryden_acf(comp, np.arange(lag_max + 1) * DT, length)
    rho_sum_sq = 2 * np.sum(rho ** 2) - 1
    assert abs(np.mean(x ** 2) - sigma ** 2) < Z * variance_se(rho_sum_sq, sigma ** 2, n)
    t_corr = length / DRYDEN_V
    lags = sorted({max(1, round(f * t_corr / DT)) for f in (0.25, 0.5, 1.0, 2.0)} | {1})
    got = sample_acf(x, lags, demean=False)
    for lag, r in zip(lags, got):
        assert abs(r - rho[lag]) < Z * bartlett_se(rho, lag, n), (comp, lag, r, rho[lag])


def _welch_variance_factors(nperseg: int, segments: int, band_bins: int) -> float:
    """Relative variance of a Welch band mean: Hann 50 % overlap between segments, and
    the correlation of neighbouring bins through the window, both from the window itself."""
    w = scipy.signal.get_window('hann', nperseg)
    step = nperseg // 2
    overlap = 0.0
    for j in range(1, nperseg // step):
        c = (np.dot(w[:-j * step], w[j * step:]) / np.dot(w, w)) ** 2
        overlap += 2 * (1 - j / segments) * c
    w2 = w ** 2
    bins = 0.0
    for d in range(1, min(band_bins, 8)):
        c = (abs(np.sum(w2 * np.exp(-2j * np.pi * d * np.arange(nperseg) / nperseg)))
             / w2.sum()) ** 2
        bins += 2 * (1 - d / band_bins) * c
    return (1 + overlap) / segments * (1 + bins) / band_bins


def sampled_dryden_psd(comp: str, f_hz: np.ndarray, length_m: float, sigma: float):
    """One-sided PSD ((m/s)^2/Hz) of the Dryden process sampled at FS: the Fourier series of
    the sampled analytic ACF, sum_k rho(k dt) e^{-i w k}, in closed form (geometric series)."""
    b = DRYDEN_V * DT / length_m
    z = np.exp(-b) * np.exp(-2j * np.pi * np.asarray(f_hz) / FS)
    half = 1 / (1 - z) if comp == 'u' else 1 / (1 - z) - (b / 2) * z / (1 - z) ** 2
    return 2 * sigma ** 2 * (2 * half.real - 1) / FS


@pytest.mark.parametrize('comp', 'uvw')
def test_sampled_psd_is_the_folded_dryden_psd(comp):
    """Poisson summation: exact sampling folds the continuous Dryden PSD at Nyquist."""
    length, sigma = mil_scales(5.0, 15.0)[comp]
    f = np.array([0.003, 0.03, 0.3, 3.0, 14.9])
    k = np.arange(-200000, 200001)[:, None]
    folded = dryden_psd_one_sided(comp, np.abs(f[None, :] + k * FS), length, sigma).sum(axis=0)
    np.testing.assert_allclose(sampled_dryden_psd(comp, f, length, sigma), folded, rtol=1e-4)


@pytest.mark.parametrize('axis,comp', [(0, 'u'), (1, 'v'), (2, 'w')])
def test_dryden_welch_psd_in_bands(dryden_series, axis, comp):
    x = dryden_series[:, axis]
    length, sigma = mil_scales(5.0, 15.0)[comp]
    nperseg = 16384
    f, pxx = scipy.signal.welch(x, fs=FS, window='hann', nperseg=nperseg, detrend=False)
    segments = (len(x) - nperseg) // (nperseg // 2) + 1
    expected = sampled_dryden_psd(comp, f, length, sigma)
    # From 16 bins up, so the window's leakage is small against the spectrum's curvature.
    edges = np.geomspace(16 * FS / nperseg, 14.5, 9)
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (f >= lo) & (f < hi)
        ratio = pxx[sel].mean() / expected[sel].mean()
        se = math.sqrt(_welch_variance_factors(nperseg, segments, int(sel.sum())))
        assert abs(ratio - 1) < Z * se, (comp, lo, hi, ratio, se)


def test_dryden_airspeed_is_speed_plus_minimum():
    base = dist.DrydenConfig(shear_enabled=False, gust_amplitude_mps=[0.0, 0.0, 0.0])
    a = series(dist.DrydenTurbulence(base, DT), 300, DRYDEN_STATE, seed=3)
    other = dist.DrydenConfig(shear_enabled=False, gust_amplitude_mps=[0.0, 0.0, 0.0],
                              min_airspeed_mps=1e-9)
    # Same V = |v| + V_min, from a different velocity direction.
    speed = DRYDEN_V - 1e-9
    state = dist.DisturbanceInput(np.array([3.0, -1.0, 5.0]),
                                  np.array([0.0, speed * 0.6, -speed * 0.8]))
    b = series(dist.DrydenTurbulence(other, DT), 300, state, seed=3)
    np.testing.assert_allclose(a, b, atol=1e-9)


@pytest.mark.parametrize('z0_ft', [0.15, 2.0])
def test_wind_shear_follows_log_law(z0_ft):
    psi = 0.7
    mean = [0.3, -0.2, 0.1]
    cfg = dist.DrydenConfig(w20_kt=30.0, wind_direction_rad=psi, mean_wind_mps=mean,
                            shear_roughness_ft=z0_ft, turbulence_enabled=False,
                            gust_amplitude_mps=[0.0, 0.0, 0.0])
    model = dist.DrydenTurbulence(cfg, DT)
    for h_m in (0.2, 0.5, 1.0, 2.0, 20 * FT, 30.0, 200.0):
        model.reset(0)
        out = model.sample(0.0, dist.DisturbanceInput(np.array([1.0, 2.0, h_m]), np.zeros(3)))
        h_ft = max(h_m / FT, cfg.shear_min_altitude_ft)
        speed = 30.0 * KT * math.log(h_ft / z0_ft) / math.log(20.0 / z0_ft)
        expected = np.array(mean) + speed * np.array([math.cos(psi), math.sin(psi), 0.0])
        np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-12)
    model.reset(0)
    at_20ft = model.sample(0.0, dist.DisturbanceInput(np.array([0.0, 0.0, 20 * FT])))
    assert np.linalg.norm(at_20ft[:2] - mean[:2]) == pytest.approx(30.0 * KT)


def test_one_minus_cosine_gust():
    psi, vm, d_m, start = 0.4, [1.5, 0.5, 0.2], 3.0, 1.0
    cfg = dist.DrydenConfig(wind_direction_rad=psi, shear_enabled=False,
                            turbulence_enabled=False, gust_amplitude_mps=vm, gust_length_m=d_m,
                            gust_start_s=start, min_airspeed_mps=0.5)
    x = series(dist.DrydenTurbulence(cfg, DT), 400)
    rot = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0],
                    [0, 0, 1]])
    peak = rot @ np.array(vm)
    k_start = next(k for k in range(400) if k * DT >= start)
    for k in range(400):
        if k < k_start:
            ramp = 0.0
        else:
            # x integrates V = 0 + min_airspeed_mps from the gust's first step.
            travelled = 0.5 * DT * (k - k_start)
            ramp = 0.5 * (1 - math.cos(math.pi * travelled / d_m)) if travelled < d_m else 1.0
        np.testing.assert_allclose(x[k], ramp * peak, atol=1e-12)


# --- ARMA natural wind -------------------------------------------------------------------------

def arma_checks(model, x, rho, gamma0_unit, ar, ma):
    """Mean, variance, ACF against theory, and Eq. 25 recovered from the series."""
    n = len(x)
    cfg = model.config
    psi_sum = (1 + sum(ma)) / (1 - sum(ar))
    for a in range(3):
        mean, std = cfg.mean_mps[a], cfg.std_mps[a]
        sigma_eps = std / math.sqrt(gamma0_unit)
        assert model.innovation_std_mps[a] == pytest.approx(sigma_eps, rel=1e-10)
        assert model.constant_mps[a] == pytest.approx(mean * (1 - sum(ar)), abs=1e-12)
        # Long-run variance of the mean: sigma_eps^2 psi(1)^2.
        assert abs(x[:, a].mean() - mean) < Z * sigma_eps * abs(psi_sum) / math.sqrt(n)
        d = x[:, a] - mean
        se = variance_se(2 * np.sum(rho ** 2) - 1, std ** 2, n)
        assert abs(np.mean(d ** 2) - std ** 2) < Z * se
        lags = range(1, 8)
        got = sample_acf(d, lags, demean=False)
        for lag, r in zip(lags, got):
            assert abs(r - rho[lag]) < Z * bartlett_se(rho, lag, n)
        # Invert Eq. 25: eps_t = n_t - c - sum chi1 n_{t-i} - sum chi2 eps_{t-j} is white
        # with std sigma_eps (the MA part is invertible, so the unknown start dies out).
        c = model.constant_mps[a]
        resid = x[:, a] - c
        for i, chi1 in enumerate(ar, start=1):
            resid[i:] -= chi1 * x[:-i, a]
        # eps_t + sum chi2_j eps_{t-j} = resid_t, solved forward (an all-pole recursion).
        eps = scipy.signal.lfilter([1.0], np.r_[1.0, ma], resid)
        eps = eps[200:]
        m = len(eps)
        assert abs(np.mean(eps ** 2) - sigma_eps ** 2) < Z * variance_se(1.0, sigma_eps ** 2, m)
        for lag in (1, 2, 3):
            assert abs(sample_acf(eps, [lag], demean=False)[0]) < Z / math.sqrt(m)


def test_arma_11_against_closed_form():
    phi, theta = 0.8, 0.4
    cfg = dist.ArmaWindConfig(p=1, q=1, ar=[phi], ma=[theta], mean_mps=[1.0, -0.5, 0.0],
                              std_mps=[0.8, 0.4, 0.2])
    model = dist.ArmaWind(cfg, DT)
    assert model.channel == 'wind'
    x = series(model, 40000, seed=7)
    gamma0 = (1 + 2 * phi * theta + theta ** 2) / (1 - phi ** 2)
    rho1 = (1 + phi * theta) * (phi + theta) / (1 + 2 * phi * theta + theta ** 2)
    rho = np.concatenate([[1.0], rho1 * phi ** np.arange(400)])
    assert dist.arma_unit_variance(np.array([phi]), np.array([theta])) == pytest.approx(gamma0)
    arma_checks(model, x, rho, gamma0, [phi], [theta])


def test_arma_21_against_statsmodels():
    arima_process = pytest.importorskip('statsmodels.tsa.arima_process')
    ar, ma = [1.2, -0.5], [0.4]
    oracle = arima_process.ArmaProcess(ar=np.r_[1, -np.array(ar)], ma=np.r_[1, ma])
    cfg = dist.ArmaWindConfig(p=2, q=1, ar=ar, ma=ma, mean_mps=[2.0, 0.0, -0.3],
                              std_mps=[1.0, 0.5, 0.25])
    model = dist.ArmaWind(cfg, DT)
    x = series(model, 40000, seed=11)
    gamma0 = float(oracle.acovf(1)[0])
    arma_checks(model, x, oracle.acf(400), gamma0, ar, ma)


def test_default_arma_is_ar1_with_correlation_time():
    cfg = dist.ArmaWindConfig()
    model = dist.ArmaWind(cfg, DT)
    chi = math.exp(-DT / cfg.correlation_time_s)
    np.testing.assert_allclose(model.ar, [chi])
    assert model.ma.size == 0
    x = series(model, 40000, seed=5)
    rho = chi ** np.arange(int(40 * cfg.correlation_time_s / DT))
    arma_checks(model, x, rho, 1 / (1 - chi ** 2), [chi], [])
    lag = round(cfg.correlation_time_s / DT)
    assert rho[lag] == pytest.approx(math.exp(-1), rel=1e-9)


@pytest.mark.parametrize('ar', [[1.2], [1.0], [0.5, 0.6], [0.0, -1.1]])
def test_non_stationary_ar_rejected(ar):
    with pytest.raises(ConfigError) as info:
        dist.build_disturbance({'model': 'arma_wind', 'p': len(ar), 'ar': ar}, DT)
    message = str(info.value)
    assert '\n' not in message
    assert message.startswith('arma_wind.ar=') and 'stationary' in message


def test_white_noise_arma_00():
    cfg = dist.ArmaWindConfig(p=0, q=0, mean_mps=[0.5, 0.0, 0.0], std_mps=[0.2, 0.1, 0.0])
    x = series(dist.ArmaWind(cfg, DT), 20000)
    n = len(x)
    assert abs(np.mean((x[:, 0] - 0.5) ** 2) - 0.04) < Z * variance_se(1.0, 0.04, n)
    assert not x[:, 2].any()


# --- seeding, composition, factory -------------------------------------------------------------

def all_models():
    return dist.build_disturbance([{'model': m} for m in dist.MODEL_NAMES], DT)


def run_composed(composed, seed, steps=300):
    composed.reset(seed)
    return np.array([np.concatenate(composed.sample_each(k * DT, dist.HOVER_INPUT))
                     for k in range(steps)])


def test_same_seed_same_series_different_episodes_differ():
    composed = all_models()
    assert composed.names == list(dist.MODEL_NAMES)
    s0 = episode_seed(42, 0)
    assert s0 == episode_seed(42, 0)
    assert len({episode_seed(42, k) for k in range(100)}) == 100
    assert episode_seed(42, 0) != episode_seed(43, 0)
    a = run_composed(composed, s0)
    b = run_composed(all_models(), s0)
    np.testing.assert_array_equal(a, b)
    # reset clears all state: the same object repeats its series.
    np.testing.assert_array_equal(run_composed(composed, s0), a)
    c = run_composed(composed, episode_seed(42, 1))
    stochastic = [i for i, m in enumerate(composed.models)
                  if m.model_name not in ('sine', 'square')]
    for i in stochastic:
        cols = slice(3 * i, 3 * i + 3)
        assert not np.allclose(a[:, cols], c[:, cols]), composed.names[i]


def test_components_get_distinct_seeds_and_channels_sum():
    composed = dist.build_disturbance([{'model': 'gaussian'}, {'model': 'gaussian'},
                                       {'model': 'arma_wind'}, {'model': 'sine'}], DT)
    assert composed.names == ['gaussian', 'gaussian_2', 'arma_wind', 'sine']
    composed.reset(0)
    samples = composed.sample_each(0.5, dist.HOVER_INPUT)
    assert not np.allclose(samples[0], samples[1])
    force, wind = composed.totals(samples)
    np.testing.assert_allclose(force, samples[0] + samples[1] + samples[3])
    np.testing.assert_allclose(wind, samples[2])
    composed.reset(0)
    force2, wind2 = composed.step(0.5, dist.HOVER_INPUT)
    np.testing.assert_array_equal(force, force2)
    np.testing.assert_array_equal(wind, wind2)


def test_default_forces_are_visible_but_survivable():
    weight_n = 0.027 * 9.8
    composed = dist.build_disturbance([{'model': m} for m in ('sine', 'square', 'random_step')],
                                      DT)
    x = run_composed(composed, 0, steps=3000)
    for i in range(3):
        peak = np.abs(x[:, 3 * i:3 * i + 3]).max()
        assert 0.1 * weight_n <= peak <= 0.3 * weight_n, composed.names[i]
    sigma = max(dist.GaussianConfig().sigma_n)
    assert 0.1 * weight_n <= sigma <= 0.3 * weight_n
    assert dist.DrydenConfig().w20_kt == 15.0


BAD_SPECS = [
    ({'model': 'nope'}, 'model='),
    ({'amplitude_n': 1.0}, 'model='),
    ({'model': 'gaussian', 'sigma_n': [-1.0, 0.0, 0.0]}, 'gaussian.sigma_n='),
    ({'model': 'gaussian', 'sigma_n': [0.1, 0.1]}, 'gaussian.sigma_n='),
    ({'model': 'sine', 'period_s': 0.0}, 'sine.period_s='),
    ({'model': 'square', 'period_s': -1.0}, 'square.period_s='),
    ({'model': 'sine', 'amplitude_n': -0.1}, 'sine.amplitude_n='),
    ({'model': 'sine', 'amplitude_n': 'big'}, 'sine.amplitude_n='),
    ({'model': 'sine', 'axis': 'w'}, 'sine.axis='),
    ({'model': 'sine', 'frequency_hz': 1.0}, 'sine.frequency_hz'),
    ({'model': 'random_step', 'hold_range_s': [1.0, 0.5]}, 'random_step.hold_range_s='),
    ({'model': 'random_step', 'hold_range_s': [0.0, 1.0]}, 'random_step.hold_range_s='),
    ({'model': 'random_step', 'amplitude_range_n': [0.1]}, 'random_step.amplitude_range_n='),
    ({'model': 'arma_wind', 'p': 2, 'ar': [0.5]}, 'arma_wind.ar='),
    ({'model': 'arma_wind', 'q': 1}, 'arma_wind.ma='),
    ({'model': 'arma_wind', 'q': 0, 'ma': [0.3]}, 'arma_wind.ma='),
    ({'model': 'arma_wind', 'p': -1}, 'arma_wind.p='),
    ({'model': 'arma_wind', 'std_mps': [1.0, -1.0, 0.0]}, 'arma_wind.std_mps='),
    ({'model': 'arma_wind', 'correlation_time_s': 0.0}, 'arma_wind.correlation_time_s='),
    ({'model': 'dryden', 'w20_kt': -1.0}, 'dryden.w20_kt='),
    ({'model': 'dryden', 'shear_roughness_ft': 0.0}, 'dryden.shear_roughness_ft='),
    ({'model': 'dryden', 'min_airspeed_mps': 0.0}, 'dryden.min_airspeed_mps='),
    ({'model': 'dryden', 'gust_length_m': -2.0}, 'dryden.gust_length_m='),
]


@pytest.mark.parametrize('spec,name', BAD_SPECS)
def test_bad_input_is_one_line_config_error_naming_parameter(spec, name):
    with pytest.raises(ConfigError) as info:
        dist.build_disturbance([spec], DT)
    message = str(info.value)
    assert '\n' not in message and message.startswith(name), message
    if name == 'model=':
        assert all(m in message for m in dist.MODEL_NAMES)


def test_bad_dt_and_seed():
    with pytest.raises(ConfigError, match=r'^dt_s=0'):
        dist.build_disturbance([{'model': 'sine'}], 0.0)
    with pytest.raises(ConfigError, match=r'^seed=-1'):
        episode_seed(-1, 0)
    with pytest.raises(ConfigError, match=r'^episode_index='):
        episode_seed(0, -3)


# --- ROS parameter form ------------------------------------------------------------------------

def test_config_yaml_holds_the_defaults():
    params = load_ros_yaml(ROOT / 'config' / 'disturbance.yaml', params_form.NODE_NAME)
    assert params == params_form.default_ros_parameters()
    config, spec = params_form.parse_ros_parameters(params)
    assert config.models == params_form.DisturbanceConfig().models
    dist.build_disturbance(spec, DT)


def test_parse_ros_parameters_dotted_instances_and_unset():
    params = {'models': ['sine', 'sine_z', 'arma_wind'], 'seed': 3,
              'sine.amplitude_n': 0.02, 'sine_z.model': 'sine', 'sine_z.axis': 'z',
              'arma_wind.ar': None, 'arma_wind.correlation_time_s': 1.0}
    config, spec = params_form.parse_ros_parameters(params)
    assert config.seed == 3
    composed = dist.build_disturbance(spec, DT)
    assert composed.names == ['sine', 'sine_z', 'arma_wind']
    assert composed.models[0].config.amplitude_n == 0.02
    assert composed.models[1].config.axis == 'z'
    assert composed.models[2].ar[0] == pytest.approx(math.exp(-DT))
    with pytest.raises(ConfigError, match=r'^model=.*dryden'):
        params_form.parse_ros_parameters({'models': ['wind']})


# --- CLI ---------------------------------------------------------------------------------------

def test_cli_writes_csv_and_png(tmp_path, capsys):
    csv, png = tmp_path / 'out.csv', tmp_path / 'out.png'
    rc = cli_main(['--model', 'sine', '--model', 'dryden', '--duration', '2', '--dt', '0.05',
                   '--seed', '1', '--csv', str(csv), '--png', str(png)])
    assert rc == 0
    lines = csv.read_text().splitlines()
    header = lines[0].split(',')
    assert header[:2] == ['step', 't_s']
    assert 'sine.force_x_N' in header and 'dryden.wind_z_mps' in header
    assert len(header) == 2 + 6 and len(lines) == 1 + 40
    data = np.loadtxt(csv, delimiter=',', skiprows=1)
    np.testing.assert_allclose(data[:, 1], np.arange(40) * 0.05, atol=1e-6)
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['out.csv', 'out.png']
    assert capsys.readouterr().err == ''


def test_cli_bad_model_exits_2_without_files(tmp_path, capsys):
    csv, png = tmp_path / 'out.csv', tmp_path / 'out.png'
    rc = cli_main(['--model', 'tornado', '--csv', str(csv), '--png', str(png)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count('\n') == 1 and 'tornado' in err and 'Traceback' not in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize('argv', [['--duration', '-1'], ['--dt', 'x'], ['--seed', '-2'],
                                  ['--config', '/nonexistent/d.yaml'], ['--bogus']])
def test_cli_bad_arguments_exit_2_one_line(argv, tmp_path, capsys):
    try:
        rc = cli_main(argv + ['--csv', str(tmp_path / 'o.csv')])
    except SystemExit as exc:        # argparse's own errors exit directly
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count('\n') == 1 and 'Traceback' not in err
    assert list(tmp_path.iterdir()) == []


def test_cli_module_runs_and_core_is_ros_free(tmp_path):
    code = ('import sys, quad_rl.disturbances, quad_rl.disturbances.cli; '
            "sys.exit(1 if 'rclpy' in sys.modules else 0)")
    assert subprocess.run([sys.executable, '-c', code], cwd=ROOT).returncode == 0
    out = tmp_path / 'x.csv'
    proc = subprocess.run([sys.executable, '-m', 'quad_rl.disturbances.cli', '--model', 'bad',
                           '--csv', str(out)], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.count('\n') == 1 and not out.exists()
