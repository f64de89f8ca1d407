# quad-rl experiment fig13_wind : the paper's Fig. 13 (§6.3.3). A2C, SAC and PPO with the
# attention reward against the original algorithm (reward D), both trained under Gaussian
# noise as in §6.3, evaluated under no disturbance, Dryden turbulence (MIL-F-8785C, W20 15 kt
# with log-law shear and a 1 - cos gust) and random natural wind (ARMA), none of which they
# saw in training. The paper trains 1 M steps (budget paper). Q is clipped at 0 for every
# variant (as printed, where every Q is negative ending the episode pays: the termination
# confound), and each run's attention is seeded by its own seed.
name: fig13_wind
title: 'Fig. 13: A2C, SAC, PPO under Dryden turbulence and natural wind'
train: {reward: {q_min: 0.0}}
attention_seed: run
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
# The paper's claim (§6.3.3): under each disturbance, each algorithm with the attention
# reward stays closer to the target than the original algorithm.
contrasts:
  - {name: a2c_none, a: {algo: a2c, reward: attention}, b: {algo: a2c, reward: original},
     condition: none}
  - {name: a2c_dryden, a: {algo: a2c, reward: attention}, b: {algo: a2c, reward: original},
     condition: dryden}
  - {name: a2c_wind, a: {algo: a2c, reward: attention}, b: {algo: a2c, reward: original},
     condition: wind}
  - {name: sac_none, a: {algo: sac, reward: attention}, b: {algo: sac, reward: original},
     condition: none}
  - {name: sac_dryden, a: {algo: sac, reward: attention}, b: {algo: sac, reward: original},
     condition: dryden}
  - {name: sac_wind, a: {algo: sac, reward: attention}, b: {algo: sac, reward: original},
     condition: wind}
  - {name: ppo_none, a: {algo: ppo, reward: attention}, b: {algo: ppo, reward: original},
     condition: none}
  - {name: ppo_dryden, a: {algo: ppo, reward: attention}, b: {algo: ppo, reward: original},
     condition: dryden}
  - {name: ppo_wind, a: {algo: ppo, reward: attention}, b: {algo: ppo, reward: original},
     condition: wind}
budgets:
  tiny: {steps: 256, seeds: 1, eval_episodes: 1, train: {n_envs: 1}}
  reduced: {steps: 50000, seeds: 5, eval_episodes: 10}
  paper: {steps: 1000000, seeds: 5, eval_episodes: 20}
  # Where the shipped PPO recipe has converged, in process (bit-identical to the graph, and
  # fastest); run for PPO with --only algo=ppo (A2C's and SAC's recipes are not tuned).
  converged: {steps: 250000, seeds: 10, eval_episodes: 20, train: {graph: in-process}}
default_budget: reduced
