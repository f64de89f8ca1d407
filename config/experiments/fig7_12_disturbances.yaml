# quad-rl experiment fig7_12_disturbances : the paper's Figs. 7-12 (§6.3). A2C, SAC and PPO,
# each as four variants: the attention reward trained under Gaussian noise, the same without
# attention (the plain mean of the five PID evaluators), the attention reward trained with no
# disturbance, and the original algorithm (reward D, Gaussian noise); every trained policy is
# then evaluated under sine, square, random step and Gaussian noise (config/disturbance.yaml
# parameters). The paper trains 1 M steps (budget paper).
name: fig7_12_disturbances
title: 'Figs. 7-12: A2C, SAC, PPO ablations under four disturbances'
figure_by: algo
axes:
  algo:
    - {name: a2c, label: A2C, base: train_a2c.yaml}
    - {name: sac, label: SAC, base: train_sac.yaml}
    - {name: ppo, label: PPO, base: train_hover.yaml}
  variant:
    - name: attention
      label: attention, Gaussian
      train: {reward: {mode: frozen}, disturbance: {models: [gaussian]}}
    - name: no_attention
      label: mean PID, Gaussian
      train: {reward: {mode: mean_pid}, disturbance: {models: [gaussian]}}
    - name: attention_clean
      label: attention, no disturbance
      train: {reward: {mode: frozen}}
    - name: original
      label: original (D), Gaussian
      train: {reward: {mode: env}, disturbance: {models: [gaussian]}}
evaluations:
  sine: {models: [sine]}
  square: {models: [square]}
  random_step: {models: [random_step]}
  gaussian: {models: [gaussian]}
budgets:
  tiny: {steps: 256, seeds: 1, eval_episodes: 1, train: {n_envs: 1}}
  reduced: {steps: 30000, seeds: 5, eval_episodes: 10}
  paper: {steps: 1000000, seeds: 5, eval_episodes: 20}
default_budget: reduced
