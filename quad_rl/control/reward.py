"""Multi-PID self-attention reward (paper Eqs. 17-23, Algorithm 4) and its ablations, ROS-free;
every reward, Q value and env_reward it emits lies in [q_min, Q_MAX] = [q_min, 2]. The
attention itself (torch) is in quad_rl.control.attention, imported only by the modes that use
it."""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Any, Sequence

import numpy as np

from quad_rl.config import (ConfigError, field, require, require_finite, require_int,
                            require_non_negative, require_positive, require_vector)

NUM_EVALUATORS = 5
Q_MAX = 2.0
MODES = ('env', 'single_pid', 'mean_pid', 'frozen', 'learned', 'softmin')
ATTENTION_MODES = ('frozen', 'learned')
# What each evaluator's token carries into the attention's queries and keys (the values are
# always its Q): q = Q_i alone (the paper's literal reading); pid_terms = Q_i and its P, I and
# D terms Kp_i e_t, Ki_i clip(sum e_s dt), Kd_i ||P_t - P_{t-1}||, which differ between the
# evaluators even where their Q values are close.
ATTENTION_TOKENS = ('q', 'pid_terms')
MAX_GAIN = 1e3
# Large enough never to matter inside the flight envelope, small enough that gain * cap squared
# stays finite in float64, so adversarial positions saturate at q_min instead of giving NaN.
_ERROR_CAP_M = 1e100
LEARNED_OBJECTIVE = (
    'minimise MSE between the unclipped attention output and the normalised discounted '
    'return-to-go of the clipped environment reward D, '
    'G_t = (1-g)/(1-g^H) * sum_{k<H} g^k D_{t+k} (truncated and renormalised at episode end)')


