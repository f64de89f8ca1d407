# quad-rl experiment fig7_12_disturbances : the paper's Figs. 7-12 (§6.3). A2C, SAC and PPO,
# each as four variants: the attention reward trained under Gaussian noise, the same without
# attention (the plain mean of the five PID evaluators), the attention reward trained with no
# disturbance, and the original algorithm (reward D, Gaussian noise); every trained policy is
# then evaluated under sine, square, random step and Gaussian noise (config/disturbance.yaml
# parameters). The paper trains 1 M steps (budget paper). Q is clipped at 0 for every
# variant (as printed, where every Q is negative ending the episode pays: the termination
# confound), and each run's attention is seeded by its own seed.
name: fig7_12_disturbances
title: 'Figs. 7-12: A2C, SAC, PPO ablations under four disturbances'
train: {reward: {q_min: 0.0}}
attention_seed: run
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
# The paper's claim (§6.3): under each disturbance, each algorithm with the attention
# reward stays closer to the target than the original algorithm.
contrasts:
  - {name: a2c_sine, a: {algo: a2c, variant: attention}, b: {algo: a2c, variant: original},
     condition: sine}
  - {name: a2c_square, a: {algo: a2c, variant: attention}, b: {algo: a2c, variant: original},
     condition: square}
  - {name: a2c_random_step, a: {algo: a2c, variant: attention}, b: {algo: a2c, variant: original},
     condition: random_step}
  - {name: a2c_gaussian, a: {algo: a2c, variant: attention}, b: {algo: a2c, variant: original},
     condition: gaussian}
  - {name: sac_sine, a: {algo: sac, variant: attention}, b: {algo: sac, variant: original},
     condition: sine}
  - {name: sac_square, a: {algo: sac, variant: attention}, b: {algo: sac, variant: original},
     condition: square}
  - {name: sac_random_step, a: {algo: sac, variant: attention}, b: {algo: sac, variant: original},
     condition: random_step}
  - {name: sac_gaussian, a: {algo: sac, variant: attention}, b: {algo: sac, variant: original},
     condition: gaussian}
  - {name: ppo_sine, a: {algo: ppo, variant: attention}, b: {algo: ppo, variant: original},
     condition: sine}
  - {name: ppo_square, a: {algo: ppo, variant: attention}, b: {algo: ppo, variant: original},
     condition: square}
  - {name: ppo_random_step, a: {algo: ppo, variant: attention}, b: {algo: ppo, variant: original},
     condition: random_step}
  - {name: ppo_gaussian, a: {algo: ppo, variant: attention}, b: {algo: ppo, variant: original},
     condition: gaussian}
budgets:
  tiny: {steps: 256, seeds: 1, eval_episodes: 1, train: {n_envs: 1}}
  reduced: {steps: 30000, seeds: 5, eval_episodes: 10}
  paper: {steps: 1000000, seeds: 5, eval_episodes: 20}
  # Where the shipped PPO recipe has converged, in process (bit-identical to the graph, and
  # fastest); run for PPO with --only algo=ppo (A2C's and SAC's recipes are not tuned).
  converged: {steps: 250000, seeds: 10, eval_episodes: 20, train: {graph: in-process}}
default_budget: reduced
