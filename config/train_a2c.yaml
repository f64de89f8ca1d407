# quad-rl train --config config/train_a2c.yaml : A2C on the hover task, with the task and
# reward of the PPO recipe (train_hover.yaml). Not swept: SB3's A2C defaults except gamma,
# gae_lambda and the initial exploration noise, taken from the PPO recipe, and n_steps 16
# (64 transitions per update with 4 envs).
algo: a2c
seed: 0
total_timesteps: 250000
graph: composed
n_envs: 4
normalize: true
checkpoint_every_steps: 50000
task:
  action_scale: 0.15
  action_history_steps: 0
reward:
  mode: env
  k_exponent: 0.5
hyperparameters:
  n_steps: 16
  gamma: 0.995
  gae_lambda: 0.98
  policy_kwargs:
    log_std_init: -1.3