@dataclasses.dataclass
class RewardConfig:
    """Parameters of the reward node and of :class:`MultiPidReward`."""

    mode: str = field('frozen', 'how the training reward is made: env (D_t only), single_pid, '
                      'mean_pid, frozen (seeded attention, never updated: Algorithm 4), '
                      'learned (attention trained online on the return-to-go of D_t), softmin')
    target_position_m: list = field([0.0, 0.0, 1.0], 'target position P* in the world frame, m')
    dt_s: float = field(1.0 / 30.0, 'control period between reward steps, s')
    kp: list = field([1.0, 2.0, 1.0, 1.0, 0.5],
                     'proportional gains of the five evaluators, 1/m (see config/reward.yaml)')
    ki: list = field([0.1, 0.1, 0.4, 0.1, 0.05],
                     'integral gains of the five evaluators, 1/(m*s)')
    kd: list = field([6.0, 6.0, 6.0, 18.0, 3.0],
                     'motion gains of the five evaluators on the per-step displacement '
                     '||P_t - P_{t-1}||, 1/m (so their meaning scales with dt_s)')
    k_exponent: float = field(1.0, 'exponent k in D_t = 2 - e_t^k, dimensionless '
                              '(1 as printed in the paper, 4 as gym-pybullet-drones)')
    integral_clip: float = field(2.0, 'anti-windup: the error integral sum(e_s*dt) is clipped '
                                 'to [0, integral_clip], m*s')
    q_min: float = field(-10.0, 'lower clip of every Q value, of D_t and of the reward '
                         '(upper bound is 2), dimensionless')
    heads: int = field(4, low=1, high=64,
                       doc='attention heads (frozen/learned modes)')
    embed_dim: int = field(16, 'token embedding size d, a multiple of heads')
    attention_tokens: str = field('q', "what each evaluator's token carries into the "
                                  "attention's queries and keys (frozen/learned modes): q "
                                  '(its Q value, as the paper writes it) or pid_terms (its Q '
                                  'and its P, I and D terms); the values are its Q either way')
    attention_focus: float = field(0.0, 'beta >= 0: the seeded queries are replaced so every '
                                   'head starts on the worst evaluators, logits -beta*Q_j (with '
                                   'q tokens exactly softmin at temperature 1/beta); 0 keeps the '
                                   'seeded init')
    seed: int = field(0, 'seed of the attention weights and of the learned-mode minibatches')
    consensus_init: bool = field(True, 'after seeded init, set the output projection in closed '
                                 'form so the reward is exactly the attention-weighted mean of '
                                 'the Q values (false: PyTorch default init only)')
    softmin_temperature: float = field(0.5, 'softmin temperature tau in softmax(-Q/tau), '
                                       'dimensionless (smaller: more weight on the worst)')
    single_pid_index: int = field(0, low=0, high=4,
                                  doc='evaluator used by single_pid mode, 0..4')
    learning_rate: float = field(1e-3, 'Adam learning rate of learned mode')
    learned_discount: float = field(0.9, 'discount g of the return-to-go target of learned '
                                    'mode, per step; 0 regresses onto D_t itself')
    learned_horizon_steps: int = field(30, 'horizon H of the return-to-go target, steps')
    learned_buffer_size: int = field(2048, 'samples kept for learned-mode minibatches')
    learned_batch_size: int = field(64, 'minibatch size of one learned-mode Adam step')
    learned_update_every: int = field(32, 'new samples between learned-mode Adam steps')
    learned_grad_clip: float = field(1.0, 'gradient-norm clip of one learned-mode step')

    def validate(self) -> None:
        """Raise a one-line ConfigError naming the first bad field."""
        require(isinstance(self.mode, str) and self.mode in MODES, 'mode', self.mode,
                f'one of {", ".join(MODES)}')
        require_vector('target_position_m', self.target_position_m, 3)
        require_positive('dt_s', self.dt_s)
        for name in ('kp', 'ki', 'kd'):
            gains = getattr(self, name)
            require_vector(name, gains, NUM_EVALUATORS)
            require(all(0.0 <= g <= MAX_GAIN for g in gains), name, gains,
                    f'gains in [0, {MAX_GAIN:g}]')
        require_positive('k_exponent', self.k_exponent)
        require(self.k_exponent <= 10.0, 'k_exponent', self.k_exponent, 'a value in (0, 10]')
        require_non_negative('integral_clip', self.integral_clip)
        require_finite('q_min', self.q_min)
        require(-1e6 <= self.q_min < Q_MAX, 'q_min', self.q_min, f'a value in [-1e6, {Q_MAX:g})')
        require_int('heads', self.heads, 1, 64)
        require_int('embed_dim', self.embed_dim, 1, 1024)
        require(self.embed_dim % self.heads == 0, 'heads', self.heads,
                f'a divisor of embed_dim={self.embed_dim}')
        require(self.attention_tokens in ATTENTION_TOKENS, 'attention_tokens',
                self.attention_tokens, f'one of {", ".join(ATTENTION_TOKENS)}')
        require_finite('attention_focus', self.attention_focus)
        require(0.0 <= self.attention_focus <= 1e3, 'attention_focus', self.attention_focus,
                'a value in [0, 1000]')
        require_int('seed', self.seed, 0, 2**63 - 1)
        require(isinstance(self.consensus_init, bool), 'consensus_init', self.consensus_init,
                'true or false')
        require_positive('softmin_temperature', self.softmin_temperature)
        require(self.softmin_temperature >= 1e-6, 'softmin_temperature',
                self.softmin_temperature, 'a value >= 1e-6')
        require_int('single_pid_index', self.single_pid_index, 0, NUM_EVALUATORS - 1)
        require_positive('learning_rate', self.learning_rate)
        require_finite('learned_discount', self.learned_discount)
        require(0.0 <= self.learned_discount < 1.0, 'learned_discount', self.learned_discount,
                'a value in [0, 1)')
        require_int('learned_horizon_steps', self.learned_horizon_steps, 1, 10_000)
        require_int('learned_batch_size', self.learned_batch_size, 1, 100_000)
        require_int('learned_buffer_size', self.learned_buffer_size,
                    max(1, self.learned_batch_size), 10_000_000)
        require_int('learned_update_every', self.learned_update_every, 1, 10_000_000)
        require_positive('learned_grad_clip', self.learned_grad_clip)


