"""The attention of the Multi-PID reward (paper Eqs. 19-23) on torch: the module that weighs
the evaluators' Q values, and learned mode's online learner (Algorithm 4)."""

from __future__ import annotations

import collections
import math
from typing import Any

import numpy as np
import torch
from torch import nn

from quad_rl.config import ConfigError, require, require_int


class AttentionReward(nn.Module):
    """Self-attention over the Q values (Eqs. 19-23) on ``torch.nn.MultiheadAttention``.

    Each Q_i is a token embedded by Linear(1, d); multi-head self-attention; the outputs are
    mean-pooled and projected by Linear(d, 1) to a scalar. With ``extra_features`` > 0 the
    queries and keys come instead from Linear(1 + extra, d) of Q_i and that many more features
    of evaluator i (the ``pid_terms`` tokens: its P, I and D terms), so where the attention
    looks can depend on more than one scalar; the values stay Linear(1, d) of Q_i alone. Either
    way, given the attention weights the map is affine in the Q values,
    reward = intercept + sum_j w_j Q_j, with w_j = sum_h c_h mean_i A^h_ij, c_h the slope of
    head h's value path; :meth:`token_weights` returns these exact w_j. With ``consensus_init``
    the projection is solved so c_h = 1/heads and the intercept is 0: the reward is then the
    convex combination sum_j w_j Q_j with w_j the column mean of the head-averaged attention
    matrix, and inherits the bounds of the Q values.

    ``focus`` beta > 0 replaces the seeded queries by one constant query per head, aimed so each
    head's logit of token j is -beta Q_j plus what the extra features add: the attention starts
    on the worst evaluators (with Q-only tokens every head is then exactly softmin with
    temperature 1/beta), and learned mode moves on from there.
    """

    def __init__(self, num_tokens: int, embed_dim: int = 16, heads: int = 4,
                 seed: int = 0, consensus_init: bool = True, extra_features: int = 0,
                 focus: float = 0.0) -> None:
        super().__init__()
        require_int('heads', heads, 1, 64)
        require_int('embed_dim', embed_dim, 1, 1024)
        require(embed_dim % heads == 0, 'heads', heads, f'a divisor of embed_dim={embed_dim}')
        self.num_tokens = num_tokens
        self.heads = heads
        self.extra_features = extra_features
        # fork_rng: the seed fixes these weights without touching the caller's global RNG.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.embed = nn.Linear(1, embed_dim, dtype=torch.float64)
            self.attention = nn.MultiheadAttention(embed_dim, heads, batch_first=True,
                                                   dtype=torch.float64)
            self.project = nn.Linear(embed_dim, 1, dtype=torch.float64)
            # Drawn last: the seeded weights of the Q-only module are the same with or without.
            self.key_embed = (nn.Linear(1 + extra_features, embed_dim, dtype=torch.float64)
                              if extra_features else None)
        if focus:
            self.aim_queries(focus)
        if consensus_init:
            self.calibrate_consensus()
        # eval(): MultiheadAttention's fused inference path (same numbers, fewer kernels).
        self.eval()
        self.refresh()
        self._q_in = torch.zeros(1, num_tokens, dtype=torch.float64)  # combine()'s input
        self._q_in_np = self._q_in.numpy()
        self._extra_in = torch.zeros(1, num_tokens, extra_features, dtype=torch.float64)
        self._extra_in_np = self._extra_in.numpy()

    def combine(self, q: np.ndarray, extra: np.ndarray | None = None
                ) -> tuple[float, np.ndarray, np.ndarray]:
        """(reward, per-evaluator weights w_j, head-averaged attention (tokens, tokens)) for
        one step's Q values (and, with extra features, ``extra`` of shape (tokens, extra)),
        without gradients; FloatingPointError for a non-finite reward."""
        np.copyto(self._q_in_np[0], q)
        if self.extra_features:
            np.copyto(self._extra_in_np[0], extra)
        with torch.inference_mode():
            raw, head_weights = self(self._q_in, self._extra_in if self.extra_features else None)
        reward = float(raw[0])
        if not math.isfinite(reward):
            # Only reachable after learned weights diverged; never hand NaN to the critic.
            raise FloatingPointError(f'attention reward is {reward} for q_values={q.tolist()}')
        # numpy for the tiny reductions: same numbers as token_weights(), less dispatch cost.
        per_head = head_weights[0].numpy()
        weights = self.slopes_np @ per_head.mean(axis=1)
        return reward, weights, per_head.mean(axis=0)

    def forward(self, q: torch.Tensor, extra: torch.Tensor | None = None,
                need_weights: bool = True) -> tuple[torch.Tensor, torch.Tensor | None]:
        """q: (batch, tokens), extra: (batch, tokens, extra_features) or None -> (unclipped
        reward (batch,), per-head attention (batch, heads, tokens, tokens) or None)."""
        values = self.embed(q.unsqueeze(-1))
        keys = (values if self.key_embed is None
                else self.key_embed(torch.cat([q.unsqueeze(-1), extra], dim=-1)))
        out, weights = self.attention(keys, keys, values, need_weights=need_weights,
                                      average_attn_weights=False)
        return self.project(out.mean(dim=1)).squeeze(-1), weights

    def head_slopes(self) -> torch.Tensor:
        """c_h: d(reward)/dQ_j of head h per unit attention weight, shape (heads,)."""
        with torch.no_grad():
            return self._head_directions() @ self.project.weight[0]

    def refresh(self) -> None:
        """Recompute cached slopes after the parameters changed (optimizer step, loading)."""
        self._slopes = self.head_slopes()
        self.slopes_np = self._slopes.numpy().copy()

    def token_weights(self, head_weights: torch.Tensor) -> torch.Tensor:
        """The weight of each Q in the reward, (batch, tokens), from forward()'s attention."""
        return torch.einsum('h,bhj->bj', self._slopes, head_weights.mean(dim=2))

    def intercept(self) -> float:
        """The constant term of the reward given the attention weights (0 after consensus
        init)."""
        with torch.no_grad():
            return float(self._head_offsets().sum() + self.project.weight[0]
                         @ self.attention.out_proj.bias + self.project.bias[0])

    def objective(self, q: torch.Tensor, target: torch.Tensor,
                  extra: torch.Tensor | None = None) -> torch.Tensor:
        """Learned-mode loss: mean squared error of the unclipped output against ``target``."""
        raw, _ = self(q, extra, need_weights=False)
        return torch.mean((raw - target) ** 2)

    def calibrate_consensus(self) -> None:
        """Solve the output projection (minimum change to its seeded value) so every head's
        slope is 1/heads and the intercept is 0."""
        with torch.no_grad():
            directions = self._head_directions()               # (heads, d)
            p0 = self.project.weight[0].clone()
            wanted = torch.full((self.heads,), 1.0 / self.heads, dtype=p0.dtype)
            gram = directions @ directions.T
            # solve, not lstsq: MKL's lstsq differs in the last bits with memory alignment,
            # which would break seed determinism; the Gram matrix is generically SPD.
            try:
                correction = torch.linalg.solve(gram, wanted - directions @ p0)
            except torch.linalg.LinAlgError:
                correction = torch.linalg.lstsq(gram, wanted - directions @ p0).solution
            self.project.weight[0] = p0 + directions.T @ correction
            self.project.bias.zero_()
            self.project.bias[0] = -self.intercept()

    def aim_queries(self, focus: float) -> None:
        """Zero the query weights and set each head's query bias so its logit of token j is
        -focus * Q_j plus terms of the extra features and constants (the same for every j)."""
        d = self.embed.out_features
        hd = d // self.heads
        token_embed = self.key_embed if self.key_embed is not None else self.embed
        with torch.no_grad():
            w_q, b_q = self.attention.in_proj_weight[:d], self.attention.in_proj_bias[:d]
            key_slope = self.attention.in_proj_weight[d:2 * d] @ token_embed.weight[:, 0]
            w_q.zero_()
            for h in range(self.heads):
                k = key_slope[h * hd:(h + 1) * hd]
                # MultiheadAttention divides the logits by sqrt(head_dim).
                b_q[h * hd:(h + 1) * hd] = -focus * math.sqrt(hd) * k / (k @ k)

    def _head_directions(self) -> torch.Tensor:
        d = self.embed.out_features
        w_v = self.attention.in_proj_weight[2 * d:]
        w_o = self.attention.out_proj.weight
        value_slope = w_v @ self.embed.weight[:, 0]
        hd = d // self.heads
        return torch.stack([w_o[:, h * hd:(h + 1) * hd] @ value_slope[h * hd:(h + 1) * hd]
                            for h in range(self.heads)])

    def _head_offsets(self) -> torch.Tensor:
        d = self.embed.out_features
        w_v = self.attention.in_proj_weight[2 * d:]
        b_v = self.attention.in_proj_bias[2 * d:]
        w_o = self.attention.out_proj.weight
        value_offset = w_v @ self.embed.bias + b_v
        hd = d // self.heads
        p = self.project.weight[0]
        return torch.stack([p @ (w_o[:, h * hd:(h + 1) * hd] @ value_offset[h * hd:(h + 1) * hd])
                            for h in range(self.heads)])


