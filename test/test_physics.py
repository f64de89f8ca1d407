"""The simulator core against the physics it models (docs/design.md §8)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quad_rl.config import ConfigError
from quad_rl.sim.physics import (RPM_TO_RAD_S, YAW_SIGNS, QuadrotorSim, SimConfig, drag_force_n,
                                 ground_effect_gain, hover_rpm_at, p, rotor_thrust_n)


def make_sim(**overrides) -> QuadrotorSim:
    return QuadrotorSim(SimConfig(**overrides))


def step_rpm(sim: QuadrotorSim, rpm):
    """Step with rotor speeds given in rpm (the constants' unit); the sim takes rad/s."""
    return sim.step(np.asarray(rpm, float) * RPM_TO_RAD_S)


def test_cf2x_constants_give_the_known_hover_and_max_rpm():
    cfg = SimConfig()
    assert cfg.hover_rpm == pytest.approx(14468, abs=1)
    assert cfg.max_rpm == pytest.approx(21703, abs=1)


def test_hover_rpm_holds_altitude_within_a_millimetre_for_one_second():
    cfg = SimConfig(initial_position_m=[0.0, 0.0, 1.0])
    sim = QuadrotorSim(cfg)
    rpm = hover_rpm_at(1.0, cfg)
    for _ in range(cfg.ctrl_freq_hz):
        state = step_rpm(sim, [rpm] * 4)
    assert abs(state.position_m[2] - 1.0) < 1e-3
    assert np.allclose(state.position_m[:2], 0.0, atol=1e-9)


def test_hover_needs_the_ground_effect_term_to_hold_still_at_one_metre():
    # Without it (plain mg/4kF) the 0.04 % of extra thrust at 1 m would be measurable.
    cfg = SimConfig(initial_position_m=[0.0, 0.0, 1.0])
    assert hover_rpm_at(1.0, cfg) < cfg.hover_rpm
    assert hover_rpm_at(1.0, SimConfig(ground_effect=False)) == cfg.hover_rpm


def test_free_fall_with_rotors_off_matches_g():
    cfg = SimConfig(initial_position_m=[0.0, 0.0, 20.0])
    sim = QuadrotorSim(cfg)
    steps = cfg.ctrl_freq_hz
    for _ in range(steps):
        state = step_rpm(sim, [0.0] * 4)
    t = steps * cfg.ctrl_dt_s
    dt = 1.0 / cfg.pyb_freq_hz
    n = steps * cfg.substeps
    assert state.velocity_mps[2] == pytest.approx(-cfg.gravity_mps2 * t, rel=1e-9)
    # PyBullet integrates semi-implicitly: z drops g dt^2 n (n + 1) / 2 after n steps,
    # which is g t^2 / 2 up to g t dt / 2.
    assert state.position_m[2] == pytest.approx(20.0 - cfg.gravity_mps2 * dt ** 2 * n * (n + 1)
                                                / 2, abs=1e-9)
    assert abs(state.position_m[2] - (20.0 - 0.5 * cfg.gravity_mps2 * t ** 2)) <= (
        cfg.gravity_mps2 * t * dt)


def test_yaw_torque_imbalance_spins_the_right_way():
    cfg = SimConfig(initial_position_m=[0.0, 0.0, 1.0])
    sim = QuadrotorSim(cfg)
    hover = hover_rpm_at(1.0, cfg)
    # Rotors 1 and 3 push the body counter-clockwise (seen from above): speeding them up and
    # slowing 0 and 2 at equal total thrust must give a positive yaw rate, about z only.
    delta = 0.05 * hover
    up, down = math.sqrt(hover ** 2 + delta ** 2), math.sqrt(hover ** 2 - delta ** 2)
    for _ in range(10):
        state = step_rpm(sim, [down, up, down, up])
    assert state.angular_velocity_rad_s[2] > 0.1
    assert np.all(np.abs(state.angular_velocity_rad_s[:2]) < 1e-6)
    yaw_torque = 2 * cfg.km * (up ** 2 - down ** 2)
    expected_rate = yaw_torque / cfg.izz_kg_m2 * 10 * cfg.ctrl_dt_s
    assert state.angular_velocity_rad_s[2] == pytest.approx(expected_rate, rel=1e-3)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def test_drag_opposes_airspeed_and_vanishes_without_it():
    cfg = SimConfig()
    rpm = np.full(4, cfg.hover_rpm)
    rng = np.random.default_rng(0)
    for _ in range(20):
        rotation = random_rotation(rng)
        airspeed = rng.normal(size=3)
        force = drag_force_n(rotation, rpm, airspeed, cfg.kd_xy, cfg.kd_z)
        assert force @ airspeed < 0
        assert np.allclose(drag_force_n(rotation, rpm, np.zeros(3), cfg.kd_xy, cfg.kd_z), 0.0)
    # Level flight along body x: kD_xy times the summed rotor speed in rad/s.
    force = drag_force_n(np.eye(3), rpm, np.array([1.0, 0, 0]), cfg.kd_xy, cfg.kd_z)
    assert force[0] == pytest.approx(-cfg.kd_xy * 4 * cfg.hover_rpm * 2 * math.pi / 60)


def test_drag_uses_kd_z_along_body_z_and_kd_xy_across_it():
    kd_xy, kd_z = 2e-7, 7e-7
    rpm = np.array([14000.0, 15000.0, 13000.0, 14500.0])
    omega_sum = rpm.sum() * 2 * math.pi / 60
    rng = np.random.default_rng(1)
    for rotation in [np.eye(3)] + [random_rotation(rng) for _ in range(5)]:
        # Airspeed along one body axis: drag along that axis with that axis' coefficient.
        for axis, kd in zip(range(3), (kd_xy, kd_xy, kd_z)):
            airspeed = 1.7 * rotation[:, axis]
            np.testing.assert_allclose(drag_force_n(rotation, rpm, airspeed, kd_xy, kd_z),
                                       -kd * omega_sum * airspeed, rtol=1e-12, atol=1e-18)
        airspeed = rotation @ [0.6, -0.9, 1.3]  # along every body axis at once
        expected = -rotation @ np.diag([kd_xy, kd_xy, kd_z]) @ rotation.T @ airspeed * omega_sum
        np.testing.assert_allclose(drag_force_n(rotation, rpm, airspeed, kd_xy, kd_z), expected,
                                   rtol=1e-12, atol=1e-18)


@pytest.mark.parametrize('wind', [[0.8, 0.0, 0.0], [0.0, -0.8, 0.0], [0.0, 0.0, 0.8]])
def test_wind_along_each_axis_accelerates_a_level_body_with_that_axis_drag(wind):
    # Level, without ground effect, at hover rpm: thrust cancels gravity exactly and drag is
    # the only force, kd * sum(omega) * (wind - v); PyBullet updates v by F/m dt per substep.
    cfg = SimConfig(initial_position_m=[0.0, 0.0, 1.0], ground_effect=False,
                    kd_xy=2e-7, kd_z=7e-7)
    sim = QuadrotorSim(cfg)
    sim.set_disturbance(wind_mps=wind)
    state = step_rpm(sim, [cfg.hover_rpm] * 4)
    wind = np.array(wind)
    kd = cfg.kd_z if wind[2] else cfg.kd_xy
    rate = kd * 4 * cfg.hover_rpm * RPM_TO_RAD_S / cfg.mass_kg / cfg.pyb_freq_hz
    v = np.zeros(3)
    for _ in range(cfg.substeps):
        v = v + rate * (wind - v)
    np.testing.assert_allclose(state.velocity_mps, v, rtol=1e-9, atol=1e-12)


def test_drag_in_the_simulator_uses_airspeed_so_wind_pushes_a_body_at_rest():
    cfg = SimConfig(initial_position_m=[0.0, 0.0, 1.0])
    sim = QuadrotorSim(cfg)
    sim.set_disturbance(wind_mps=[2.0, 0.0, 0.0])
    state = step_rpm(sim, [hover_rpm_at(1.0, cfg)] * 4)
    assert state.velocity_mps[0] > 0
    calm = step_rpm(make_sim(initial_position_m=[0.0, 0.0, 1.0]),
                    [hover_rpm_at(1.0, cfg)] * 4)
    assert calm.velocity_mps[0] == 0.0


def test_ground_effect_raises_thrust_near_the_ground_and_not_at_one_metre():
    cfg = SimConfig()
    near = ground_effect_gain(np.array([0.05]), cfg)[0]
    far = ground_effect_gain(np.array([1.0]), cfg)[0]
    assert near > 0.1
    assert far < 1e-3
    # Below the clip height the gain stops growing.
    assert ground_effect_gain(np.array([0.001]), cfg)[0] == pytest.approx(
        ground_effect_gain(np.array([cfg.ground_effect_min_height_m]), cfg)[0])
    # In the simulator: same rotor speed, more upward acceleration near the floor.
    low = step_rpm(make_sim(initial_position_m=[0.0, 0.0, 0.05]), [cfg.hover_rpm] * 4)
    low_off = step_rpm(make_sim(initial_position_m=[0.0, 0.0, 0.05],
                       ground_effect=False), [cfg.hover_rpm] * 4)
    expected = ground_effect_gain(np.array([0.05]), cfg)[0] * cfg.gravity_mps2 * cfg.ctrl_dt_s
    assert low_off.velocity_mps[2] == pytest.approx(0.0, abs=1e-12)
    assert low.velocity_mps[2] == pytest.approx(expected, rel=0.02)


def test_ground_effect_lifts_only_while_the_rotors_face_the_floor():
    cfg = SimConfig()
    rpm, height = np.full(4, cfg.hover_rpm), np.full(4, 0.05)
    plain = cfg.kf * rpm ** 2
    lifted = plain * (1.0 + ground_effect_gain(height, cfg))
    for axis in range(2):
        for tilt_deg in (0, 30, 80, 100, 150, 180):
            rpy = np.zeros(3)
            rpy[axis] = math.radians(tilt_deg)
            quaternion = p.getQuaternionFromEuler(rpy.tolist())
            expected = lifted if tilt_deg < 90 else plain
            np.testing.assert_array_equal(rotor_thrust_n(rpm, height, quaternion, cfg), expected)
            assert np.array_equal(
                rotor_thrust_n(rpm, height, quaternion, SimConfig(ground_effect=False)), plain)


def test_an_inverted_vehicle_near_the_floor_gets_no_ground_effect():
    # Upside down 8 cm up at hover rpm, without drag, thrust pushes down: it falls at 2 g,
    # with or without the ground effect; upright at that height the ground effect lifts it.
    falls = []
    for ground_effect in (True, False):
        sim = make_sim(initial_position_m=[0.0, 0.0, 0.08], ground_effect=ground_effect,
                       drag=False)
        sim.reset(position_m=[0.0, 0.0, 0.08], rpy_rad=[math.pi, 0.0, 0.0])
        falls.append(step_rpm(sim, [sim.cfg.hover_rpm] * 4).velocity_mps)
    cfg = SimConfig()
    assert np.array_equal(falls[0], falls[1])
    assert falls[0][2] == pytest.approx(-2 * cfg.gravity_mps2 * cfg.ctrl_dt_s, rel=1e-9)
    upright = step_rpm(make_sim(initial_position_m=[0.0, 0.0, 0.08]), [cfg.hover_rpm] * 4)
    assert upright.velocity_mps[2] > 1e-3


def test_constant_world_force_accelerates_the_body_at_f_over_m():
    cfg = SimConfig(initial_position_m=[0.0, 0.0, 1.0], drag=False)
    sim = QuadrotorSim(cfg)
    sim.set_disturbance(force_n=[0.01, 0.0, 0.0])
    rpm = hover_rpm_at(1.0, cfg)
    for _ in range(cfg.ctrl_freq_hz):
        state = step_rpm(sim, [rpm] * 4)
    assert state.velocity_mps[0] == pytest.approx(0.01 / cfg.mass_kg * 1.0, rel=1e-6)
    assert np.allclose(state.angular_velocity_rad_s, 0.0, atol=1e-9)


def test_motor_lag_follows_a_first_order_step_response():
    tau = 0.05
    cfg = SimConfig(initial_position_m=[0.0, 0.0, 1.0], motor_time_constant_s=tau)
    sim = QuadrotorSim(cfg)
    start, target = cfg.hover_rpm, cfg.hover_rpm * 1.1
    state = step_rpm(sim, [target] * 4)
    expected = target + (start - target) * math.exp(-cfg.ctrl_dt_s / tau)
    assert state.rotor_rpm == pytest.approx(np.full(4, expected), rel=1e-12)


def test_reset_with_a_seed_is_reproducible_and_random_across_seeds():
    cfg = SimConfig(initial_position_m=[0.0, 0.0, 1.0], initial_position_noise_m=0.3,
                    initial_rpy_noise_rad=0.1)
    sim = QuadrotorSim(cfg)
    a = sim.reset(seed=7).position_m
    b = sim.reset(seed=7).position_m
    c = sim.reset(seed=8).position_m
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.all(np.abs(a - [0.0, 0.0, 1.0]) <= 0.3)


def test_a_randomized_mass_falls_or_climbs_at_hover_rpm_as_its_weight_says():
    # Thrust at the nominal hover rpm is the nominal weight m0 g, so a vehicle of mass m
    # accelerates at g (m0 / m - 1); each seed gives its own mass within +-20 %, the same again.
    cfg = SimConfig(initial_position_m=[0.0, 0.0, 5.0], ground_effect=False, drag=False,
                    mass_randomization=0.2)
    sim = QuadrotorSim(cfg)
    masses = []
    for seed in (1, 2, 3, 1):
        sim.reset(seed=seed)
        masses.append(sim.mass_kg)
        for _ in range(cfg.ctrl_freq_hz):
            state = step_rpm(sim, [cfg.hover_rpm] * 4)
        assert state.velocity_mps[2] == pytest.approx(
            cfg.gravity_mps2 * (cfg.mass_kg / sim.mass_kg - 1.0) * 1.0, rel=1e-6, abs=1e-12)
    assert masses[0] == masses[3] and len(set(masses)) == 3
    assert all(abs(m / cfg.mass_kg - 1.0) <= 0.2 for m in masses)


def test_unequal_rotors_lift_and_yaw_as_their_own_constants_say():
    # Over one substep from rest the vertical and yaw accelerations are those of each rotor's
    # own kf and km: g (mean factor - 1) and sum(sign_i km f_i rpm^2) / Izz.
    cfg = SimConfig(initial_position_m=[0.0, 0.0, 5.0], ground_effect=False, drag=False,
                    pyb_freq_hz=30, thrust_randomization=0.1)
    sim = QuadrotorSim(cfg)
    sim.reset(seed=4)
    f = sim.rotor_scale
    assert not np.allclose(f, 1.0) and np.all(np.abs(f - 1.0) <= 0.1)
    state = step_rpm(sim, [cfg.hover_rpm] * 4)
    dt = cfg.ctrl_dt_s
    assert state.velocity_mps[2] == pytest.approx(
        cfg.gravity_mps2 * (np.mean(f) - 1.0) * dt, rel=1e-9)
    yaw_torque = np.dot(YAW_SIGNS, cfg.km * f * cfg.hover_rpm ** 2)
    assert state.angular_velocity_rad_s[2] == pytest.approx(yaw_torque / cfg.izz_kg_m2 * dt,
                                                            rel=1e-9)


def test_randomized_drag_scales_the_wind_acceleration_by_the_episode_factor():
    cfg = SimConfig(initial_position_m=[0.0, 0.0, 1.0], ground_effect=False,
                    drag_randomization=0.5)
    sim = QuadrotorSim(cfg)
    sim.reset(seed=5)
    assert sim.drag_scale != 1.0 and abs(sim.drag_scale - 1.0) <= 0.5
    sim.set_disturbance(wind_mps=[1.0, 0.0, 0.0])
    state = step_rpm(sim, [cfg.hover_rpm] * 4)
    rate = (cfg.kd_xy * sim.drag_scale * 4 * cfg.hover_rpm * RPM_TO_RAD_S / cfg.mass_kg
            / cfg.pyb_freq_hz)
    v = 0.0
    for _ in range(cfg.substeps):
        v = v + rate * (1.0 - v)
    assert state.velocity_mps[0] == pytest.approx(v, rel=1e-9)


@pytest.mark.parametrize('overrides, name', [
    ({'mass_kg': -0.027}, 'mass_kg'),
    ({'mass_randomization': 1.0}, 'mass_randomization'),
    ({'thrust_randomization': -0.1}, 'thrust_randomization'),
    ({'drag_randomization': 'lots'}, 'drag_randomization'),
    ({'pyb_freq_hz': 240, 'ctrl_freq_hz': 7}, 'pyb_freq_hz'),
    ({'kf': float('nan')}, 'kf'),
    ({'initial_position_m': [0.0, 0.0]}, 'initial_position_m'),
    ({'motor_time_constant_s': -1.0}, 'motor_time_constant_s'),
])
def test_bad_parameters_are_one_line_errors_naming_them(overrides, name):
    with pytest.raises(ConfigError) as err:
        QuadrotorSim(SimConfig(**overrides))
    message = str(err.value)
    assert message.startswith(f'{name}=') and '\n' not in message


@pytest.mark.parametrize('command', [[float('nan')] * 4, [-1.0, 0, 0, 0], [1.0, 2.0]])
def test_bad_rotor_commands_are_rejected_and_the_state_is_untouched(command):
    sim = make_sim(initial_position_m=[0.0, 0.0, 1.0])
    before = sim.state.position_m.copy()
    with pytest.raises(ValueError, match='rotor command'):
        sim.step(command)
    assert np.array_equal(sim.state.position_m, before) and sim.step_count == 0
