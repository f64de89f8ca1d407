"""The attention of the Multi-PID reward (paper Eqs. 19-23) on torch: the module that weighs
the evaluators' Q values, and learned mode's online learner (Algorithm 4)."""

from __future__ import annotations

import collections
import math
from typing import Any, Mapping

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from quad_rl.config import ConfigError, require, require_int


# The explicit projections' parameters as torch.nn.MultiheadAttention held them (in states
# saved before they were explicit): the query, key and value projections stacked in one tensor.
_LEGACY_STACKED = {
    'attention.in_proj_weight': ('q_proj.weight', 'k_proj.weight', 'v_proj.weight'),
    'attention.in_proj_bias': ('q_proj.bias', 'k_proj.bias', 'v_proj.bias'),
    'attention.out_proj.weight': ('out_proj.weight',),
    'attention.out_proj.bias': ('out_proj.bias',)}
_LEGACY_NAME = {name: legacy for legacy, names in _LEGACY_STACKED.items() for name in names}


def _seeded_projections(d: int) -> tuple[nn.Linear, nn.Linear, nn.Linear, nn.Linear]:
    """The query, key, value and output projections Linear(d, d), drawn from the current RNG
    as ``torch.nn.MultiheadAttention(d, heads)`` draws its own, so that every seed keeps the
    weights it gave before these layers were explicit: the output projection with
    ``nn.Linear``'s default init first, then one Xavier-uniform draw of the three input
    projections stacked (3d, d); all four biases zero."""
    out_proj = nn.Linear(d, d, dtype=torch.float64)
    stacked = nn.init.xavier_uniform_(torch.empty(3 * d, d, dtype=torch.float64))
    projections = []
    for weight in stacked.chunk(3):
        # skip_init: no draws of its own, which would move every later seeded weight.
        layer = nn.utils.skip_init(nn.Linear, d, d, dtype=torch.float64)
        with torch.no_grad():
            layer.weight.copy_(weight)
            layer.bias.zero_()
        projections.append(layer)
    with torch.no_grad():
        out_proj.bias.zero_()
    return projections[0], projections[1], projections[2], out_proj


