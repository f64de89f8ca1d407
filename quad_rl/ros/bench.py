"""Control steps per second of the core, the in-process env and the ROS graph, as ratios to
the in-process env (same machine, same run)."""

from __future__ import annotations

import time

import numpy as np

from quad_rl.sim.physics import RPM_TO_RAD_S, QuadrotorSim, SimConfig


def _rate(fn, steps: int) -> float:
    start = time.perf_counter()
    fn(steps)
    return steps / (time.perf_counter() - start)


def bench_core(steps: int) -> float:
    sim = QuadrotorSim(SimConfig(initial_position_m=[0.0, 0.0, 1.0]))
    hover = np.full(4, sim.cfg.hover_rpm * RPM_TO_RAD_S)

    def run(n):
        for _ in range(n):
            sim.step(hover)
    return _rate(run, steps)


def bench_core_pid(steps: int) -> float:
    from quad_rl.sim.flight import fly
    from quad_rl.control.pid_control import CascadedPid, PidConfig
    sim = QuadrotorSim(SimConfig())
    pid = CascadedPid(PidConfig(), sim.cfg)
    return _rate(lambda n: fly(sim, pid, n, seed=0), steps)


def _hover_steps_rate(env, steps: int) -> float:
    """Steps/s of an env held at the hover action (no resets), closing it afterwards."""
    try:
        env.reset(seed=0)
        action = np.zeros(4, np.float32)

        def run(n):
            for _ in range(n):
                env.step(action)
        return _rate(run, steps)
    finally:
        env.close()


def bench_env(steps: int) -> float:
    from quad_rl.sim.hover_env import HoverEnv, HoverTaskConfig
    return _hover_steps_rate(HoverEnv(HoverTaskConfig(episode_s=1e6, start_radius_m=0.0)),
                             steps)


def bench_graph(steps: int, composed: bool) -> float:
    from quad_rl.ros.graph import fly_over_topics
    _, rate = fly_over_topics({}, {'episode_steps': steps}, composed=composed)
    return rate


def interleaved_medians(cases, rounds: int = 3) -> dict[str, tuple[float, list[float]]]:
    """Run each (name, case) once per round, round after round, so that a change in the
    machine's load hits every case alike; return each name's median steps/s and its per-round
    rates. A case is a no-argument callable returning steps/s; a NaN (a round that failed)
    is kept in the rates but left out of the median."""
    samples: dict[str, list[float]] = {name: [] for name, _ in cases}
    for _ in range(rounds):
        for name, case in cases:
            samples[name].append(float(case()))
    medians = {}
    for name, rates in samples.items():
        ok = [r for r in rates if not np.isnan(r)]
        medians[name] = (float(np.median(ok)) if ok else float('nan'), rates)
    return medians


def run_benchmarks(steps: int = 3000) -> dict[str, float]:
    """Print and return steps/s of each way of running a control step."""
    cases = [('(a) core simulator alone', lambda: bench_core(steps)),
             ('    core + PID in-process (the graph\'s twin)', lambda: bench_core_pid(steps)),
             ('(b) in-process hover env', lambda: bench_env(steps)),
             ('(c) controller <-> simulator, two processes', lambda: bench_graph(steps, False)),
             ('(d) controller <-> simulator, composed', lambda: bench_graph(steps, True))]
    rates = {}
    for name, case in cases:
        rates[name] = case()
    reference = rates['(b) in-process hover env']
    print(f'{"case":46s} {"steps/s":>9s} {"vs (b)":>7s}')
    for name, rate in rates.items():
        print(f'{name:46s} {rate:9.0f} {rate / reference:7.2f}')
    return rates


def bench_lockstep_env(steps: int, mode: str, peer_timeout_s: float = 10.0) -> float:
    """Env steps/s of the hover env over the graph (hover action, no resets); peer_timeout_s
    bounds the (untimed) wait for the graph's nodes to come up."""
    from quad_rl.sim.hover_env import HoverTaskConfig
    from quad_rl.processes import apply_ros_environment
    from quad_rl.ros.lockstep_env import LockstepHoverEnv
    apply_ros_environment()
    return _hover_steps_rate(LockstepHoverEnv(HoverTaskConfig(episode_s=1e6, start_radius_m=0.0),
                                              mode=mode, namespace='/bench',
                                              peer_timeout_s=peer_timeout_s), steps)