class AttentionLearner:
    """Learned mode's online objective (``quad_rl.reward.LEARNED_OBJECTIVE`` says it in words).

    Targets come from the environment reward only, never from the policy's TD loss (which
    would let the reward chase the critic and collapse). The target of step t is known H steps
    later, so samples enter the buffer with that delay; ``end_episode()`` flushes the rest.
    """

    def __init__(self, module: AttentionReward, cfg) -> None:
        self.module = module
        self._cfg = cfg
        self._discount = cfg.learned_discount
        self._horizon = 1 if cfg.learned_discount == 0.0 else cfg.learned_horizon_steps
        self._discounts = self._discount ** np.arange(self._horizon, dtype=np.float64)
        self.optimizer = torch.optim.Adam(module.parameters(), lr=cfg.learning_rate)
        self._generator = torch.Generator().manual_seed(cfg.seed)
        n = module.num_tokens
        self._buffer_q = torch.zeros(cfg.learned_buffer_size, n, dtype=torch.float64)
        self._buffer_extra = torch.zeros(cfg.learned_buffer_size, n, module.extra_features,
                                         dtype=torch.float64)
        self._buffer_target = torch.zeros(cfg.learned_buffer_size, dtype=torch.float64)
        self._stored = 0
        self._next = 0
        self._since_update = 0
        self._pending_q: list[np.ndarray] = []
        self._pending_extra: list[np.ndarray | None] = []
        self._pending_d: list[float] = []
        self.updates = 0
        self.samples = 0
        self.losses: collections.deque[float] = collections.deque(maxlen=10_000)

    def observe(self, q_values: np.ndarray, env_reward: float,
                extra: np.ndarray | None = None) -> None:
        self._pending_q.append(q_values.copy())
        self._pending_extra.append(None if extra is None else extra.copy())
        self._pending_d.append(env_reward)
        if len(self._pending_d) == self._horizon:
            self._emit(float(np.dot(self._discounts, self._pending_d))
                       / float(self._discounts.sum()))

    def end_episode(self) -> None:
        while self._pending_d:
            m = len(self._pending_d)
            self._emit(float(np.dot(self._discounts[:m], self._pending_d))
                       / float(self._discounts[:m].sum()))

    def buffer(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The stored (Q values, targets) samples."""
        return self._buffer_q[:self._stored].clone(), self._buffer_target[:self._stored].clone()

    def _emit(self, target: float) -> None:
        q = self._pending_q.pop(0)
        extra = self._pending_extra.pop(0)
        self._pending_d.pop(0)
        self._buffer_q[self._next] = torch.from_numpy(q)
        if extra is not None:
            self._buffer_extra[self._next] = torch.from_numpy(extra)
        self._buffer_target[self._next] = target
        self._next = (self._next + 1) % self._buffer_q.shape[0]
        self._stored = min(self._stored + 1, self._buffer_q.shape[0])
        self.samples += 1
        self._since_update += 1
        if (self._since_update >= self._cfg.learned_update_every
                and self._stored >= self._cfg.learned_batch_size):
            self._since_update = 0
            self._update()

    def _update(self) -> None:
        index = torch.randint(self._stored, (self._cfg.learned_batch_size,),
                              generator=self._generator)
        self.optimizer.zero_grad(set_to_none=True)
        self.module.train()
        extra = self._buffer_extra[index] if self.module.extra_features else None
        loss = self.module.objective(self._buffer_q[index], self._buffer_target[index], extra)
        loss.backward()
        nn.utils.clip_grad_norm_(self.module.parameters(), self._cfg.learned_grad_clip)
        self.optimizer.step()
        # eval(): MultiheadAttention's fused inference path (same numbers, fewer kernels).
        self.module.eval()
        self.module.refresh()
        self.updates += 1
        self.losses.append(loss.item())

    def state_dict(self) -> dict[str, Any]:
        """Optimizer, sample buffer and pending targets: loading resumes bit-for-bit."""
        return {'optimizer': self.optimizer.state_dict(), 'updates': self.updates,
                'samples': self.samples, 'generator': self._generator.get_state(),
                'buffer_q': self._buffer_q.clone(), 'buffer_extra': self._buffer_extra.clone(),
                'buffer_target': self._buffer_target.clone(),
                'stored': self._stored, 'next': self._next, 'since_update': self._since_update,
                'pending_q': [q.copy() for q in self._pending_q],
                'pending_extra': [None if e is None else e.copy() for e in self._pending_extra],
                'pending_d': list(self._pending_d), 'losses': list(self.losses)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state['buffer_q'].shape != self._buffer_q.shape:
            raise ConfigError(f'learned_buffer_size={self._buffer_q.shape[0]} is invalid: '
                              f'expected {state["buffer_q"].shape[0]} as in the saved state')
        self.optimizer.load_state_dict(state['optimizer'])
        self.updates = int(state['updates'])
        self.samples = int(state['samples'])
        self._generator.set_state(state['generator'])
        self._buffer_q.copy_(state['buffer_q'])
        self._buffer_extra.copy_(state['buffer_extra'])
        self._buffer_target.copy_(state['buffer_target'])
        self._stored, self._next = int(state['stored']), int(state['next'])
        self._since_update = int(state['since_update'])
        self._pending_q = [np.array(q, dtype=np.float64) for q in state['pending_q']]
        self._pending_extra = [None if e is None else np.array(e, dtype=np.float64)
                               for e in state['pending_extra']]
        self._pending_d = [float(d) for d in state['pending_d']]
        self.losses = collections.deque(state['losses'], maxlen=10_000)
