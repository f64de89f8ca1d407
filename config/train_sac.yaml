# quad-rl train --config config/train_sac.yaml : SAC on the hover task, with the task and
# reward of the PPO recipe (train_hover.yaml). Not swept: SB3's SAC defaults except
# - gamma 0.995, as PPO's (the cost of slow convergence is seen 200 steps ahead);
# - learning_starts 2000: a first buffer of a few hundred random episodes' starts;
# - with 4 envs one gradient step per vector step (4 transitions): a quarter of SB3's default
#   update rate, which keeps SAC's cost per environment step near PPO's on 1 core.
algo: sac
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
  gamma: 0.995
  learning_starts: 2000
  batch_size: 256
  train_freq: 1
  gradient_steps: 1
