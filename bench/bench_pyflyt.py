"""Benchmark against a peer: env steps/s of PyFlyt's QuadX-Hover gymnasium env beside quad_rl's
hover env in process, over the composed graph and over processes, all in one run, as ratios to
quad_rl's in-process env.

``python bench/bench_pyflyt.py [--steps 3000] [--rounds 3]`` after ``source tools/setup.sh``.
PyFlyt declares numpy<2, which the pinned numpy 2.4.6 does not meet, so ``pip install -r``
cannot take it: tools/setup.sh installs it with ``pip install --no-deps PyFlyt==0.29.0``
(its dependencies are pinned in requirements.txt).

Rates: quad_rl steps 240 Hz physics at 30 Hz control (8 physics steps per env step, the
action sets the rotor speeds). PyFlyt's Aviary steps 240 Hz physics under a 120 Hz inner
controller (flight mode 0: the action is body rates and thrust); QuadX-Hover's agent_hz
defaults to 40 (6 physics steps per env step) and must divide 120, so agent_hz=30 gives the
same 8 physics steps per env step as quad_rl. Every env is held near hover without resets
(quad_rl: the zero action at the target; PyFlyt: a small altitude hold on thrust), and a
reset on termination, were one to happen, is timed and counted.
"""

import argparse
import contextlib
import os
import sys
import time

import numpy as np

from quad_rl.ros.bench import bench_env, bench_graph, bench_lockstep_env, interleaved_medians

PYFLYT_ENV_ID = 'PyFlyt/QuadX-Hover-v4'
PYFLYT_DEFAULT_AGENT_HZ = 40      # QuadXHoverEnv's default
PYFLYT_PHYSICS_HZ = 240           # Aviary's default
QUAD_RL_CTRL_HZ, QUAD_RL_PHYSICS_HZ = 30, 240
# The graph's nodes take seconds to start on a loaded 2-core machine; the wait is not timed.
GRAPH_PEER_TIMEOUT_S = 60.0
# Thrust (mode 0, in [0, 0.8]) that about balances the default cf2x drone, and the gains of a
# small altitude hold around it, so that the PyFlyt env stays aloft for the whole run.
PYFLYT_HOVER_THRUST, PYFLYT_KP_Z, PYFLYT_KD_Z = 0.30, 0.1, 0.1


@contextlib.contextmanager
def _quiet_stdout():
    """Silence the C-level stdout (pybullet prints a line on every connect)."""
    sys.stdout.flush()
    saved, devnull = os.dup(1), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def make_pyflyt_env(agent_hz: int):
    import gymnasium as gym
    import PyFlyt.gym_envs  # noqa: F401 (registers the PyFlyt/ envs)
    # No truncation inside the run: the time limit is far beyond any --steps used here.
    # No env checker: it only warns about PyFlyt sharing its info dict between steps.
    return gym.make(PYFLYT_ENV_ID, agent_hz=agent_hz, max_duration_seconds=1e6,
                    disable_env_checker=True)


def _hover_action(obs: np.ndarray) -> np.ndarray:
    """Rates zero, thrust from an altitude hold on (z, vz) of the quaternion observation."""
    z, vz = obs[12], obs[9]
    thrust = PYFLYT_HOVER_THRUST + PYFLYT_KP_Z * (1.0 - z) - PYFLYT_KD_Z * vz
    return np.array([0.0, 0.0, 0.0, min(max(thrust, 0.0), 0.8)])


def bench_pyflyt(steps: int, agent_hz: int, resets: list) -> float:
    """Env steps/s of PyFlyt QuadX-Hover held near hover; the resets it needed (reset on
    termination or truncation, timed) are appended to ``resets``."""
    with _quiet_stdout():
        env = make_pyflyt_env(agent_hz)
        obs, _ = env.reset(seed=0)
    try:
        n_resets = 0
        start = time.perf_counter()
        for _ in range(steps):
            obs, _, terminated, truncated, _ = env.step(_hover_action(obs))
            if terminated or truncated:
                n_resets += 1
                with _quiet_stdout():
                    obs, _ = env.reset()
        rate = steps / (time.perf_counter() - start)
    finally:
        env.close()
    resets.append(n_resets)
    return rate


