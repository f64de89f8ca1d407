"""A learner for test_hosts.py to run on a namespace host: one lockstep env (graph external,
on_node_loss wait) over the node set of /quad_0 on another host. It steps 10 times, says
``stepping`` and waits for a line on stdin (the test takes the link down meanwhile), steps
until the episode ends, resets (which waits for the node set to answer again) and steps 20
more; then it prints what it saw as one JSON line, the observations and rewards of those 20
steps too."""

import json
import sys
import time

import numpy as np

from quad_rl.sim.hover_env import HoverTaskConfig
from quad_rl.processes import apply_ros_environment
from quad_rl.ros.lockstep_env import LockstepHoverEnv


def steps_until_done(env, rng, limit: int, record: list | None = None) -> dict:
    """Step with small random actions until the episode ends or ``limit`` steps; each step's
    observation and reward go to ``record`` when given."""
    for k in range(1, limit + 1):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-0.05, 0.05, 4))
        if record is not None:
            record.append([obs.tolist(), float(reward)])
        if terminated or truncated:
            break
    return {'steps': k, 'truncated': truncated, 'cut_short': info.get('cut_short')}


def main() -> None:
    apply_ros_environment()
    env = LockstepHoverEnv(HoverTaskConfig(episode_s=2.0), mode='external',
                           namespace='/quad_0', on_node_loss='wait', node_wait_s=20.0)
    rng = np.random.default_rng(0)
    try:
        env.reset(seed=1)
        steps_until_done(env, rng, 10)
        print('stepping', flush=True)
        sys.stdin.readline()
        start = time.time()
        lost = steps_until_done(env, rng, 30)
        lost['named_s'] = time.time() - start
        obs, _ = env.reset()
        record = [[obs.tolist(), None]]
        back = steps_until_done(env, rng, 20, record)
        back['record'] = record
    finally:
        env.close()
    print(json.dumps({'lost': lost, 'back': back}), flush=True)


if __name__ == '__main__':
    main()
