"""Unit tests of the ROS-free Multi-PID self-attention reward (quad_rl.control.reward)."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from quad_rl.config import ConfigError, from_mapping, load_ros_yaml
from quad_rl.control.attention import AttentionLearner, AttentionReward
from quad_rl.control.reward import (MODES, NUM_EVALUATORS, Q_MAX, MultiPidReward, PidEvaluator,
                                    RewardConfig)

TARGET = np.array([0.0, 0.0, 1.0])


pytestmark = pytest.mark.usefixtures('one_torch_thread')


YAML = Path(__file__).resolve().parents[1] / 'config' / 'reward.yaml'


def evaluator(**kwargs) -> PidEvaluator:
    args = dict(target_position_m=TARGET, kp=[1.0, 2.0], ki=[0.1, 0.4], kd=[6.0, 18.0],
                dt_s=1 / 30, k_exponent=1.0, integral_clip=2.0, q_min=-1e6)
    args.update(kwargs)
    return PidEvaluator(**args)


def reward(mode: str, **kwargs) -> MultiPidReward:
    return MultiPidReward(RewardConfig(mode=mode, **kwargs))


def stream(seed: int, episodes: int, steps: int):
    """Episodes that start up to ~1 m off target and converge noisily, as a policy might fly."""
    rng = np.random.default_rng(seed)
    for _ in range(episodes):
        p = TARGET + rng.uniform(-0.8, 0.8, 3)
        rate = rng.uniform(0.85, 1.0)
        episode = []
        for _ in range(steps):
            p = TARGET + rate * (p - TARGET) + rng.normal(0, 0.02, 3)
            episode.append(p.copy())
        yield episode


# PID evaluator -------------------------------------------------------------------------------

def test_q_is_d_and_maximal_at_target_at_rest():
    ev = evaluator()
    for _ in range(3):
        out = ev.step(TARGET)
        assert out.env_reward == Q_MAX
        np.testing.assert_array_equal(out.q_values, [Q_MAX, Q_MAX])


@pytest.mark.parametrize('k', [1.0, 4.0])
def test_d_is_two_minus_error_power_k(k):
    out = evaluator(k_exponent=k).step(TARGET + [0.3, 0.4, 0.0])
    assert out.error_m == pytest.approx(0.5)
    assert out.env_reward == pytest.approx(2 - 0.5 ** k)


def test_q_matches_equation_17():
    ev = evaluator()
    ev.step(TARGET + [0.3, 0.0, 0.0])
    out = ev.step(TARGET + [0.3, 0.4, 0.0])
    e, integral, motion = 0.5, (0.3 + 0.5) / 30, 0.4
    expected = [2 - e - (kp * e + ki * integral + kd * motion) ** 2
                for kp, ki, kd in [(1.0, 0.1, 6.0), (2.0, 0.4, 18.0)]]
    np.testing.assert_allclose(out.q_values, expected, rtol=1e-12)


def test_q_falls_with_error():
    previous = np.full(2, Q_MAX)
    for e in [0.05, 0.2, 0.5, 1.0, 2.0]:
        out = evaluator().step(TARGET + [e, 0, 0])
        assert np.all(out.q_values < previous) and np.all(out.q_values <= out.env_reward)
        previous = out.q_values


def test_q_falls_with_integral_at_constant_error_and_rest():
    ev = evaluator()
    offset = TARGET + [0.0, 0.2, 0.0]
    values = [ev.step(offset) for _ in range(20)]
    assert all(v.motion_m == 0 and v.env_reward == values[0].env_reward for v in values)
    for before, after in zip(values, values[1:]):
        assert after.integral_m_s > before.integral_m_s
        assert np.all(after.q_values < before.q_values)


def test_q_falls_with_motion_at_same_error_and_integral():
    still, moving = evaluator(), evaluator()
    still.step(TARGET + [0.3, 0, 0])
    moving.step(TARGET + [0, 0.3, 0])
    a, b = still.step(TARGET + [0.3, 0, 0]), moving.step(TARGET + [0.3, 0, 0])
    assert a.integral_m_s == b.integral_m_s and a.motion_m == 0
    assert b.motion_m == pytest.approx(0.3 * math.sqrt(2))
    assert np.all(b.q_values < a.q_values)


def test_integral_is_clipped_and_reset():
    ev = evaluator(integral_clip=0.5)
    values = [ev.step(TARGET + [1.0, 0, 0]) for _ in range(60)]
    assert max(v.integral_m_s for v in values) == 0.5
    assert values[-1].integral_m_s == 0.5
    np.testing.assert_array_equal(values[-1].q_values, values[-2].q_values)
    ev.reset()
    out = ev.step(TARGET + [0, 0, 0.5])
    assert out.integral_m_s == pytest.approx(0.5 / 30) and out.motion_m == 0


def test_zero_integral_clip_disables_integral_term():
    with_clip, no_ki = evaluator(integral_clip=0.0), evaluator(ki=[0.0, 0.0])
    for _ in range(10):
        a, b = with_clip.step(TARGET + [0.4, 0, 0]), no_ki.step(TARGET + [0.4, 0, 0])
    np.testing.assert_array_equal(a.q_values, b.q_values)


def test_first_step_after_reset_has_no_motion():
    r = reward('mean_pid')
    r.step(TARGET + [1, 1, 0])
    r.reset()
    assert r.evaluator.step(TARGET).motion_m == 0
    assert r.step(TARGET).reward == Q_MAX


# Modes ---------------------------------------------------------------------------------------

@pytest.mark.parametrize('mode', MODES)
def test_each_mode_is_selected_by_the_mode_field(mode):
    r = MultiPidReward(from_mapping(RewardConfig, {'mode': mode}))
    r.step(TARGET + [0.3, -0.2, 0.1])
    out = r.step(TARGET + [0.32, -0.2, 0.12])
    assert out.mode == r.mode == mode == r.describe()['mode']
    assert out.q_values.shape == out.weights.shape == (NUM_EVALUATORS,)
    assert (out.attention_weights is not None) == (mode in ('frozen', 'learned'))
    q = out.q_values
    if mode == 'env':
        assert out.reward == out.env_reward and not out.weights.any()
    elif mode == 'mean_pid':
        assert out.reward == np.mean(q)
        np.testing.assert_array_equal(out.weights, np.full(5, 0.2))
    elif mode == 'single_pid':
        assert out.reward == q[0]
        np.testing.assert_array_equal(out.weights, np.eye(5)[0])
    else:
        assert out.weights.sum() == pytest.approx(1.0)
        assert out.reward == pytest.approx(out.weights @ q, abs=1e-9)


@pytest.mark.parametrize('index', range(NUM_EVALUATORS))
def test_single_pid_index_is_configurable(index):
    r = reward('single_pid', single_pid_index=index)
    out = r.step(TARGET + [0.5, 0.2, -0.3])
    assert out.reward == out.q_values[index]
    assert out.weights.argmax() == index and out.weights.sum() == 1


def test_softmin_weights_the_worst_evaluator_most():
    r = reward('softmin')
    r.step(TARGET + [0.2, 0, 0])
    out = r.step(TARGET + [0.25, 0.05, 0])
    q = out.q_values
    assert len(set(q.tolist())) == NUM_EVALUATORS
    assert out.weights.argmax() == q.argmin()
    assert list(np.argsort(out.weights)) == list(np.argsort(-q))
    expected = np.exp(-q / 0.5) / np.exp(-q / 0.5).sum()
    np.testing.assert_allclose(out.weights, expected, rtol=1e-12)
    assert q.min() <= out.reward < np.mean(q)


def test_softmin_temperature_sharpens_focus():
    position = TARGET + [0.3, 0.1, 0]
    sharp = reward('softmin', softmin_temperature=0.01).step(position)
    soft = reward('softmin', softmin_temperature=100.0).step(position)
    assert sharp.reward == pytest.approx(sharp.q_values.min(), abs=1e-6)
    np.testing.assert_allclose(soft.weights, 0.2, atol=0.01)


# Attention -----------------------------------------------------------------------------------

def run(r: MultiPidReward, episodes) -> list:
    outputs = []
    for episode in episodes:
        r.reset()
        outputs += [r.step(p) for p in episode]
    return outputs


def test_frozen_is_deterministic_for_a_seed_and_keeps_global_rng():
    rng_state = torch.get_rng_state()
    episodes = list(stream(1, 2, 40))
    a, b = run(reward('frozen', seed=7), episodes), run(reward('frozen', seed=7), episodes)
    c = run(reward('frozen', seed=8), episodes)
    assert torch.equal(rng_state, torch.get_rng_state())
    assert [o.reward for o in a] == [o.reward for o in b]
    assert all(np.array_equal(x.weights, y.weights) for x, y in zip(a, b))
    assert max(abs(x.reward - y.reward) for x, y in zip(a, c)) > 1e-4
    assert max(np.abs(x.weights - y.weights).max() for x, y in zip(a, c)) > 1e-3


def test_frozen_never_updates_and_is_a_convex_combination():
    r = reward('frozen')
    before = {k: v.clone() for k, v in r.attention.state_dict().items()}
    outputs = run(r, stream(2, 2, 50))
    for key, value in r.attention.state_dict().items():
        assert torch.equal(value, before[key])
    for out in outputs:
        assert np.all(out.weights >= 0) and out.weights.sum() == pytest.approx(1.0)
        assert out.reward == pytest.approx(out.weights @ out.q_values, abs=1e-9)
        np.testing.assert_allclose(out.attention_weights.sum(axis=1), 1.0)
        np.testing.assert_allclose(out.weights, out.attention_weights.mean(axis=0), atol=1e-12)


def test_attention_reward_is_affine_given_weights_without_consensus_init():
    module = AttentionReward(NUM_EVALUATORS, 16, 4, seed=3, consensus_init=False)
    q = torch.tensor(np.random.default_rng(0).uniform(-10, 2, (32, NUM_EVALUATORS)))
    with torch.no_grad():
        raw, heads = module(q)
        weights = module.token_weights(heads)
    np.testing.assert_allclose(raw, module.intercept() + (weights * q).sum(dim=1), atol=1e-9)
    for mode_heads in (1, 2):
        consensus = AttentionReward(NUM_EVALUATORS, 8, mode_heads, seed=0)
        agree = torch.full((1, NUM_EVALUATORS), -3.25, dtype=torch.float64)
        with torch.no_grad():
            assert float(consensus(agree)[0]) == pytest.approx(-3.25, abs=1e-9)


def attention_reference(module: AttentionReward, q: np.ndarray):
    """(reward, token weights w_j, per-head attention (heads, n, n)) of ``module`` for one
    step's Q values, restated in numpy from its parameter tensors: tokens Linear(1, d)(Q_i),
    softmax(Q K^T / sqrt(d_head)) V per head, out_proj, mean over tokens, Linear(d, 1)."""
    p = {k: v.detach().numpy() for k, v in module.state_dict().items()}
    d, heads = p['embed.weight'].shape[0], module.heads
    hd = d // heads
    x = np.outer(q, p['embed.weight'][:, 0]) + p['embed.bias']
    queries, keys, values = (x @ p[f'{name}.weight'].T + p[f'{name}.bias']
                             for name in ('q_proj', 'k_proj', 'v_proj'))
    w_out, w_project = p['out_proj.weight'], p['project.weight'][0]
    attention, outputs, weights = [], [], np.zeros(len(q))
    for h in range(heads):
        s = slice(h * hd, (h + 1) * hd)
        logits = queries[:, s] @ keys[:, s].T / math.sqrt(hd)
        a = np.exp(logits - logits.max(axis=1, keepdims=True))
        a /= a.sum(axis=1, keepdims=True)
        attention.append(a)
        outputs.append(a @ values[:, s])
        # Q_j enters head h only through its value row, with slope project . W_o W_v w_embed.
        slope = w_project @ w_out[:, s] @ p['v_proj.weight'][s] @ p['embed.weight'][:, 0]
        weights += slope * a.mean(axis=0)
    out = np.concatenate(outputs, axis=1) @ w_out.T + p['out_proj.bias']
    return out.mean(axis=0) @ w_project + p['project.bias'][0], weights, np.stack(attention)


def q_samples(seed: int, count: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-10.0, 2.0, (count, NUM_EVALUATORS))


@pytest.mark.parametrize('consensus_init', [True, False])
def test_attention_is_softmax_qk_v_per_head_as_restated_in_numpy(consensus_init):
    module = AttentionReward(NUM_EVALUATORS, embed_dim=8, heads=2, seed=3,
                             consensus_init=consensus_init)
    batch = q_samples(0, 8)
    with torch.no_grad():
        raw, per_head = module(torch.tensor(batch))
    for q, raw_b, per_head_b in zip(batch, raw.numpy(), per_head.numpy()):
        reward_ref, weights_ref, attention_ref = attention_reference(module, q)
        reward_b, weights_b, mean_attention_b = module.combine(q)
        assert abs(raw_b - reward_ref) < 1e-12 and abs(reward_b - reward_ref) < 1e-12
        np.testing.assert_allclose(per_head_b, attention_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(mean_attention_b, attention_ref.mean(axis=0), rtol=0,
                                   atol=1e-12)
        np.testing.assert_allclose(weights_b, weights_ref, rtol=0, atol=1e-12)
    # The reward's frozen mode is this module, clipped to the bounds.
    r = reward('frozen', embed_dim=8, heads=2, seed=3, consensus_init=consensus_init)
    for position in adversarial_positions(1):
        out = r.step(position)
        reward_ref, weights_ref, attention_ref = attention_reference(r.attention, out.q_values)
        assert abs(out.reward - min(max(reward_ref, r.cfg.q_min), Q_MAX)) < 1e-12
        np.testing.assert_allclose(out.weights, weights_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(out.attention_weights, attention_ref.mean(axis=0), rtol=0,
                                   atol=1e-12)


def test_permuting_the_q_tokens_permutes_the_attention_and_keeps_the_reward():
    # No positional encoding, so self-attention is permutation equivariant: tokens permuted by
    # P give P A P^T and P O; the mean over tokens, hence the reward, is invariant, and each
    # evaluator keeps its weight w_j.
    module = AttentionReward(NUM_EVALUATORS, embed_dim=8, heads=2, seed=3,
                             consensus_init=False)
    rng = np.random.default_rng(1)
    for q in q_samples(2, 4):
        perm = rng.permutation(NUM_EVALUATORS)
        while np.array_equal(perm, np.arange(NUM_EVALUATORS)):
            perm = rng.permutation(NUM_EVALUATORS)
        reward_q, weights_q, attention_q = module.combine(q)
        reward_p, weights_p, attention_p = module.combine(q[perm])
        assert abs(reward_p - reward_q) < 1e-12
        np.testing.assert_allclose(weights_p, weights_q[perm], rtol=0, atol=1e-12)
        np.testing.assert_allclose(attention_p, attention_q[perm][:, perm], rtol=0, atol=1e-12)
        assert np.abs(attention_p - attention_q).max() > 1e-3  # the permutation was visible


def test_changing_one_q_changes_the_attention_of_every_token():
    module = AttentionReward(NUM_EVALUATORS, embed_dim=8, heads=2, seed=3)
    q = np.array([1.5, 0.5, -1.0, -4.0, 1.8])
    _, weights, attention = module.combine(q)
    changed = q.copy()
    changed[2] = -6.0
    _, weights_changed, attention_changed = module.combine(changed)
    # Token 2's key moves every row's softmax; its query moves its own row.
    assert np.all(np.abs(attention_changed - attention).max(axis=1) > 1e-3)
    assert np.abs(weights_changed - weights).max() > 1e-3


# As torch.nn.MultiheadAttention, to the bit ------------------------------------------------
# The attention's projections were torch.nn.MultiheadAttention's until they were made explicit;
# every seeded reward (and so every study result) stays what it was only if the explicit layers
# round exactly as it did, in each of its implementations: its fused inference kernel (even
# heads, Q tokens), its Python code (odd heads, pid_terms tokens, any gradient) and, in
# training, scaled_dot_product_attention. The reference below is that module holding the same
# weights, called as the attention called it; == on float64, not approx.

SHAPES = [(16, 1), (16, 2), (16, 4), (16, 8), (12, 3)]


def moved(seed: int, embed_dim: int, heads: int, extra_features: int) -> AttentionReward:
    """A seeded module with every parameter moved, biases too, as after learned updates."""
    module = AttentionReward(NUM_EVALUATORS, embed_dim, heads, seed=seed,
                             extra_features=extra_features, focus=1.0)
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=g, dtype=p.dtype))
    module.refresh()
    return module


def legacy_reference(module: AttentionReward) -> tuple[AttentionReward, Any, list]:
    """(a copy of ``module`` for its embeddings and output projection, nn.MultiheadAttention
    with ``module``'s projections stacked, the parameters in the order the attention's
    parameters() gave them then)."""
    twin = copy.deepcopy(module)
    d = module.embed.out_features
    mha = torch.nn.MultiheadAttention(d, module.heads, batch_first=True, dtype=torch.float64)
    layers = (module.q_proj, module.k_proj, module.v_proj)
    with torch.no_grad():
        mha.in_proj_weight.copy_(torch.cat([layer.weight for layer in layers]))
        mha.in_proj_bias.copy_(torch.cat([layer.bias for layer in layers]))
        mha.out_proj.weight.copy_(module.out_proj.weight)
        mha.out_proj.bias.copy_(module.out_proj.bias)
    mha.train(module.training)
    extra = [] if twin.key_embed is None else list(twin.key_embed.parameters())
    return twin, mha, [*twin.embed.parameters(), *mha.parameters(),
                       *twin.project.parameters(), *extra]


def legacy_forward(reference, q, extra=None, need_weights=True):
    """The attention's forward() as it was, on ``legacy_reference``'s modules."""
    twin, mha, _ = reference
    values = twin.embed(q.unsqueeze(-1))
    keys = (values if twin.key_embed is None
            else twin.key_embed(torch.cat([q.unsqueeze(-1), extra], dim=-1)))
    out, weights = mha(keys, keys, values, need_weights=need_weights,
                       average_attn_weights=False)
    return twin.project(out.mean(dim=1)).squeeze(-1), weights


def batch(seed: int, size: int, extra_features: int):
    rng = np.random.default_rng(seed)
    q = torch.tensor(rng.uniform(-10.0, 2.0, (size, NUM_EVALUATORS)))
    extra = (torch.tensor(rng.uniform(0.0, 3.0, (size, NUM_EVALUATORS, extra_features)))
             if extra_features else None)
    return q, extra, torch.tensor(rng.uniform(-10.0, 2.0, size))


@pytest.mark.parametrize('embed_dim, heads', SHAPES)
@pytest.mark.parametrize('extra_features', [0, 3])
def test_attention_outputs_are_nn_multihead_attentions_to_the_bit(embed_dim, heads,
                                                                  extra_features):
    module = moved(heads, embed_dim, heads, extra_features)
    reference = legacy_reference(module)
    for size in (1, 16):
        q, extra, target = batch(size, size, extra_features)
        with torch.inference_mode():   # combine()'s path (batch 1) and batched inference
            ours, theirs = module(q, extra), legacy_forward(reference, q, extra)
            assert torch.equal(ours[0], theirs[0]) and torch.equal(ours[1], theirs[1])
            assert torch.equal(module.objective(q, target, extra), torch.mean(
                (legacy_forward(reference, q, extra, False)[0] - target) ** 2))
    reward, weights, attention = module.combine(q[0].numpy(), None if extra is None
                                                else extra[0].numpy())
    with torch.inference_mode():
        raw, per_head = legacy_forward(reference, q[:1],
                                       None if extra is None else extra[:1])
    assert reward == float(raw[0])
    assert np.array_equal(attention, per_head[0].numpy().mean(axis=0))


@pytest.mark.parametrize('embed_dim, heads', SHAPES)
@pytest.mark.parametrize('extra_features', [0, 3])
def test_learned_gradients_and_clipping_are_nn_multihead_attentions_to_the_bit(
        embed_dim, heads, extra_features):
    module = moved(heads, embed_dim, heads, extra_features)
    learner = AttentionLearner(module, RewardConfig(embed_dim=embed_dim, heads=heads,
                                                    learned_grad_clip=0.01))
    module.train()
    reference = legacy_reference(module)
    legacy_parameters = reference[2]
    q, extra, target = batch(0, 64, extra_features)
    module.objective(q, target, extra).backward()
    torch.mean((legacy_forward(reference, q, extra, False)[0] - target) ** 2).backward()
    learner._clip_gradients()
    torch.nn.utils.clip_grad_norm_(legacy_parameters, 0.01)
    ours = [torch.cat([dict(module.named_parameters())[name].grad for name in names])
            for _, names in module.legacy_layout()]
    assert len(ours) == len(legacy_parameters)
    for grad, legacy in zip(ours, legacy_parameters):
        assert torch.equal(grad, legacy.grad)


def test_a_state_saved_in_nn_multihead_attentions_layout_loads_and_resumes_to_the_bit():
    cfg = dict(learned_update_every=8, learning_rate=0.01, seed=5, attention_focus=1.0)
    a = reward('learned', **cfg)
    run(a, stream(4, 3, 50))
    a.step(TARGET + 0.1)  # a step still waiting for its target
    state = a.state_dict()
    # The state as it was saved while the attention was nn.MultiheadAttention.
    attention, optimizer = state['attention'], state['learner']['optimizer']
    layout = a.attention.legacy_layout()
    index = {name: i for i, name in enumerate(attention)}
    attention_legacy = {legacy: torch.cat([attention[name] for name in names])
                        for legacy, names in layout}
    moments = {old: {key: (optimizer['state'][index[names[0]]][key] if key == 'step' else
                           torch.cat([optimizer['state'][index[n]][key] for n in names]))
                     for key in optimizer['state'][index[names[0]]]}
               for old, (_, names) in enumerate(layout)}
    legacy = dict(state, attention=attention_legacy, learner=dict(state['learner'], optimizer={
        'state': moments, 'param_groups': [dict(optimizer['param_groups'][0],
                                                params=list(range(len(layout))))]}))
    assert 'attention.in_proj_weight' in legacy['attention'] and len(moments) < len(index)
    b = reward('learned', **cfg)
    b.load_state_dict(legacy)
    more = list(stream(5, 2, 60))
    assert [o.reward for o in run(a, more)] == [o.reward for o in run(b, more)]
    assert a.learner.updates == b.learner.updates > 10


# The attention that attends -----------------------------------------------------------------

def recovering() -> list:
    """Back to the target from 0.6 m off while bobbing: the evaluators' Q values disagree by
    more than 0.1 at every step (their gains weigh error, integral and motion differently)."""
    t = np.arange(240) / 30.0
    return list(TARGET + np.stack([0.6 * np.exp(-t / 1.5), 0 * t, 0.2 * np.sin(t)], axis=1))


def weights_on(r: MultiPidReward, positions) -> tuple[np.ndarray, np.ndarray]:
    outputs = run(r, [positions])
    return np.array([o.weights for o in outputs]), np.array([o.q_values for o in outputs])


def test_recovering_trajectory_is_one_where_the_evaluators_disagree():
    _, q = weights_on(reward('mean_pid'), recovering())
    assert np.min(q.max(axis=1) - q.min(axis=1)) > 0.1


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_seeded_q_token_attention_stays_near_uniform_where_evaluators_disagree(seed):
    """Why attention_tokens=q with the seeded init is nearly mean_pid: each token is one scalar
    through Linear(1, d), the logits are affine in the Q values with small random slopes, and
    the weights stay within 0.02 of 1/5 even where the Q values differ by more than 0.1."""
    w, _ = weights_on(reward('frozen', seed=seed), recovering())
    assert np.abs(w - 1 / NUM_EVALUATORS).max() < 0.02


def test_focused_q_token_attention_is_exactly_softmin():
    """attention_focus beta aims every head's query so its logits are -beta*Q_j: with Q-only
    tokens each head, and so the reward, is softmin at temperature 1/beta."""
    positions = recovering()
    focused, _ = weights_on(reward('frozen', attention_focus=2.0, seed=4), positions)
    softmin, _ = weights_on(reward('softmin', softmin_temperature=0.5), positions)
    np.testing.assert_allclose(focused, softmin, rtol=0, atol=1e-12)


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_focused_pid_term_attention_weighs_the_worst_evaluator_most(seed):
    """The variant that attends: tokens with the P, I and D terms, queries aimed at the worst.
    On the recovering trajectory its weights are at least 0.05 from uniform on average and the
    worst evaluator gets at least 0.28 on average (0.2 would be the mean's), and the reward
    stays the convex combination of the Q values."""
    r = reward('frozen', attention_tokens='pid_terms', attention_focus=2.0, seed=seed)
    w, q = weights_on(r, recovering())
    assert np.mean(np.abs(w - 1 / NUM_EVALUATORS).max(axis=1)) > 0.05
    assert np.mean(w[np.arange(len(w)), q.argmin(axis=1)]) > 0.28
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(w >= 0)


def test_pid_term_tokens_move_the_weights_where_the_q_values_do_not():
    """The same Q values with other P, I, D terms: a q-token attention cannot tell them apart,
    a pid_terms one can."""
    q = np.array([1.2, 1.1, 0.9, 1.0, 1.3])
    terms = np.random.default_rng(0).uniform(0, 1, (2, NUM_EVALUATORS, 3))
    module = AttentionReward(NUM_EVALUATORS, 16, 4, seed=0, extra_features=3, focus=2.0)
    (_, w_a, _), (_, w_b, _) = (module.combine(q, t) for t in terms)
    assert np.abs(w_a - w_b).max() > 0.01


def test_learned_objective_decreases_and_weights_change():
    cfg = dict(learning_rate=0.01, learned_update_every=4, learned_buffer_size=4096, seed=0)
    r = reward('learned', **cfg)
    probe = torch.tensor([[1.5, 0.5, -1.0, -4.0, 1.8]], dtype=torch.float64)
    with torch.no_grad():
        initial_weights = r.attention.token_weights(r.attention(probe)[1])
    run(r, stream(3, 30, 60))
    r.reset()
    q, target = r.learner.buffer()
    assert len(q) == 1800 and r.learner.samples == 1800 and r.learner.updates > 100
    fresh = AttentionReward(NUM_EVALUATORS, 16, 4, seed=0)
    with torch.no_grad():
        before, after = float(fresh.objective(q, target)), float(r.attention.objective(q, target))
        trained_weights = r.attention.token_weights(r.attention(probe)[1])
    assert after < 0.5 * before
    losses = list(r.learner.losses)
    assert np.mean(losses[-20:]) < 0.5 * np.mean(losses[:20])
    assert (trained_weights - initial_weights).abs().max() > 1e-3
    assert r.describe()['learned_updates'] == r.learner.updates


def test_learned_targets_are_discounted_returns_of_env_reward():
    r = reward('learned', learned_discount=0.5, learned_horizon_steps=3,
               learned_update_every=10**6)
    positions = [TARGET + [0.1 * i, 0, 0] for i in range(5)]
    d = [r.step(p).env_reward for p in positions]
    r.reset()
    _, target = r.learner.buffer()
    g = np.array([1.0, 0.5, 0.25])
    expected = [g @ d[i:i + 3] / g.sum() for i in range(3)]
    expected += [g[:2] @ d[3:5] / g[:2].sum(), d[4]]
    np.testing.assert_allclose(target.numpy(), expected, rtol=1e-12)


@pytest.mark.parametrize('tokens', ['q', 'pid_terms'])
def test_learned_state_dict_round_trip(tokens):
    cfg = dict(learned_update_every=8, learning_rate=0.01, seed=5, attention_tokens=tokens,
               attention_focus=1.0 if tokens == 'pid_terms' else 0.0)
    a = reward('learned', **cfg)
    run(a, stream(4, 3, 50))
    b = reward('learned', **cfg)
    b.load_state_dict(a.state_dict())
    assert b.learner.updates == a.learner.updates
    more = list(stream(5, 1, 5))
    assert [o.reward for o in run(a, more)] == [o.reward for o in run(b, more)]
    with pytest.raises(ConfigError, match='mode'):
        reward('frozen').load_state_dict(a.state_dict())
    other = 'q' if tokens == 'pid_terms' else 'pid_terms'
    with pytest.raises(ConfigError, match='attention_tokens'):
        reward('learned', **dict(cfg, attention_tokens=other)).load_state_dict(a.state_dict())


# Bounds and bad input ------------------------------------------------------------------------

def adversarial_positions(seed: int):
    rng = np.random.default_rng(seed)
    yield from rng.normal(0, 1, (50, 3))
    yield from rng.normal(0, 1e6, (20, 3))
    yield from (rng.normal(0, 1, 3) * 10.0 ** rng.uniform(0, 300) for _ in range(30))
    yield from (np.full(3, s * 1.7e308) for s in (1, -1, 1, -1))
    yield from np.cumsum(rng.normal(0, 0.3, (100, 3)), axis=0)
    yield from TARGET + np.cumsum(rng.normal(0, 1e-4, (30, 3)), axis=0)


# Every mode at the defaults; the evaluator's clips (shared by all modes) at other bounds once,
# in a mode that weighs the Q values; and the attention without consensus init, whose output
# is not a convex combination of the Q values (seed 2 reaches 2.1 when every Q is at q_min).
@pytest.mark.parametrize('mode, extra', [(mode, {}) for mode in MODES] + [
    ('softmin', {'k_exponent': 4.0, 'q_min': -3.0}),
    ('frozen', {'consensus_init': False, 'seed': 2}),
    ('learned', {'consensus_init': False, 'seed': 2}),
    ('frozen', {'attention_tokens': 'pid_terms', 'attention_focus': 2.0}),
    ('learned', {'attention_tokens': 'pid_terms', 'attention_focus': 2.0})])
def test_reward_stays_within_bounds(mode, extra):
    r = reward(mode, **extra)
    low, high = r.bounds
    assert r.describe()['reward_bounds'] == [low, high] and high == Q_MAX
    unclipped = []
    for position in adversarial_positions(0):
        out = r.step(position)
        for value in (out.reward, out.env_reward, *out.q_values):
            assert math.isfinite(value) and low <= value <= high
        assert np.all(np.isfinite(out.weights))
        if extra.get('consensus_init') is False:
            unclipped.append(r.attention.combine(out.q_values)[0])
    if extra.get('consensus_init') is False:
        assert max(unclipped) > high + 0.05  # only the final clip keeps this reward in bounds


@pytest.mark.parametrize('mode', MODES)
def test_non_finite_or_malformed_position_is_a_clear_error_and_changes_nothing(mode):
    r, twin = reward(mode), reward(mode)
    r.step(TARGET + [0.1, 0, 0])
    twin.step(TARGET + [0.1, 0, 0])
    for bad in ([np.nan, 0, 1], [0, np.inf, 1], [0, 0, -np.inf], [0, 1], 'abc', [[0, 0, 1]]):
        with pytest.raises(ValueError, match=r'^position_m=.* is invalid: expected 3 finite'):
            r.step(bad)
    for position in (TARGET + [0.3, -0.1, 0], TARGET + [0.2, 0, 0.1]):
        out, expected = r.step(position), twin.step(position)
        assert out.reward == expected.reward
        np.testing.assert_array_equal(out.q_values, expected.q_values)
        np.testing.assert_array_equal(out.weights, expected.weights)
    if mode == 'learned':
        assert r.learner.samples == twin.learner.samples


# Configuration -------------------------------------------------------------------------------

@pytest.mark.parametrize('name, value', [
    ('mode', 'foo'), ('target_position_m', [0.0, 1.0]), ('dt_s', 0.0), ('dt_s', -1.0),
    ('kp', [1.0, 1.0, 1.0, 1.0]), ('ki', [0.1, 0.1, -0.1, 0.1, 0.1]),
    ('kd', [1.0, 1.0, float('nan'), 1.0, 1.0]), ('kp', [1e4, 1.0, 1.0, 1.0, 1.0]),
    ('k_exponent', 0.0), ('k_exponent', 11.0), ('integral_clip', -1.0), ('q_min', 2.0),
    ('q_min', float('inf')), ('heads', 0), ('heads', 3), ('embed_dim', 0), ('seed', -1),
    ('softmin_temperature', 0.0), ('single_pid_index', 5), ('single_pid_index', -1),
    ('learning_rate', 0.0), ('learned_discount', 1.0), ('learned_discount', -0.1),
    ('learned_horizon_steps', 0), ('learned_batch_size', 0), ('learned_buffer_size', 8),
    ('learned_update_every', 0), ('learned_grad_clip', 0.0), ('consensus_init', 1),
    ('attention_tokens', 'pid'), ('attention_focus', -1.0), ('attention_focus', float('nan')),
])
def test_bad_config_is_a_one_line_error_naming_the_field(name, value):
    with pytest.raises(ConfigError) as info:
        from_mapping(RewardConfig, {name: value})
    message = str(info.value)
    assert '\n' not in message and message.startswith(name) and 'invalid' in message
    with pytest.raises(ConfigError):
        MultiPidReward(dataclasses.replace(RewardConfig(), **{name: value}))


def test_mode_error_lists_the_modes():
    with pytest.raises(ConfigError, match="mode='foo' is invalid: expected one of env, "
                                          "single_pid, mean_pid, frozen, learned, softmin"):
        RewardConfig(mode='foo').validate()


def test_unknown_parameter_and_wrong_type_are_rejected():
    with pytest.raises(ConfigError, match='kpp is not a known parameter'):
        from_mapping(RewardConfig, {'kpp': [1.0] * 5})
    with pytest.raises(ConfigError, match='^heads='):
        from_mapping(RewardConfig, {'heads': 2.5})


def test_yaml_file_holds_the_defaults_and_documented_fields():
    values = load_ros_yaml(YAML, 'reward')
    assert set(values) == {f.name for f in dataclasses.fields(RewardConfig)}
    assert from_mapping(RewardConfig, values) == RewardConfig()
    assert all(f.metadata.get('doc') for f in dataclasses.fields(RewardConfig))


def test_describe_is_json_and_names_the_parameters():
    r = reward('learned')
    info = json.loads(json.dumps(r.describe()))
    assert info['mode'] == 'learned' and info['parameters']['kp'] == RewardConfig().kp
    assert 'return-to-go' in info['learned_objective']
    assert 'learned_objective' not in reward('softmin').describe()