def _tolerant(name: str, case):
    """The case, returning NaN (and saying why on stderr) where a round fails, so that one
    failed round (say, a graph's nodes slow to come up on a loaded machine) spoils no others."""
    def run() -> float:
        try:
            return case()
        except Exception as err:  # noqa: BLE001 (any failure is reported and skipped)
            print(f'[bench_pyflyt] {name}: round failed: {type(err).__name__}: {err}',
                  file=sys.stderr)
            return float('nan')
    return run


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--steps', type=int, default=3000, help='env steps per case per round')
    parser.add_argument('--rounds', type=int, default=3, help='rounds; the median is reported')
    args = parser.parse_args(argv)
    steps, load_before = args.steps, _loadavg()

    try:
        with _quiet_stdout():
            make_pyflyt_env(PYFLYT_DEFAULT_AGENT_HZ).close()
    except ImportError as err:
        print(f'PyFlyt is not installed ({err}); pip install --no-deps PyFlyt==0.29.0',
              file=sys.stderr)
        return 2
    pyflyt_resets = {hz: [] for hz in (PYFLYT_DEFAULT_AGENT_HZ, QUAD_RL_CTRL_HZ)}
    for hz in pyflyt_resets:   # warm-up: numba compiles PyFlyt's PIDs on first use
        bench_pyflyt(30, hz, [])

    ref = 'quad_rl HoverEnv, in-process'
    rows = [  # name, control Hz, physics Hz, case
        (ref, QUAD_RL_CTRL_HZ, QUAD_RL_PHYSICS_HZ, lambda: bench_env(steps)),
        ('quad_rl HoverEnv over the graph, composed', QUAD_RL_CTRL_HZ, QUAD_RL_PHYSICS_HZ,
         lambda: bench_lockstep_env(steps, 'composed', GRAPH_PEER_TIMEOUT_S)),
        ('quad_rl HoverEnv over the graph, processes', QUAD_RL_CTRL_HZ, QUAD_RL_PHYSICS_HZ,
         lambda: bench_lockstep_env(steps, 'processes', GRAPH_PEER_TIMEOUT_S)),
        ('quad_rl PID <-> simulator, composed (no env)', QUAD_RL_CTRL_HZ, QUAD_RL_PHYSICS_HZ,
         lambda: bench_graph(steps, True)),
        ('quad_rl PID <-> simulator, processes (no env)', QUAD_RL_CTRL_HZ, QUAD_RL_PHYSICS_HZ,
         lambda: bench_graph(steps, False)),
        (f'PyFlyt {PYFLYT_ENV_ID}, agent_hz={PYFLYT_DEFAULT_AGENT_HZ} (default)',
         PYFLYT_DEFAULT_AGENT_HZ, PYFLYT_PHYSICS_HZ,
         lambda: bench_pyflyt(steps, PYFLYT_DEFAULT_AGENT_HZ,
                              pyflyt_resets[PYFLYT_DEFAULT_AGENT_HZ])),
        (f'PyFlyt {PYFLYT_ENV_ID}, agent_hz={QUAD_RL_CTRL_HZ} (matched)',
         QUAD_RL_CTRL_HZ, PYFLYT_PHYSICS_HZ,
         lambda: bench_pyflyt(steps, QUAD_RL_CTRL_HZ, pyflyt_resets[QUAD_RL_CTRL_HZ])),
    ]
    results = interleaved_medians([(name, _tolerant(name, case)) for name, _, _, case in rows],
                                  args.rounds)

    reference = results[ref][0]
    width = max(len(name) for name, *_ in rows)
    print(f'\n{steps} steps per case, {args.rounds} interleaved rounds, median '
          f'(load average before: {load_before})')
    print(f'{"case":{width}s} {"ctrl Hz":>7s} {"phys Hz":>7s} {"steps/s":>8s} '
          f'{"min-max":>11s} {"vs in-proc":>10s}')
    for name, ctrl_hz, phys_hz, _ in rows:
        median, rates = results[name]
        ok = [r for r in rates if not np.isnan(r)]
        spread = f'{min(ok):.0f}-{max(ok):.0f}' if ok else 'failed'
        if len(ok) < len(rates):
            spread += f' ({len(rates) - len(ok)} failed)'
        print(f'{name:{width}s} {ctrl_hz:7d} {phys_hz:7d} {median:8.0f} {spread:>11s} '
              f'{median / reference:10.2f}')
    print('PyFlyt resets during the timed steps (per round): '
          + ', '.join(f'agent_hz={hz}: {r}' for hz, r in pyflyt_resets.items()))
    print(f'load average after: {_loadavg()}')
    return 0


def _loadavg() -> str:
    try:
        with open('/proc/loadavg') as f:
            return ' '.join(f.read().split()[:3])
    except OSError:
        return 'n/a'


if __name__ == '__main__':
    sys.exit(main())
