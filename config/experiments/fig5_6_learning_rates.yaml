# quad-rl experiment fig5_6_learning_rates : the paper's Figs. 5-6 (§6.2). PPO with the
# original reward (D only) and with the multi-PID self-attention reward, at learning rates
# 1e-4, 2e-4 and 5e-4; the paper trains 100 k steps (budget paper). Q is clipped at 0 for
# both rewards (as printed, where every Q is negative ending the episode pays: the
# termination confound), and each run's attention is seeded by its own seed.
name: fig5_6_learning_rates
title: 'Figs. 5-6: PPO, original vs attention reward, three learning rates'
base: train_hover.yaml
train: {reward: {q_min: 0.0}}
attention_seed: run
figure_by: lr
axes:
  reward:
    - {name: original, label: original (D), train: {reward: {mode: env}}}
    - {name: attention, label: attention (frozen), train: {reward: {mode: frozen}}}
  lr:
    - {name: lr1e-4, label: lr 1e-4, train: {hyperparameters: {learning_rate: 1.0e-4}}}
    - {name: lr2e-4, label: lr 2e-4, train: {hyperparameters: {learning_rate: 2.0e-4}}}
    - {name: lr5e-4, label: lr 5e-4, train: {hyperparameters: {learning_rate: 5.0e-4}}}
evaluations:
  none: {}
# The paper's claim (§6.2): at each learning rate the attention reward trains a policy
# that hovers closer than the original reward does.
contrasts:
  - {name: attention_vs_original_lr1e-4, a: {reward: attention, lr: lr1e-4},
     b: {reward: original, lr: lr1e-4}}
  - {name: attention_vs_original_lr2e-4, a: {reward: attention, lr: lr2e-4},
     b: {reward: original, lr: lr2e-4}}
  - {name: attention_vs_original_lr5e-4, a: {reward: attention, lr: lr5e-4},
     b: {reward: original, lr: lr5e-4}}
budgets:
  tiny: {steps: 256, seeds: 1, eval_episodes: 1, train: {n_envs: 1}}
  reduced: {steps: 50000, seeds: 5, eval_episodes: 10}
  # The paper's budget, 10 seeds, in process (bit-identical to the graph for a seed, and
  # fastest).
  paper: {steps: 100000, seeds: 10, eval_episodes: 20, train: {graph: in-process}}
default_budget: reduced