def _position(name: str, value: Any) -> tuple[float, float, float]:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f'{name}={value!r} is invalid: expected 3 finite numbers (m)') from None
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        shown = array.tolist() if array.size <= 16 else f'array of shape {array.shape}'
        raise ValueError(f'{name}={shown!r} is invalid: expected 3 finite numbers (m)')
    return float(array[0]), float(array[1]), float(array[2])


@dataclasses.dataclass
class PidEvaluation:
    """One step of :class:`PidEvaluator`."""

    q_values: np.ndarray  # Q_t^i clipped to [q_min, 2], one per evaluator
    env_reward: float     # D_t = 2 - e_t^k clipped to [q_min, 2]
    error_m: float        # e_t = ||P_t - P*||
    integral_m_s: float   # clipped sum of e_s * dt
    motion_m: float       # ||P_t - P_{t-1}||
    terms: np.ndarray     # (evaluators, 3): Kp e_t, Ki integral, Kd motion of each evaluator


class PidEvaluator:
    """PID evaluators of a position trajectory (Eq. 17), one per gain triple, sharing the error:

    Q_t = D_t - (Kp e_t + Ki clip(sum_{s<=t} e_s dt, 0, integral_clip) + Kd ||P_t - P_{t-1}||)^2,
    D_t = 2 - e_t^k, e_t = ||P_t - P*||, each clipped to [q_min, 2].

    The paper's error is a norm, so its integral only grows during an episode; the clip
    (anti-windup) caps the integral's share of the penalty at Ki * integral_clip.
    """

    def __init__(self, target_position_m: Sequence[float], kp: Any, ki: Any, kd: Any,
                 dt_s: float, k_exponent: float = 1.0, integral_clip: float = 2.0,
                 q_min: float = -10.0) -> None:
        require_vector('target_position_m', list(target_position_m), 3)
        require_positive('dt_s', dt_s)
        require_positive('k_exponent', k_exponent)
        require(k_exponent <= 10.0, 'k_exponent', k_exponent, 'a value in (0, 10]')
        require_non_negative('integral_clip', integral_clip)
        require_finite('q_min', q_min)
        require(-1e6 <= q_min < Q_MAX, 'q_min', q_min, f'a value in [-1e6, {Q_MAX:g})')
        gains = np.broadcast_arrays(*(np.atleast_1d(np.asarray(g, dtype=np.float64))
                                      for g in (kp, ki, kd)))
        for name, g in zip(('kp', 'ki', 'kd'), gains):
            require(g.ndim == 1 and bool(np.all((g >= 0) & (g <= MAX_GAIN))), name, g.tolist(),
                    f'gains in [0, {MAX_GAIN:g}]')
        self._kp, self._ki, self._kd = (np.array(g) for g in gains)
        self._target = tuple(float(v) for v in target_position_m)
        self._dt_s = float(dt_s)
        self._k = float(k_exponent)
        self._integral_clip = float(integral_clip)
        self._q_min = float(q_min)
        # Beyond this error D_t <= q_min anyway, so capping it keeps the clipped D exact and
        # avoids OverflowError in e**k for huge positions.
        self._error_cap_d_m = (Q_MAX - self._q_min) ** (1.0 / self._k)
        self._previous: tuple[float, float, float] | None = None
        self._integral_m_s = 0.0

    @property
    def num_evaluators(self) -> int:
        return int(self._kp.shape[0])

    def reset(self) -> None:
        """Start an episode: zero integral, and the next step's motion term is 0."""
        self._previous = None
        self._integral_m_s = 0.0

    def step(self, position_m: Any) -> PidEvaluation:
        x, y, z = _position('position_m', position_m)
        tx, ty, tz = self._target
        error_m = math.hypot(x - tx, y - ty, z - tz)
        px, py, pz = self._previous if self._previous is not None else (x, y, z)
        motion_m = math.hypot(x - px, y - py, z - pz)
        self._previous = (x, y, z)
        self._integral_m_s = min(self._integral_m_s + error_m * self._dt_s, self._integral_clip)
        d = Q_MAX - min(error_m, self._error_cap_d_m) ** self._k
        d = min(max(d, self._q_min), Q_MAX)
        u = (self._kp * min(error_m, _ERROR_CAP_M) + self._ki * self._integral_m_s
             + self._kd * min(motion_m, _ERROR_CAP_M))
        q = np.clip(d - u * u, self._q_min, Q_MAX)
        terms = np.stack([self._kp * min(error_m, _ERROR_CAP_M),
                          self._ki * self._integral_m_s,
                          self._kd * min(motion_m, _ERROR_CAP_M)], axis=1)
        return PidEvaluation(q, d, error_m, self._integral_m_s, motion_m, terms)


