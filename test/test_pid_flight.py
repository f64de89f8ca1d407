"""The cascaded PID controller flying the in-process simulator."""

import numpy as np

from quad_rl.sim.flight import fly
from quad_rl.sim.physics import QuadrotorSim, SimConfig
from quad_rl.control.pid_control import CascadedPid, PidConfig


def test_pid_takes_off_to_the_target_and_holds_it():
    sim = QuadrotorSim(SimConfig())
    pid = CascadedPid(PidConfig(target_position_m=[0.0, 0.0, 1.0]), sim.cfg)
    positions = fly(sim, pid, steps=240, seed=0)
    error = np.linalg.norm(positions - [0.0, 0.0, 1.0], axis=1)
    assert error[0] > 0.89
    assert np.all(error[90:] < 0.02)


def test_pid_recovers_from_a_lateral_offset_and_tilt():
    sim = QuadrotorSim(SimConfig(initial_position_m=[0.3, -0.2, 0.8]))
    pid = CascadedPid(PidConfig(), sim.cfg)
    positions = fly(sim, pid, steps=240, seed=0, rpy_rad=[0.1, -0.1, 0.2])
    assert np.linalg.norm(positions[-1] - [0.0, 0.0, 1.0]) < 0.05


def test_same_seed_same_flight():
    def flight(seed):
        cfg = SimConfig(initial_position_m=[0.0, 0.0, 1.0], initial_position_noise_m=0.2)
        return fly(QuadrotorSim(cfg), CascadedPid(PidConfig()), steps=60, seed=seed)
    assert np.array_equal(flight(3), flight(3))
    assert not np.array_equal(flight(3), flight(4))
