# quad-rl train --config config/train_robust_randomized.yaml --init-from RUN : the second and
# third stages of the robust recipe (README, Robustness: the three commands). Each starts from
# RUN's final policy, optimizer and normalization statistics (stage 2 from the first stage,
# config/train_robust.yaml; stage 3 from stage 2) and trains 300 000 more steps under the
# same Gaussian noise on a randomized vehicle: each episode's mass x U[0.9, 1.1] and each
# rotor's kF and kM x U[0.95, 1.05], drawn from the reset's seed. Unequal rotors are a steady
# torque from the first step: trained from scratch under them PPO did not learn to hover in
# 600 000 steps, but a policy that already hovers learns to hold against them, and a mean
# wind asks for that kind of steady correction too.
algo: ppo
seed: 0
# All of these steps: the evaluations (every 25 000 steps, in process on the 20 held-out
# starts, under the training noise) are logged, never a reason to stop.
total_timesteps: 300000
eval_every_steps: 25000
stop_distance_m: 0.0
graph: composed
n_envs: 4
normalize: true
checkpoint_every_steps: 50000
# A simulator/disturbance/reward node that goes quiet mid-run (named in the log within 2 s):
# stop = checkpoint, stop the nodes, exit 3 naming it; wait = cut the episode short and wait
# node_wait_s for it to be restarted (same namespace and parameters), then go on from a fresh
# episode; restart = the same, restarting the node processes the run started (graph
# processes). step_timeout_s: a step with no answer for this long, s, probes the peers (a
# normal step takes ~1 ms; an exited child process is seen at once).
on_node_loss: stop
node_wait_s: 30.0
step_timeout_s: 1.5
task:
  action_scale: 0.15
  action_history_steps: 0
  error_integral_clip_m_s: 1.0
sim:
  mass_randomization: 0.1
  thrust_randomization: 0.05
reward:
  mode: env
  k_exponent: 0.5
hyperparameters:
  n_steps: 512
  batch_size: 256
  gamma: 0.995
  gae_lambda: 0.98
  policy_kwargs:
    log_std_init: -1.3
disturbance:
  models: [gaussian]