# The evaluators disagree at a step when their Q values span more than this.
DISAGREE_Q = 0.1


def weight_focus(weights: np.ndarray, q_values: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where a reward's weights go, per step (the evaluators on the last axis): the weight on
    the evaluator doing worst (lowest Q; 1/5 is the mean's), whether the Q values span more
    than DISAGREE_Q, and the entropy of |w| / sum |w| in nats (ln 5 when all are equal, 0 for
    one evaluator)."""
    w, q = np.asarray(weights, dtype=float), np.asarray(q_values, dtype=float)
    worst = np.take_along_axis(w, q.argmin(axis=-1)[..., None], axis=-1)[..., 0]
    disagree = np.ptp(q, axis=-1) > DISAGREE_Q
    p = np.abs(w) / np.maximum(np.abs(w).sum(axis=-1, keepdims=True), 1e-300)
    entropy = -np.sum(np.where(p > 0, p * np.log(np.where(p > 0, p, 1.0)), 0.0), axis=-1)
    return worst, disagree, entropy


@dataclasses.dataclass
class RewardOutput:
    """One reward step."""

    reward: float              # the training reward, in [q_min, 2]
    env_reward: float          # D_t clipped to [q_min, 2]
    q_values: np.ndarray       # the evaluators' Q_t, clipped to [q_min, 2], shape (5,)
    # Weight of each Q in the reward, shape (5,): zeros in env mode; in attention modes the
    # reward is intercept + weights @ q_values (intercept 0 and weights convex until learned).
    weights: np.ndarray
    mode: str
    attention_weights: np.ndarray | None = None  # head-averaged (5, 5), attention modes only


class MultiPidReward:
    """The training reward of one quadrotor: PID evaluators combined as ``cfg.mode`` says."""

    def __init__(self, cfg: RewardConfig | None = None) -> None:
        # A private copy: describe() must report what made the rewards, even if the caller's
        # config object is edited later.
        self.cfg = copy.deepcopy(cfg) if cfg is not None else RewardConfig()
        self.cfg.validate()
        c = self.cfg
        self.evaluator = PidEvaluator(c.target_position_m, c.kp, c.ki, c.kd, c.dt_s,
                                      c.k_exponent, c.integral_clip, c.q_min)
        self.attention = None
        self.learner = None
        if c.mode in ATTENTION_MODES:
            # torch is imported here, not at the top: the modes without attention (and every
            # process that only needs the reward's schema or config) start without it.
            from quad_rl.control.attention import AttentionLearner, AttentionReward
            self.attention = AttentionReward(
                NUM_EVALUATORS, c.embed_dim, c.heads, c.seed, c.consensus_init,
                extra_features=3 if c.attention_tokens == 'pid_terms' else 0,
                focus=c.attention_focus)
            if c.mode == 'learned':
                self.learner = AttentionLearner(self.attention, c)
            else:
                self.attention.requires_grad_(False)
        self._fixed_weights = np.zeros(NUM_EVALUATORS)
        if c.mode == 'mean_pid':
            self._fixed_weights[:] = 1.0 / NUM_EVALUATORS
        elif c.mode == 'single_pid':
            self._fixed_weights[c.single_pid_index] = 1.0

    @property
    def mode(self) -> str:
        return self.cfg.mode

    @property
    def bounds(self) -> tuple[float, float]:
        """(min, max) of every reward, Q value and env_reward."""
        return self.cfg.q_min, Q_MAX

    def reset(self) -> None:
        """Start an episode (flushes learned mode's pending return-to-go targets)."""
        self.evaluator.reset()
        if self.learner is not None:
            self.learner.end_episode()

    def step(self, position_m: Any) -> RewardOutput:
        """Reward for the vehicle at ``position_m`` (3,), m, world frame; ValueError if it is
        not 3 finite numbers."""
        ev = self.evaluator.step(position_m)
        q = ev.q_values
        mode = self.cfg.mode
        attention_weights = None
        if mode == 'env':
            reward, weights = ev.env_reward, self._fixed_weights.copy()
        elif mode == 'mean_pid':
            reward, weights = float(np.mean(q)), self._fixed_weights.copy()
        elif mode == 'single_pid':
            reward, weights = float(q[self.cfg.single_pid_index]), self._fixed_weights.copy()
        elif mode == 'softmin':
            logits = -q / self.cfg.softmin_temperature
            weights = np.exp(logits - logits.max())
            weights /= weights.sum()
            reward = float(weights @ q)
        else:
            extra = ev.terms if self.attention.extra_features else None
            reward, weights, attention_weights = self.attention.combine(q, extra)
            if self.learner is not None:
                self.learner.observe(q, ev.env_reward, extra)
        reward = min(max(reward, self.cfg.q_min), Q_MAX)
        return RewardOutput(reward, ev.env_reward, q.copy(), weights, mode, attention_weights)

    def describe(self) -> dict[str, Any]:
        """How the rewards are made (JSON-serialisable), for bag metadata."""
        info: dict[str, Any] = {
            'mode': self.cfg.mode,
            'reward_bounds': [self.cfg.q_min, Q_MAX],
            'parameters': dataclasses.asdict(self.cfg),
        }
        if self.learner is not None:
            info['learned_objective'] = LEARNED_OBJECTIVE
            info['learned_updates'] = self.learner.updates
            info['learned_samples'] = self.learner.samples
        return info

    def state_dict(self) -> dict[str, Any]:
        """Attention weights (and learned mode's optimizer state), to save with a policy."""
        state: dict[str, Any] = {'format': 1, 'mode': self.cfg.mode,
                                 'parameters': dataclasses.asdict(self.cfg)}
        if self.attention is not None:
            state['attention'] = self.attention.state_dict()
        if self.learner is not None:
            state['learner'] = self.learner.state_dict()
        # A snapshot: torch's state dicts alias the live tensors, and Optimizer.load_state_dict
        # keeps them, so two rewards loaded from one state would otherwise share Adam moments.
        return copy.deepcopy(state)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        tokens = state.get('parameters', {}).get('attention_tokens', 'q')
        if (state.get('format') != 1 or state.get('mode') != self.cfg.mode
                or tokens != self.cfg.attention_tokens):
            raise ConfigError(f'reward state mode={state.get("mode")!r} '
                              f'format={state.get("format")!r} attention_tokens={tokens!r} is '
                              f'invalid: expected mode={self.cfg.mode!r} format=1 '
                              f'attention_tokens={self.cfg.attention_tokens!r}')
        if self.attention is not None:
            self.attention.load_state_dict(state['attention'])
            self.attention.refresh()
        if self.learner is not None:
            self.learner.load_state_dict(state['learner'])
