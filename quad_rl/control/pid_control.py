"""Cascaded PID position controller for the CF2X: position PID to a thrust vector, attitude PID
to body torques, mixed to rotor speeds (the structure of gym-pybullet-drones' DSLPIDControl)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from quad_rl.config import field, require_non_negative, require_positive, require_vector
from quad_rl.sim.physics import RPM_TO_RAD_S, QuadState, SimConfig

# Maps (collective pwm, roll, pitch, yaw torque commands) to the four rotors, CF2X order.
MIXER = np.array([[-0.5, -0.5, -1.0], [-0.5, 0.5, 1.0], [0.5, 0.5, -1.0], [0.5, -0.5, 1.0]])


@dataclasses.dataclass
class PidConfig:
    """Gains of the cascaded controller (DSLPIDControl's CF2X tuning) and its target."""

    target_position_m: list = field([0.0, 0.0, 1.0], 'Position to fly to and hold, m.')
    target_yaw_rad: float = field(0.0, 'Yaw to hold, rad.')
    kp_force: list = field([0.4, 0.4, 1.25], 'Position P gains (x, y, z), N/m.')
    ki_force: list = field([0.05, 0.05, 0.05], 'Position I gains, N/(m s).')
    kd_force: list = field([0.2, 0.2, 0.5], 'Velocity D gains, N s/m.')
    kp_torque: list = field([70000.0, 70000.0, 60000.0], 'Attitude P gains, pwm/rad.')
    ki_torque: list = field([0.0, 0.0, 500.0], 'Attitude I gains, pwm/(rad s).')
    kd_torque: list = field([20000.0, 20000.0, 12000.0], 'Rate D gains, pwm s/rad.')
    position_integral_clip_m_s: list = field([2.0, 2.0, 0.15],
                                             'Anti-windup clip of the position integral, m s.')
    attitude_integral_clip_rad_s: list = field([1.0, 1.0, 1500.0],
                                               'Anti-windup clip of the attitude integral.')
    pwm_to_rpm_scale: float = field(0.2685, 'Motor map: rpm = scale * pwm + const.')
    pwm_to_rpm_const: float = field(4070.3, 'Motor map offset, rpm.')
    min_pwm: float = field(20000.0, 'Lowest motor pwm.')
    max_pwm: float = field(65535.0, 'Highest motor pwm.')

    def validate(self) -> None:
        require_vector('target_position_m', self.target_position_m, 3)
        for name in ('kp_force', 'ki_force', 'kd_force', 'kp_torque', 'ki_torque', 'kd_torque',
                     'position_integral_clip_m_s', 'attitude_integral_clip_rad_s'):
            require_vector(name, getattr(self, name), 3)
            for v in getattr(self, name):
                require_non_negative(name, v)
        require_positive('pwm_to_rpm_scale', self.pwm_to_rpm_scale)
        require_positive('max_pwm', self.max_pwm)
        require_non_negative('min_pwm', self.min_pwm)


class CascadedPid:
    """Stateful controller: ``reset()`` at each episode start, then ``compute(state)`` once per
    control period returns the four rotor speeds in rad/s."""

    def __init__(self, cfg: PidConfig | None = None, sim: SimConfig | None = None):
        self.cfg = cfg or PidConfig()
        self.cfg.validate()
        self.sim = sim or SimConfig()
        self.dt_s = self.sim.ctrl_dt_s
        self.target = np.asarray(self.cfg.target_position_m, float)
        self.reset()

    def reset(self) -> None:
        self._pos_integral = np.zeros(3)
        self._att_integral = np.zeros(3)
        self._last_rpy = None

    def compute(self, state: QuadState) -> np.ndarray:
        c = self.cfg
        rot = state.rotation()
        pos_err = self.target - state.position_m
        vel_err = -state.velocity_mps
        self._pos_integral = np.clip(self._pos_integral + pos_err * self.dt_s,
                                     -np.asarray(c.position_integral_clip_m_s),
                                     c.position_integral_clip_m_s)
        thrust_vec = (np.multiply(c.kp_force, pos_err) + np.multiply(c.ki_force,
                                                                     self._pos_integral)
                      + np.multiply(c.kd_force, vel_err)
                      + np.array([0.0, 0.0, self.sim.mass_kg * self.sim.gravity_mps2]))
        scalar_thrust = max(0.0, float(thrust_vec @ rot[:, 2]))
        collective_pwm = ((math.sqrt(scalar_thrust / (4.0 * self.sim.kf)) - c.pwm_to_rpm_const)
                          / c.pwm_to_rpm_scale)
        z_axis = thrust_vec / np.linalg.norm(thrust_vec)
        heading = np.array([math.cos(c.target_yaw_rad), math.sin(c.target_yaw_rad), 0.0])
        y_axis = np.cross(z_axis, heading)
        y_axis /= np.linalg.norm(y_axis)
        x_axis = np.cross(y_axis, z_axis)
        target_rot = np.column_stack([x_axis, y_axis, z_axis])

        rpy = state.rpy_rad()
        rot_err_m = target_rot.T @ rot - rot.T @ target_rot
        rot_err = np.array([rot_err_m[2, 1], rot_err_m[0, 2], rot_err_m[1, 0]])
        rate = np.zeros(3) if self._last_rpy is None else (rpy - self._last_rpy) / self.dt_s
        self._last_rpy = rpy
        clip = np.asarray(c.attitude_integral_clip_rad_s)
        self._att_integral = np.clip(self._att_integral - rot_err * self.dt_s, -clip, clip)
        torques = (-np.multiply(c.kp_torque, rot_err) - np.multiply(c.kd_torque, rate)
                   + np.multiply(c.ki_torque, self._att_integral))
        torques = np.clip(torques, -3200.0, 3200.0)
        pwm = np.clip(collective_pwm + MIXER @ torques, c.min_pwm, c.max_pwm)
        return (c.pwm_to_rpm_scale * pwm + c.pwm_to_rpm_const) * RPM_TO_RAD_S
