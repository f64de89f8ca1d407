# quad-rl experiment fig4_single_pid : the paper's Fig. 4 (§6.1). PPO trained with the
# multi-PID self-attention reward against PPO trained with each of its five PID evaluators
# alone (gains in config/reward.yaml, same order of magnitude), evaluated on the same
# environment metric with no disturbance. Q is clipped at 0 for every variant (as printed,
# where every Q is negative ending the episode pays: the termination confound), and each
# run's attention is seeded by its own seed.
name: fig4_single_pid
title: 'Fig. 4: attention reward vs each single PID evaluator (PPO)'
base: train_hover.yaml
train: {reward: {q_min: 0.0}}
attention_seed: run
axes:
  reward:
    - {name: attention, label: attention (frozen), train: {reward: {mode: frozen}}}
    - {name: pid0, label: PID 0 balanced, train: {reward: {mode: single_pid, single_pid_index: 0}}}
    - {name: pid1, label: PID 1 stiff, train: {reward: {mode: single_pid, single_pid_index: 1}}}
    - {name: pid2, label: PID 2 offset-averse, train: {reward: {mode: single_pid, single_pid_index: 2}}}
    - {name: pid3, label: PID 3 damping, train: {reward: {mode: single_pid, single_pid_index: 3}}}
    - {name: pid4, label: PID 4 lenient, train: {reward: {mode: single_pid, single_pid_index: 4}}}
evaluations:
  none: {}
# The paper's claim (§6.1): the attention reward trains a policy that hovers closer than
# each single PID evaluator does (distance over the last 5 s, no disturbance).
contrasts:
  - {name: attention_vs_pid0, a: {reward: attention}, b: {reward: pid0}}
  - {name: attention_vs_pid1, a: {reward: attention}, b: {reward: pid1}}
  - {name: attention_vs_pid2, a: {reward: attention}, b: {reward: pid2}}
  - {name: attention_vs_pid3, a: {reward: attention}, b: {reward: pid3}}
  - {name: attention_vs_pid4, a: {reward: attention}, b: {reward: pid4}}
budgets:
  tiny: {steps: 256, seeds: 1, eval_episodes: 1, train: {n_envs: 1}}
  reduced: {steps: 50000, seeds: 5, eval_episodes: 10}
  # The paper's budget and where the shipped recipe has converged, 10 seeds each, in process
  # (bit-identical to the graph for a seed, and fastest).
  paper: {steps: 100000, seeds: 10, eval_episodes: 20, train: {graph: in-process}}
  converged: {steps: 250000, seeds: 10, eval_episodes: 20, train: {graph: in-process}}
default_budget: reduced
