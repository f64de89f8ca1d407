# quad-rl experiment attention_recipe : the recipe check. The shipped recipe's PPO
# hyperparameters (train_hover.yaml) were found by a sweep on the original reward D alone,
# which may favour D. This study reruns attention_k's three rewards (the original D, the mean
# of the five evaluators, the focused attention frozen) with the shipped task and k, Q clipped
# at 0, and PPO's hyperparameters tuned for none of them: stable-baselines3's defaults,
# written out. Its verdicts are attention_primary's claims under a recipe no reward chose.
name: attention_recipe
title: 'Recipe check: PPO with stable-baselines3 defaults (Q clipped at 0)'
base: train_hover.yaml
train:
  reward: {q_min: 0.0}
  hyperparameters:
    n_steps: 2048
    batch_size: 64
    gamma: 0.99
    gae_lambda: 0.95
    policy_kwargs: {log_std_init: 0.0}
attention_seed: run
axes:
  reward:
    - {name: original, label: original (D), train: {reward: {mode: env}}}
    - {name: mean, label: mean_pid, train: {reward: {mode: mean_pid}}}
    - {name: focused, label: focused attention (frozen),
       train: {reward: {mode: frozen, attention_tokens: pid_terms, attention_focus: 2.0}}}
evaluations:
  none: {}
# attention_primary's claims under the default recipe, each "a hovers closer than b".
contrasts:
  - {name: mean_vs_original, a: {reward: mean}, b: {reward: original}}
  - {name: focused_vs_original, a: {reward: focused}, b: {reward: original}}
  - {name: focused_vs_mean, a: {reward: focused}, b: {reward: mean}}
budgets:
  tiny: {steps: 256, seeds: 2, eval_episodes: 1, train: {n_envs: 1}}
  # As attention_primary's converged budget: in process, bit-identical to the graph for a seed.
  converged: {steps: 250000, seeds: 10, eval_episodes: 20, train: {graph: in-process}}
default_budget: converged
