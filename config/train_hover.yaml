# quad-rl train --config config/train_hover.yaml : the shipped hover recipe (PPO over the
# composed ROS graph). Found by a sweep on the in-process env (same results over the graph:
# training is bit-identical across graph modes for a seed):
# - action_scale 0.15: enough collective authority for a fast z loop (0.05 left z overdamped);
# - action_history_steps 0: with no motor lag the state is Markov; 60 fewer inputs;
# - k_exponent 0.5: D = 2 - sqrt(e) keeps pulling inside 10 cm (k = 4 is flat there);
# - gamma 0.995 / gae_lambda 0.98: advantages that see the cost of slow convergence;
# - log_std_init -1.3: exploration that does not crash every episode in the first 0.5 s.
algo: ppo
seed: 0
# At most this many steps: training stops at the first evaluation (every 25 000 steps, in
# process on the 20 held-out starts) with no crash and a mean distance under 5 cm.
total_timesteps: 400000
eval_every_steps: 25000
stop_distance_m: 0.05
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
