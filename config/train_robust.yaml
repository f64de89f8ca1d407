# quad-rl train --config config/train_robust.yaml : the first stage of the robust recipe (the
# next two: config/train_robust_randomized.yaml, each with --init-from the one before). The
# shipped hover recipe trained under Gaussian force noise (the disturbance node's gaussian
# model, sigma 0.03 N on each axis, as the paper trains), with the integral of the position
# error in the observation (task.error_integral_clip_m_s 1.0 m s: what the cascaded PID
# integrates), for 300 000 steps without the early stop (its evaluations fly under the same
# noise). Everything else is config/train_hover.yaml's. Why these and not the others tried
# (stronger noise, randomization from the start, other step counts), and the robustness
# table against the clean recipe and the PID: README, Robustness (quad-rl robustness).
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
