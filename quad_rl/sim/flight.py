"""In-process flight: the core simulator and a controller wired directly, with no ROS. The
reference that the ROS graph must reproduce step for step."""

from __future__ import annotations

import numpy as np

from quad_rl.sim.physics import QuadrotorSim, QuadState


def fly(sim: QuadrotorSim, controller, steps: int, seed: int | None = None,
        **initial) -> np.ndarray:
    """Reset ``sim`` and ``controller``, fly ``steps`` control periods, and return the
    positions, (steps + 1, 3) in m, the initial one first."""
    controller.reset()
    state: QuadState = sim.reset(seed=seed, **initial)
    positions = [state.position_m]
    for _ in range(steps):
        state = sim.step(controller.compute(state))
        positions.append(state.position_m)
    return np.array(positions)
