# quad-rl experiment attention_k : the k = 1 check. The shipped recipe (train_hover.yaml) uses
# D = 2 - e^0.5, which keeps pulling inside 10 cm; the paper prints D = 2 - e (k = 1), and D
# enters every evaluator's Q. This study reruns attention_primary's three rewards whose
# contrasts held or were closest (the original D, the mean of the five evaluators, the
# focused attention frozen) with the paper's k = 1, Q clipped at 0, and tests the same claims,
# so each verdict of attention_primary can be read at the paper's k as well.
name: attention_k
title: 'k = 1 check: D = 2 - e as the paper prints it (PPO, Q clipped at 0)'
base: train_hover.yaml
train: {reward: {k_exponent: 1.0, q_min: 0.0}}
attention_seed: run
axes:
  reward:
    - {name: original, label: original (D), train: {reward: {mode: env}}}
    - {name: mean, label: mean_pid, train: {reward: {mode: mean_pid}}}
    - {name: focused, label: focused attention (frozen),
       train: {reward: {mode: frozen, attention_tokens: pid_terms, attention_focus: 2.0}}}
evaluations:
  none: {}
# attention_primary's claims at k = 1, each "a hovers closer than b".
contrasts:
  - {name: mean_vs_original, a: {reward: mean}, b: {reward: original}}
  - {name: focused_vs_original, a: {reward: focused}, b: {reward: original}}
  - {name: focused_vs_mean, a: {reward: focused}, b: {reward: mean}}
budgets:
  tiny: {steps: 256, seeds: 2, eval_episodes: 1, train: {n_envs: 1}}
  # attention_primary's paper budget: in process, bit-identical to the graph for a seed.
  paper: {steps: 100000, seeds: 10, eval_episodes: 20, train: {graph: in-process}}
  converged: {steps: 250000, seeds: 10, eval_episodes: 20, train: {graph: in-process}}
default_budget: paper
