# quad-rl experiment fig13_wind : the paper's Fig. 13 (§6.3.3). A2C, SAC and PPO with the
# attention reward against the original algorithm (reward D), both trained under Gaussian
# noise as in §6.3, evaluated under no disturbance, Dryden turbulence (MIL-F-8785C, W20 15 kt
# with log-law shear and a 1 - cos gust) and random natural wind (ARMA), none of which they
# saw in training. The paper trains 1 M steps (budget paper).
name: fig13_wind
title: 'Fig. 13: A2C, SAC, PPO under Dryden turbulence and natural wind'
figure_by: algo
axes:
  algo:
    - {name: a2c, label: A2C, base: train_a2c.yaml}
    - {name: sac, label: SAC, base: train_sac.yaml}
    - {name: ppo, label: PPO, base: train_hover.yaml}
  reward:
    - name: attention
      label: attention
      train: {reward: {mode: frozen}, disturbance: {models: [gaussian]}}
    - name: original
      label: original (D)
      train: {reward: {mode: env}, disturbance: {models: [gaussian]}}
evaluations:
  none: {}
  dryden: {models: [dryden]}
  wind: {models: [arma_wind]}
budgets:
  tiny: {steps: 256, seeds: 1, eval_episodes: 1, train: {n_envs: 1}}
  reduced: {steps: 50000, seeds: 5, eval_episodes: 10}
  paper: {steps: 1000000, seeds: 5, eval_episodes: 20}
default_budget: reduced