class AttentionReward(nn.Module):
    """Self-attention over the Q values (Eqs. 19-23) with explicit projections.

    Each Q_i is a token embedded by Linear(1, d). Per head h (head_dim = d / heads), the
    queries, keys and values are the slices h of ``q_proj``, ``k_proj`` and ``v_proj`` (each
    Linear(d, d)) of the tokens, the attention is A^h = softmax(Q_h K_h^T / sqrt(head_dim)),
    and the heads' outputs A^h V_h, side by side, go through ``out_proj`` (Linear(d, d)); the
    outputs are mean-pooled and projected by Linear(d, 1) to a scalar. With
    ``extra_features`` > 0 the queries and keys come instead from Linear(1 + extra, d) of Q_i
    and that many more features of evaluator i (the ``pid_terms`` tokens: its P, I and D
    terms), so where the attention looks can depend on more than one scalar; the values stay
    Linear(1, d) of Q_i alone. Either way, given the attention weights the map is affine in the
    Q values, reward = intercept + sum_j w_j Q_j, with w_j = sum_h c_h mean_i A^h_ij, c_h the
    slope of head h's value path; :meth:`token_weights` returns these exact w_j. With
    ``consensus_init`` the projection is solved so c_h = 1/heads and the intercept is 0: the
    reward is then the convex combination sum_j w_j Q_j with w_j the column mean of the
    head-averaged attention matrix, and inherits the bounds of the Q values.

    ``focus`` beta > 0 replaces the seeded queries by one constant query per head, aimed so each
    head's logit of token j is -beta Q_j plus what the extra features add: the attention starts
    on the worst evaluators (with Q-only tokens every head is then exactly softmin with
    temperature 1/beta), and learned mode moves on from there.

    Args:
        num_tokens: Evaluators, one token each.
        embed_dim: Token size d, a multiple of ``heads``.
        heads: Attention heads.
        seed: Seed of every initial weight (the caller's global RNG is left as it was).
        consensus_init: Solve the output projection so the reward is the attention-weighted
            mean of the Q values.
        extra_features: Features per token beside its Q value that the queries and keys see
            (0: Q alone).
        focus: beta >= 0 of the aimed queries; 0 keeps the seeded ones.

    Raises:
        ConfigError: ``heads`` or ``embed_dim`` out of range, or ``heads`` not dividing it.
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
        self.head_dim = embed_dim // heads
        self.extra_features = extra_features
        # fork_rng: the seed fixes these weights without touching the caller's global RNG.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.embed = nn.Linear(1, embed_dim, dtype=torch.float64)
            self.q_proj, self.k_proj, self.v_proj, self.out_proj = _seeded_projections(
                embed_dim)
            self.project = nn.Linear(embed_dim, 1, dtype=torch.float64)
            # Drawn last: the seeded weights of the Q-only module are the same with or without.
            self.key_embed = (nn.Linear(1 + extra_features, embed_dim, dtype=torch.float64)
                              if extra_features else None)
        if focus:
            self.aim_queries(focus)
        if consensus_init:
            self.calibrate_consensus()
        # eval(): inference follows the fused kernel's arithmetic (see attend()).
        self.eval()
        self.refresh()
        self._q_in = torch.zeros(1, num_tokens, dtype=torch.float64)  # combine()'s input
        self._q_in_np = self._q_in.numpy()
        self._extra_in = torch.zeros(1, num_tokens, extra_features, dtype=torch.float64)
        self._extra_in_np = self._extra_in.numpy()

    def combine(self, q: np.ndarray, extra: np.ndarray | None = None
                ) -> tuple[float, np.ndarray, np.ndarray]:
        """The reward of one step, without gradients.

        Args:
            q: The evaluators' Q values, shape (tokens,).
            extra: With extra features, shape (tokens, extra_features); else None.

        Returns:
            (reward, per-evaluator weights w_j (tokens,), head-averaged attention
            (tokens, tokens)); the reward is unclipped.

        Raises:
            FloatingPointError: The reward is not finite (learned weights diverged).
        """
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
        """The reward of a batch of steps.

        Args:
            q: Q values, shape (batch, tokens).
            extra: Extra features, shape (batch, tokens, extra_features), or None.
            need_weights: Also return the attention (False in training, where
                ``F.scaled_dot_product_attention`` computes it).

        Returns:
            (unclipped reward (batch,), per-head attention (batch, heads, tokens, tokens) or
            None).
        """
        values = self.embed(q.unsqueeze(-1))
        tokens = (values if self.key_embed is None
                  else self.key_embed(torch.cat([q.unsqueeze(-1), extra], dim=-1)))
        out, weights = self.attend(tokens, values, need_weights)
        return self.project(out.mean(dim=1)).squeeze(-1), weights

    def attend(self, tokens: torch.Tensor, values: torch.Tensor, need_weights: bool = True
               ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Multi-head attention: queries and keys from ``tokens``, values from ``values``.

        Args:
            tokens: Shape (batch, tokens, d).
            values: Shape (batch, tokens, d); the same tensor as ``tokens`` for Q tokens.
            need_weights: Return the attention too.

        Returns:
            (output (batch, tokens, d) after ``out_proj``, attention (batch, heads, tokens,
            tokens) or None).
        """
        # torch.nn.MultiheadAttention, which these layers replaced, ran one of two
        # implementations, and they round differently: doing the arithmetic of the one it ran
        # keeps every seed's rewards to the bit.
        if values is tokens and self.heads % 2 == 0 and not self._tracks_gradients(tokens):
            return self._attend_as_fused_kernel(tokens, need_weights)
        return self._attend_as_python_code(tokens, values, need_weights)

    def _attend_as_fused_kernel(self, tokens: torch.Tensor, need_weights: bool
                                ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """attend() as torch's fused inference kernel computes it, for Q tokens: batch-major
        rows, the biases added after the matmul, the queries scaled by 1/sqrt(head_dim)."""
        batch, n, d = tokens.shape
        weight, bias = self._stacked_projections()
        query, key, value = (
            x.view(batch, n, self.heads, self.head_dim).transpose(1, 2).contiguous()
            for x in (torch.matmul(tokens, weight.t()) + bias).chunk(3, dim=-1))
        query = query * (1.0 / math.sqrt(self.head_dim))
        weights = torch.softmax(query @ key.transpose(-2, -1), dim=-1)
        context = weights @ value                       # (batch, heads, tokens, head_dim)
        out = self.out_proj(context.transpose(1, 2).reshape(batch, n, d))
        return out, weights if need_weights else None

    def _attend_as_python_code(self, tokens: torch.Tensor, values: torch.Tensor,
                               need_weights: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
        """attend() as ``F.multi_head_attention_forward`` computes it: token-major rows (the
        gradients' sums over rows run in that order), one matmul for the three projections
        of shared tokens, the queries scaled by sqrt(1/head_dim) (not the same double as
        1/sqrt(head_dim) for head_dim 2 or 8), and ``F.scaled_dot_product_attention`` when
        the weights are not needed."""
        batch, n, d = tokens.shape
        rows = tokens.transpose(0, 1)                   # (tokens, batch, d)
        if values is tokens:
            # One matmul, as three would round the gradient of the shared tokens differently.
            weight, bias = self._stacked_projections()
            projected = F.linear(rows, weight, bias).chunk(3, dim=-1)
        else:
            projected = (self.q_proj(rows), self.k_proj(rows),
                         self.v_proj(values.transpose(0, 1)))
        # (batch, heads, tokens, head_dim) by the views it took: others round the bias
        # gradients differently.
        query, key, value = (
            x.contiguous().view(n, batch * self.heads, self.head_dim).transpose(0, 1)
            .view(batch, self.heads, n, self.head_dim) for x in projected)
        if need_weights:
            weights = torch.softmax(query * math.sqrt(1.0 / self.head_dim)
                                    @ key.transpose(-2, -1), dim=-1)
            context = weights @ value
        else:
            weights = None
            context = F.scaled_dot_product_attention(query, key, value)
        out = self.out_proj(context.permute(2, 0, 1, 3).reshape(n * batch, d))
        return out.view(n, batch, d).transpose(0, 1), weights

    def _stacked_projections(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(weight (3d, d), bias (3d,)) of the query, key and value projections stacked."""
        layers = (self.q_proj, self.k_proj, self.v_proj)
        return (torch.cat([layer.weight for layer in layers]),
                torch.cat([layer.bias for layer in layers]))

    def _tracks_gradients(self, tokens: torch.Tensor) -> bool:
        """Whether the module trains or autograd records the attention (the cases where
        nn.MultiheadAttention did not run its fused kernel)."""
        if self.training:
            return True
        if not torch.is_grad_enabled():
            return False
        layers = (self.q_proj, self.k_proj, self.v_proj, self.out_proj)
        return tokens.requires_grad or any(p.requires_grad for layer in layers
                                           for p in layer.parameters())

    def legacy_layout(self) -> list[tuple[str, tuple[str, ...]]]:
        """The parameters in nn.MultiheadAttention's order and layout.

        Returns:
            (its name, the names of the parameters it stacks along dim 0) per tensor, as
            ``parameters()`` listed them before the projections were explicit.
        """
        layout: dict[str, tuple[str, ...]] = {}
        for name, _ in self.named_parameters():
            legacy = _LEGACY_NAME.get(name, name)
            layout.setdefault(legacy, _LEGACY_STACKED.get(legacy, (name,)))
        return list(layout.items())

    def load_state_dict(self, state_dict: Mapping[str, Any], strict: bool = True,
                        assign: bool = False) -> Any:
        """``nn.Module.load_state_dict``, also of a state saved while the projections were
        nn.MultiheadAttention's (keys ``attention.in_proj_weight`` ...)."""
        state = dict(state_dict)
        for legacy, names in self.legacy_layout():
            if legacy in state and legacy not in names:
                for name, part in zip(names, state.pop(legacy).chunk(len(names))):
                    state[name] = part
        return super().load_state_dict(state, strict, assign)

    def head_slopes(self) -> torch.Tensor:
        """c_h: d(reward)/dQ_j of head h per unit attention weight, shape (heads,)."""
        with torch.no_grad():
            return self._head_directions() @ self.project.weight[0]

    def refresh(self) -> None:
        """Recompute cached slopes after the parameters changed (optimizer step, loading)."""
        self._slopes = self.head_slopes()
        self.slopes_np = self._slopes.numpy().copy()

    def token_weights(self, head_weights: torch.Tensor) -> torch.Tensor:
        """The weight of each Q in the reward.

        Args:
            head_weights: forward()'s attention, (batch, heads, tokens, tokens).

        Returns:
            w_j, shape (batch, tokens).
        """
        return torch.einsum('h,bhj->bj', self._slopes, head_weights.mean(dim=2))

    def intercept(self) -> float:
        """The constant term of the reward given the attention weights (0 after consensus
        init)."""
        with torch.no_grad():
            return float(self._head_offsets().sum() + self.project.weight[0]
                         @ self.out_proj.bias + self.project.bias[0])

    def objective(self, q: torch.Tensor, target: torch.Tensor,
                  extra: torch.Tensor | None = None) -> torch.Tensor:
        """Learned-mode loss: mean squared error of the unclipped output against ``target``.

        Args:
            q: Q values, (batch, tokens).
            target: (batch,).
            extra: (batch, tokens, extra_features) or None.

        Returns:
            The scalar loss, differentiable in the parameters.
        """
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
        hd = self.head_dim
        token_embed = self.key_embed if self.key_embed is not None else self.embed
        with torch.no_grad():
            key_slope = self.k_proj.weight @ token_embed.weight[:, 0]
            self.q_proj.weight.zero_()
            for h in range(self.heads):
                k = key_slope[h * hd:(h + 1) * hd]
                # The logits are divided by sqrt(head_dim).
                self.q_proj.bias[h * hd:(h + 1) * hd] = -focus * math.sqrt(hd) * k / (k @ k)

    def _head_directions(self) -> torch.Tensor:
        value_slope = self.v_proj.weight @ self.embed.weight[:, 0]
        return torch.stack([w_o @ v for w_o, v in self._per_head(value_slope)])

    def _head_offsets(self) -> torch.Tensor:
        value_offset = self.v_proj.weight @ self.embed.bias + self.v_proj.bias
        p = self.project.weight[0]
        return torch.stack([p @ (w_o @ v) for w_o, v in self._per_head(value_offset)])

    def _per_head(self, value: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """(head h's columns of out_proj's weight, head h's slice of ``value``) per head."""
        hd = self.head_dim
        return [(self.out_proj.weight[:, h * hd:(h + 1) * hd], value[h * hd:(h + 1) * hd])
                for h in range(self.heads)]


class AttentionLearner:
    """Learned mode's online objective (``quad_rl.control.reward.LEARNED_OBJECTIVE`` says it
    in words).

    Targets come from the environment reward only, never from the policy's TD loss (which
    would let the reward chase the critic and collapse). The target of step t is known H steps
    later, so samples wait that long in a queue of H before they enter the buffer (a ring of
    ``learned_buffer_size``); ``end_episode()`` flushes the queue.

    Args:
        module: The attention it trains (in place).
        cfg: A ``quad_rl.control.reward.RewardConfig``: its ``learning_rate``, ``learned_*``
            fields and ``seed`` (of the minibatch draws).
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
        # (Q values, extra features or None, env reward D) of the steps awaiting their target.
        self._pending: collections.deque[tuple[np.ndarray, np.ndarray | None, float]] = \
            collections.deque(maxlen=self._horizon)
        self.updates = 0
        self.samples = 0
        self.losses: collections.deque[float] = collections.deque(maxlen=10_000)

    def observe(self, q_values: np.ndarray, env_reward: float,
                extra: np.ndarray | None = None) -> None:
        """Queue one step; the step H back gets its target and enters the buffer.

        Args:
            q_values: The step's Q values, (tokens,).
            env_reward: Its clipped environment reward D.
            extra: Its extra features, (tokens, extra_features), or None.
        """
        self._pending.append((q_values.copy(), None if extra is None else extra.copy(),
                              env_reward))
        if len(self._pending) == self._horizon:
            self._emit()

    def end_episode(self) -> None:
        """Give every queued step its target, truncated and renormalised at the episode end."""
        while self._pending:
            self._emit()

    def buffer(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The stored (Q values, targets) samples."""
        return self._buffer_q[:self._stored].clone(), self._buffer_target[:self._stored].clone()

    def _emit(self) -> None:
        """The oldest queued step, with its target, into the buffer; an update if due."""
        discounts = self._discounts[:len(self._pending)]
        target = (float(np.dot(discounts, [d for _, _, d in self._pending]))
                  / float(discounts.sum()))
        q, extra, _ = self._pending.popleft()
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
        self._clip_gradients()
        self.optimizer.step()
        self.module.eval()
        self.module.refresh()
        self.updates += 1
        self.losses.append(loss.item())

    def _clip_gradients(self) -> None:
        """Scale the gradients to a norm of at most ``learned_grad_clip``.

        The norm is torch's norm of per-tensor norms, taken over the tensors as
        nn.MultiheadAttention held them (the query, key and value projections stacked): the
        grouping moves its last bit, and so every clipped step's.
        """
        params = dict(self.module.named_parameters())
        grads = [torch.cat([params[name].grad for name in names])
                 for _, names in self.module.legacy_layout()]
        total = nn.utils.get_total_norm(grads)
        nn.utils.clip_grads_with_norm_(self.module.parameters(), self._cfg.learned_grad_clip,
                                       total)

    def state_dict(self) -> dict[str, Any]:
        """Optimizer, sample buffer and pending targets: loading resumes bit-for-bit."""
        return {'optimizer': self.optimizer.state_dict(), 'updates': self.updates,
                'samples': self.samples, 'generator': self._generator.get_state(),
                'buffer_q': self._buffer_q.clone(), 'buffer_extra': self._buffer_extra.clone(),
                'buffer_target': self._buffer_target.clone(),
                'stored': self._stored, 'next': self._next, 'since_update': self._since_update,
                'pending_q': [q.copy() for q, _, _ in self._pending],
                'pending_extra': [None if e is None else e.copy() for _, e, _ in self._pending],
                'pending_d': [d for _, _, d in self._pending], 'losses': list(self.losses)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Resume from :meth:`state_dict`'s output (also one saved while the projections were
        nn.MultiheadAttention's).

        Raises:
            ConfigError: The state's buffer size is not ``learned_buffer_size``.
        """
        if state['buffer_q'].shape != self._buffer_q.shape:
            raise ConfigError(f'learned_buffer_size={self._buffer_q.shape[0]} is invalid: '
                              f'expected {state["buffer_q"].shape[0]} as in the saved state')
        self.optimizer.load_state_dict(self._unstacked_optimizer_state(state['optimizer']))
        self.updates = int(state['updates'])
        self.samples = int(state['samples'])
        self._generator.set_state(state['generator'])
        self._buffer_q.copy_(state['buffer_q'])
        self._buffer_extra.copy_(state['buffer_extra'])
        self._buffer_target.copy_(state['buffer_target'])
        self._stored, self._next = int(state['stored']), int(state['next'])
        self._since_update = int(state['since_update'])
        self._pending.clear()
        for q, e, d in zip(state['pending_q'], state['pending_extra'], state['pending_d']):
            self._pending.append((np.array(q, dtype=np.float64),
                                  None if e is None else np.array(e, dtype=np.float64),
                                  float(d)))
        self.losses = collections.deque(state['losses'], maxlen=10_000)

    def _unstacked_optimizer_state(self, state: dict[str, Any]) -> dict[str, Any]:
        """An Adam state of the parameters in nn.MultiheadAttention's layout (one per entry of
        ``legacy_layout()``), split into one per parameter; any other state unchanged."""
        layout = self.module.legacy_layout()
        index = {name: i for i, (name, _) in enumerate(self.module.named_parameters())}
        (group,) = state['param_groups']
        if len(group['params']) != len(layout) or len(layout) == len(index):
            return state
        moments: dict[int, Any] = {}
        for old, (_, names) in enumerate(layout):
            saved = state['state'].get(old)
            if saved is None:
                continue
            parts = {k: v.chunk(len(names)) if k != 'step' else (v,) * len(names)
                     for k, v in saved.items()}
            for j, name in enumerate(names):
                moments[index[name]] = {k: v[j].clone() for k, v in parts.items()}
        return {'state': moments, 'param_groups': [dict(group, params=sorted(index.values()))]}
