"""PyBullet quadrotor (Crazyflie 2.x, X configuration): rotor thrust and torque, drag with
airspeed, ground effect, optional motor lag, and an external wrench and wind as inputs."""

from __future__ import annotations

import ctypes
import dataclasses
import math
import os
import sys
import tempfile
from importlib import resources
from pathlib import Path

import numpy as np

from quad_rl.config import (ConfigError, field, require, require_non_negative,
                            require_positive, require_vector)


def _import_pybullet_quietly():
    """pybullet prints its build banner (a C printf) when it is first imported, so it would
    open the output of every command and node that flies: import it with file descriptors 1
    and 2 pointed at /dev/null, flushing C's buffers before putting them back. An import
    error still shows: it is raised after they are back."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved, null = [os.dup(1), os.dup(2)], os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        import pybullet
        ctypes.CDLL(None).fflush(None)
    finally:
        for fd, copy in enumerate(saved, start=1):
            os.dup2(copy, fd)
            os.close(copy)
        os.close(null)
    return pybullet


p = _import_pybullet_quietly()

RPM_TO_RAD_S = 2.0 * math.pi / 60.0


@dataclasses.dataclass
class SimConfig:
    """Simulator parameters, CF2X constants as in gym-pybullet-drones (docs/design.md §8)."""

    pyb_freq_hz: int = field(240, low=1,
                             doc='Physics (PyBullet) step frequency, Hz.')
    ctrl_freq_hz: int = field(30, low=1,
                              doc='Control frequency, Hz; must divide pyb_freq_hz.')
    mass_kg: float = field(0.027, 'Vehicle mass, kg.')
    arm_m: float = field(0.0397, 'Distance from the centre of mass to each rotor, m.')
    ixx_kg_m2: float = field(1.4e-5, 'Moment of inertia about body x, kg m^2.')
    iyy_kg_m2: float = field(1.4e-5, 'Moment of inertia about body y, kg m^2.')
    izz_kg_m2: float = field(2.17e-5, 'Moment of inertia about body z, kg m^2.')
    kf: float = field(3.16e-10, 'Thrust coefficient, N per rpm^2.')
    km: float = field(7.94e-12, 'Yaw-torque coefficient, N m per rpm^2.')
    thrust_to_weight: float = field(2.25, 'Maximum thrust over weight; sets max_rpm.')
    prop_radius_m: float = field(0.0231348, 'Propeller radius, m (ground effect).')
    gravity_mps2: float = field(9.8, 'Gravitational acceleration, m/s^2.')
    kd_xy: float = field(9.1785e-7, low=0.0,
                         doc='Drag coefficient along body x and y, kg/rad.')
    kd_z: float = field(10.311e-7, low=0.0,
                        doc='Drag coefficient along body z, kg/rad.')
    ground_effect_coeff: float = field(11.36859, low=0.0,
                                       doc='Ground-effect gain G_L (paper Eq. 14).')
    ground_effect_min_height_m: float = field(0.0378, 'Rotor heights are clipped to at least '
                                              'this in the ground-effect formula, m.')
    drag: bool = field(True, 'Apply rotor drag against the airspeed (v - wind).')
    ground_effect: bool = field(True, 'Apply ground effect near the floor.')
    motor_time_constant_s: float = field(0.0, low=0.0,
                                         doc='First-order motor lag time constant, s (0 = rotors '
                                             'reach the commanded speed at once).')
    collision_radius_m: float = field(0.06, 'Radius of the collision cylinder, m.')
    collision_height_m: float = field(0.025, 'Height of the collision cylinder, m.')
    initial_position_m: list = field([0.0, 0.0, 0.1], 'Initial position (ENU, world), m.')
    initial_position_noise_m: float = field(0.0, low=0.0,
                                            doc='Half-width of the uniform random offset added to '
                                                'each initial position axis, m.')
    initial_rpy_noise_rad: float = field(0.0, low=0.0,
                                         doc='Half-width of the uniform random initial roll, '
                                             'pitch and yaw, rad.')
    mass_randomization: float = field(0.0, 'Domain randomization: each episode the mass is '
                                      'mass_kg x U[1 - this, 1 + this], drawn from the reset '
                                      'seed; 0 = always mass_kg.')
    thrust_randomization: float = field(0.0, 'Each episode each rotor\'s kf and km are scaled '
                                        'by its own U[1 - this, 1 + this] (unequal motors); '
                                        '0 = none.')
    drag_randomization: float = field(0.0, 'Each episode kd_xy and kd_z are scaled by one '
                                      'U[1 - this, 1 + this]; 0 = none.')

    def validate(self) -> None:
        for name in ('mass_kg', 'arm_m', 'ixx_kg_m2', 'iyy_kg_m2', 'izz_kg_m2', 'kf', 'km',
                     'thrust_to_weight', 'prop_radius_m', 'gravity_mps2',
                     'ground_effect_min_height_m', 'collision_radius_m', 'collision_height_m'):
            require_positive(name, getattr(self, name))
        for name in ('kd_xy', 'kd_z', 'ground_effect_coeff', 'motor_time_constant_s',
                     'initial_position_noise_m', 'initial_rpy_noise_rad'):
            require_non_negative(name, getattr(self, name))
        for name in RANDOMIZATIONS:
            value = getattr(self, name)
            require(isinstance(value, (int, float)) and 0 <= value < 1, name, value,
                    'a fraction in [0, 1)')
        for name in ('pyb_freq_hz', 'ctrl_freq_hz'):
            value = getattr(self, name)
            require(isinstance(value, int) and value > 0, name, value, 'an integer > 0')
        require(self.pyb_freq_hz % self.ctrl_freq_hz == 0, 'pyb_freq_hz', self.pyb_freq_hz,
                f'a multiple of ctrl_freq_hz={self.ctrl_freq_hz}')
        require_vector('initial_position_m', self.initial_position_m, 3)
        require(self.initial_position_m[2] > 0, 'initial_position_m', self.initial_position_m,
                'a start above the ground (z > 0)')

    @property
    def ctrl_dt_s(self) -> float:
        return 1.0 / self.ctrl_freq_hz

    @property
    def substeps(self) -> int:
        return self.pyb_freq_hz // self.ctrl_freq_hz

    @property
    def hover_rpm(self) -> float:
        """Rotor speed at which four rotors carry the weight, ignoring ground effect."""
        return math.sqrt(self.mass_kg * self.gravity_mps2 / (4.0 * self.kf))

    @property
    def max_rpm(self) -> float:
        return math.sqrt(self.thrust_to_weight * self.mass_kg * self.gravity_mps2
                         / (4.0 * self.kf))

    def rotor_positions_m(self) -> np.ndarray:
        """Rotor positions in the body frame (FLU), X configuration: 0 front-right,
        1 back-right, 2 back-left, 3 front-left (gym-pybullet-drones' CF2X order)."""
        a = self.arm_m / math.sqrt(2.0)
        return np.array([[a, -a, 0.0], [-a, -a, 0.0], [-a, a, 0.0], [a, a, 0.0]])


# The SimConfig fields that randomize the vehicle per episode (QuadrotorSim.reset).
RANDOMIZATIONS = ('mass_randomization', 'thrust_randomization', 'drag_randomization')


# Yaw torque sign of each rotor about body z: rotors 0 and 2 spin so as to push the body
# clockwise (seen from above), 1 and 3 counter-clockwise.
YAW_SIGNS = np.array([-1.0, 1.0, -1.0, 1.0])


@dataclasses.dataclass
class QuadState:
    """The vehicle's state as Odometry carries it (REP-105): world (ENU) position, orientation
    as an (x, y, z, w) quaternion from body (FLU) to world, linear and angular velocity in the
    body frame. Keeping the body-frame velocity as the stored quantity means a state that went
    through a message is bit-for-bit the state that did not."""

    position_m: np.ndarray
    quaternion_xyzw: np.ndarray
    velocity_body_mps: np.ndarray
    angular_velocity_rad_s: np.ndarray
    rotor_rpm: np.ndarray

    def rotation(self) -> np.ndarray:
        return np.array(p.getMatrixFromQuaternion(self.quaternion_xyzw)).reshape(3, 3)

    @property
    def velocity_mps(self) -> np.ndarray:
        """Linear velocity in the world frame."""
        return self.rotation() @ self.velocity_body_mps

    def rpy_rad(self) -> np.ndarray:
        return np.array(p.getEulerFromQuaternion(self.quaternion_xyzw))


def drag_force_n(rotation: np.ndarray, rotor_rpm: np.ndarray, airspeed_mps: np.ndarray,
                 kd_xy: float, kd_z: float) -> np.ndarray:
    """Rotor drag in the world frame: -R diag(kd) R^T (sum of rotor speeds in rad/s) v_air."""
    speed_sum_rad_s = float(np.sum(rotor_rpm)) * RPM_TO_RAD_S
    kd = np.array([kd_xy, kd_xy, kd_z])
    return -rotation @ (kd * (rotation.T @ airspeed_mps)) * speed_sum_rad_s


def ground_effect_gain(rotor_height_m: np.ndarray, cfg: SimConfig) -> np.ndarray:
    """Extra thrust near the ground as a fraction of each rotor's thrust (paper Eq. 14)."""
    h = np.maximum(rotor_height_m, cfg.ground_effect_min_height_m)
    return cfg.ground_effect_coeff * (cfg.prop_radius_m / (4.0 * h)) ** 2


def rotor_thrust_n(rotor_rpm: np.ndarray, rotor_height_m: np.ndarray,
                   quaternion_xyzw, cfg: SimConfig) -> np.ndarray:
    """Each rotor's thrust, N: kF rpm^2, raised by the ground effect near the floor unless the
    vehicle is inverted (|roll| or |pitch| > pi/2), when its rotors blow away from it."""
    thrust = cfg.kf * rotor_rpm ** 2
    if cfg.ground_effect:
        roll, pitch, _ = p.getEulerFromQuaternion(quaternion_xyzw)
        if abs(roll) < math.pi / 2 and abs(pitch) < math.pi / 2:
            thrust = thrust * (1.0 + ground_effect_gain(rotor_height_m, cfg))
    return thrust


def hover_rpm_at(height_m: float, cfg: SimConfig) -> float:
    """Rotor speed whose thrust, ground effect included, balances the weight at a height."""
    gain = float(ground_effect_gain(np.array([height_m]), cfg)[0]) if cfg.ground_effect else 0.0
    return cfg.hover_rpm / math.sqrt(1.0 + gain)


class QuadrotorSim:
    """One Crazyflie in its own PyBullet client (p.DIRECT), stepped one control period at a
    time. Inputs per step: four rotor speeds (rpm), an external world-frame wrench at the
    centre of mass and a world-frame wind velocity, each held for every physics substep."""

    def __init__(self, cfg: SimConfig | None = None):
        self.cfg = cfg or SimConfig()
        self.cfg.validate()
        self._rotors_body = self.cfg.rotor_positions_m()
        tau = self.cfg.motor_time_constant_s
        # Exact discretisation of the first-order lag over one physics step.
        self._motor_alpha = (1.0 - math.exp(-1.0 / (self.cfg.pyb_freq_hz * tau))
                             if tau > 0 else 1.0)
        self._client = p.connect(p.DIRECT)
        self._body = self._build_world()
        self.force_n = np.zeros(3)
        self.torque_nm = np.zeros(3)
        self.wind_mps = np.zeros(3)
        self.rotor_rpm = np.zeros(4)
        self.step_count = 0
        # This episode's mass and factors on each rotor's kf and km and on the drag (reset
        # draws them).
        self.mass_kg = self.cfg.mass_kg
        self.rotor_scale = np.ones(4)
        self.drag_scale = 1.0
        self.state = self.reset()

    def _build_world(self) -> int:
        cid = self._client
        p.resetSimulation(physicsClientId=cid)
        p.setGravity(0, 0, -self.cfg.gravity_mps2, physicsClientId=cid)
        p.setTimeStep(1.0 / self.cfg.pyb_freq_hz, physicsClientId=cid)
        floor = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
        p.createMultiBody(0, floor, physicsClientId=cid)
        template = resources.files('quad_rl').joinpath('assets/cf2x.urdf.in').read_text()
        c = self.cfg
        urdf = template.format(mass_kg=c.mass_kg, ixx=c.ixx_kg_m2, iyy=c.iyy_kg_m2,
                               izz=c.izz_kg_m2, collision_radius_m=c.collision_radius_m,
                               collision_height_m=c.collision_height_m)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / 'cf2x.urdf'
            path.write_text(urdf)
            body = p.loadURDF(str(path), c.initial_position_m,
                              flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
        # PyBullet damps bodies by default; the aerodynamics here are modelled explicitly.
        p.changeDynamics(body, -1, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
        return body

    def close(self) -> None:
        if self._client is not None and p.isConnected(self._client):
            p.disconnect(physicsClientId=self._client)
        self._client = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown: pybullet may already be gone
            pass

    # -- episode -------------------------------------------------------------------------

    def reset(self, seed: int | None = None, position_m=None, rpy_rad=None,
              velocity_mps=None, angular_velocity_rad_s=None) -> QuadState:
        """Start an episode. Unset quantities come from the config: the initial position
        plus a seeded uniform offset, random attitude within the configured noise, at rest,
        rotors at hover speed (no spin-up transient); the vehicle's mass, rotor constants and
        drag randomized as configured, from the same seed."""
        c = self.cfg
        rng = np.random.default_rng(seed)
        noise_pos = rng.uniform(-1.0, 1.0, 3) * c.initial_position_noise_m
        noise_rpy = rng.uniform(-1.0, 1.0, 3) * c.initial_rpy_noise_rad
        self._randomize(rng.uniform(-1.0, 1.0, 6))
        pos = np.asarray(c.initial_position_m if position_m is None else position_m, float)
        if position_m is None:
            pos = pos + noise_pos
        rpy = noise_rpy if rpy_rad is None else np.asarray(rpy_rad, float)
        vel = np.zeros(3) if velocity_mps is None else np.asarray(velocity_mps, float)
        omega_body = (np.zeros(3) if angular_velocity_rad_s is None
                      else np.asarray(angular_velocity_rad_s, float))
        for name, value in (('position_m', pos), ('rpy_rad', rpy), ('velocity_mps', vel),
                            ('angular_velocity_rad_s', omega_body)):
            if value.shape != (3,) or not np.all(np.isfinite(value)):
                raise ConfigError(f'{name}={value.tolist()} is invalid: expected 3 finite '
                                  'numbers')
        if pos[2] <= 0:
            raise ConfigError(f'position_m={pos.tolist()} is invalid: expected z > 0')
        quat = p.getQuaternionFromEuler(rpy.tolist())
        rot = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
        cid = self._client
        p.resetBasePositionAndOrientation(self._body, pos.tolist(), quat, physicsClientId=cid)
        p.resetBaseVelocity(self._body, vel.tolist(), (rot @ omega_body).tolist(),
                            physicsClientId=cid)
        self.rotor_rpm = np.full(4, c.hover_rpm)
        self.force_n = np.zeros(3)
        self.torque_nm = np.zeros(3)
        self.wind_mps = np.zeros(3)
        self.step_count = 0
        self.state = self._read_state()
        return self.state

    def _randomize(self, u: np.ndarray) -> None:
        """This episode's vehicle from six U[-1, 1] draws: mass, the four rotors, drag (a
        zero randomization gives a factor of exactly 1, so the vehicle is the nominal one)."""
        c = self.cfg
        self.mass_kg = c.mass_kg * (1.0 + c.mass_randomization * u[0])
        if c.mass_randomization:
            p.changeDynamics(self._body, -1, mass=self.mass_kg, physicsClientId=self._client)
        self.rotor_scale = 1.0 + c.thrust_randomization * u[1:5]
        self.drag_scale = 1.0 + c.drag_randomization * u[5]

    # -- stepping ------------------------------------------------------------------------

    def set_disturbance(self, force_n=None, torque_nm=None, wind_mps=None) -> None:
        """External world-frame wrench (N, N m) at the centre of mass and wind velocity
        (m/s), held until changed."""
        for name, value in (('force_n', force_n), ('torque_nm', torque_nm),
                            ('wind_mps', wind_mps)):
            if value is not None:
                arr = np.asarray(value, float)
                if arr.shape != (3,) or not np.all(np.isfinite(arr)):
                    raise ValueError(f'{name}={np.asarray(value).tolist()} is invalid: '
                                     'expected 3 finite numbers')
                setattr(self, name, arr)

    def check_command(self, rotor_rad_s) -> np.ndarray:
        """A rotor command (rad/s, as the rotor_cmd message carries it) as rotor speeds in
        rpm, clipped to max_rpm, or a one-line ValueError saying what is wrong."""
        arr = np.asarray(rotor_rad_s, dtype=float)
        if arr.shape != (4,):
            raise ValueError(f'rotor command {np.asarray(rotor_rad_s).tolist()} is invalid: '
                             'expected 4 rotor speeds')
        if not np.all(np.isfinite(arr)) or np.any(arr < 0):
            raise ValueError(f'rotor command {arr.tolist()} is invalid: expected finite '
                             'speeds >= 0 rad/s')
        return np.minimum(arr / RPM_TO_RAD_S, self.cfg.max_rpm)

    def step(self, rotor_rad_s) -> QuadState:
        """Advance one control period with the commanded rotor speeds (rad/s). Commands are
        taken in the message's unit so that a command that crossed the wire and one that did
        not are the same numbers."""
        return self.advance(self.check_command(rotor_rad_s))

    def advance(self, target_rpm: np.ndarray) -> QuadState:
        """Advance one control period towards rotor speeds already checked (and converted)
        by :meth:`check_command`."""
        target = target_rpm
        for _ in range(self.cfg.substeps):
            self.rotor_rpm = self.rotor_rpm + self._motor_alpha * (target - self.rotor_rpm)
            self._apply_forces()
            p.stepSimulation(physicsClientId=self._client)
        self.step_count += 1
        self.state = self._read_state()
        return self.state

    def _apply_forces(self) -> None:
        c, cid, body = self.cfg, self._client, self._body
        pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        rot = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
        rotors_world = np.asarray(pos) + self._rotors_body @ rot.T
        thrust = rotor_thrust_n(self.rotor_rpm, rotors_world[:, 2], quat, c) * self.rotor_scale
        body_z = rot[:, 2]
        for i in range(4):
            p.applyExternalForce(body, -1, (thrust[i] * body_z).tolist(),
                                 rotors_world[i].tolist(), p.WORLD_FRAME, physicsClientId=cid)
        yaw_torque = float(np.dot(YAW_SIGNS, c.km * self.rotor_scale * self.rotor_rpm ** 2))
        force = self.force_n.copy()
        if c.drag:
            vel, _ = p.getBaseVelocity(body, physicsClientId=cid)
            force += drag_force_n(rot, self.rotor_rpm, np.asarray(vel) - self.wind_mps,
                                  c.kd_xy * self.drag_scale, c.kd_z * self.drag_scale)
        torque = yaw_torque * body_z + self.torque_nm
        p.applyExternalTorque(body, -1, torque.tolist(), p.WORLD_FRAME, physicsClientId=cid)
        if np.any(force):
            p.applyExternalForce(body, -1, force.tolist(), list(pos), p.WORLD_FRAME,
                                 physicsClientId=cid)

    def _read_state(self) -> QuadState:
        cid = self._client
        pos, quat = p.getBasePositionAndOrientation(self._body, physicsClientId=cid)
        vel, omega_world = p.getBaseVelocity(self._body, physicsClientId=cid)
        rot = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
        return QuadState(position_m=np.array(pos), quaternion_xyzw=np.array(quat),
                         velocity_body_mps=rot.T @ np.array(vel),
                         angular_velocity_rad_s=rot.T @ np.array(omega_world),
                         rotor_rpm=self.rotor_rpm.copy())
