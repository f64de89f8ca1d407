# quad-rl train --config config/train_hover.yaml : the shipped hover recipe.
algo: ppo
seed: 0
total_timesteps: 100000
graph: composed
n_envs: 1
normalize: true
checkpoint_every_steps: 25000
reward:
  mode: env
hyperparameters:
  learning_rate: 0.0003
  n_steps: 2048
  batch_size: 64
  gamma: 0.99
