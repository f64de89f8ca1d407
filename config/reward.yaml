# Reward node parameters (quad_rl.control.reward.RewardConfig holds the same defaults; this file may
# only override them). Every reward, Q value and env_reward lies in [q_min, 2].
# /**/reward: the reward node in any namespace (rcl matches full node names: a bare
# `reward:` would reach /reward only).
/**/reward:
  ros__parameters:
    # env | single_pid | mean_pid | frozen | learned | softmin. frozen is the paper's
    # Algorithm 4 literally: seeded W_q, W_k, W_v that nothing ever updates.
    mode: frozen
    target_position_m: [0.0, 0.0, 1.0]
    dt_s: 0.03333333333333333
    # Five evaluators (the paper gives no gains). Scale: inside the hover envelope
    # (|x|,|y| <= 1.5 m, z <= 2 m) the error e is 0..~1.5 m, so Kp ~ 1 /m makes the P term
    # comparable to D = 2 - e. The motion term uses the per-step displacement, which at 30 Hz
    # and 0.3..1 m/s is 0.01..0.03 m, so Kd ~ 6 /m (= 0.2 s as a gain on speed) makes a
    # 1 m/s drift cost like 0.2 m of error. The integral of |e| only grows, so Ki ~ 0.1 /(m s)
    # with integral_clip 2 m s caps its share of the bracket at Ki*2 = 0.1..0.8. Each evaluator
    # emphasises one term by x2..x4 over the balanced one; per column the largest gain is at
    # most 8x the smallest (same order of magnitude):
    #   0 balanced         Kp 1.0  Ki 0.10  Kd  6
    #   1 position-stiff   Kp 2.0  Ki 0.10  Kd  6
    #   2 offset-averse    Kp 1.0  Ki 0.40  Kd  6
    #   3 damping-heavy    Kp 1.0  Ki 0.10  Kd 18
    #   4 lenient          Kp 0.5  Ki 0.05  Kd  3
    # Kd acts on displacement per step, so changing dt_s changes what these Kd values mean.
    kp: [1.0, 2.0, 1.0, 1.0, 0.5]
    ki: [0.1, 0.1, 0.4, 0.1, 0.05]
    kd: [6.0, 6.0, 6.0, 18.0, 3.0]
    # D = 2 - e^k: 1 as printed in the paper, 4 as gym-pybullet-drones.
    k_exponent: 1.0
    # Anti-windup, m s: roughly the integral of a good approach from 1 m away.
    integral_clip: 2.0
    # Lower clip of Q, D and the reward, so one bad step cannot dominate the critic's targets.
    # At rest, D reaches it at e = 12 m, the balanced Q at 3 m, the position-stiff Q at 1.6 m
    # (the envelope's edge), so Q still ranks states everywhere inside the envelope.
    q_min: -10.0
    heads: 4
    embed_dim: 16
    # What the attention's queries and keys see of each evaluator: q (its Q value alone, the
    # paper's literal reading, which leaves the weights near uniform wherever the Q values are
    # close) or pid_terms (its Q and its P, I and D terms). The values are its Q either way.
    attention_tokens: q
    # beta >= 0: start every head on the worst evaluators (logits -beta*Q_j; with q tokens
    # exactly softmin at temperature 1/beta); 0 keeps the seeded queries.
    attention_focus: 0.0
    seed: 0
    # Output projection solved so the reward is exactly sum_j w_j Q_j with w the attention
    # weights (a convex combination, bounded by the Q values); false: PyTorch init only.
    consensus_init: true
    # Q differences between evaluators are ~0.1..2, so 0.5 puts most weight on the worst.
    softmin_temperature: 0.5
    single_pid_index: 0
    # learned mode: Adam on MSE(attention output, normalised discounted return-to-go of D)
    # over a horizon of 30 steps (1 s); the discount 0.9 looks ~10 steps (1/3 s) ahead.
    learning_rate: 0.001
    learned_discount: 0.9
    learned_horizon_steps: 30
    learned_buffer_size: 2048
    learned_batch_size: 64
    learned_update_every: 32
    learned_grad_clip: 1.0
