"""The wire protocol of the lockstep graph, in one place: topic and service names, QoS
profiles, message <-> core conversions, the reward record's schema, reset requests, the
learner-side client of the protocol (:class:`LockstepClient`) that the controller node and the
graph env share, and the fleet protocol with the controller's client of it
(:class:`FleetClient`). docs/design.md §2 describes the protocol, §3 its topics."""

from __future__ import annotations

import math
import re
import time
from typing import Callable, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue, SetParametersResult
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from sensor_msgs.msg import JointState, MultiDOFJointState

from quad_rl.config import ConfigError, episode_seed
from quad_rl.sim.physics import QuadState
from quad_rl.control.reward import NUM_EVALUATORS, RewardOutput
from quad_rl import cdr
from quad_rl.ros.runtime import Complaints, wall_timer

# -- names (relative to the graph's namespace, except /clock) -----------------------------

ODOM = 'odom'
ROTOR_CMD = 'rotor_cmd'
ROTOR_SPEED = 'rotor_speed'
REWARD = 'reward'
REWARD_DESCRIPTION = 'reward/description'
EPISODE = 'episode'
WRENCH = 'disturbance/wrench'
WIND = 'disturbance/wind'
CLOCK = '/clock'
RECORDER_MATCHED = 'recorder/matched'
SIM_RESET = 'reset'
REWARD_RESET = 'reward/reset'
DISTURBANCE_RESET = 'disturbance/reset'

ROTOR_NAMES = [f'rotor_{i}' for i in range(4)]
# The reward record: the training reward, D_t, each evaluator's Q and its weight, in order.
REWARD_NAMES = (['reward', 'env_reward'] + [f'q_{i}' for i in range(NUM_EVALUATORS)]
                + [f'weight_{i}' for i in range(NUM_EVALUATORS)])

# -- QoS ----------------------------------------------------------------------------------

# The lockstep loop: reliable and volatile, so no step is dropped and a late joiner never
# sees an old step. The loop itself has one step in flight; the depth of 100 is for observers
# (recorders, monitors) that fall behind for a moment, which a keep-last writer would
# otherwise overwrite before they take them.
LOOP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
# The loop's subscriptions keep a deep history: with KEEP_LAST a burst (a rogue publisher's
# flood) that outruns a node for longer than depth / rate overwrites the one state or command
# the loop waits for, and a reliable writer counts it delivered. 10 000 samples is 1.6 s of
# a 10 kHz flood on one topic (what it costs in memory is not measured). History is not part
# of QoS matching, so any publisher matches.
LOOP_SUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
# Latched state (the reward's description, who the recorder matched): a node that joins later
# still gets the last one.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


def env_namespace(index: int) -> str:
    """The namespace of the index-th env's simulator/reward(/disturbance) nodes."""
    return f'/quad_{index}'


# -- conversions --------------------------------------------------------------------------

def ticks_to_stamp(tick: int, freq_hz: int, stamp: Time | None = None) -> Time:
    """Sim time of physics tick ``tick`` as a ROS time, exact in integer nanoseconds."""
    return ns_to_stamp(ticks_to_ns(tick, freq_hz), stamp)


def ns_to_stamp(ns: int, stamp: Time | None = None) -> Time:
    stamp = stamp or Time()
    stamp.sec, stamp.nanosec = divmod(ns, 1_000_000_000)
    return stamp


def stamp_ns(stamp: Time) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ticks_to_ns(tick: int, freq_hz: int) -> int:
    """Sim time of physics tick ``tick`` in integer nanoseconds."""
    return tick * 1_000_000_000 // freq_hz


# The hot path (docs/design.md §2): odom, rotor_cmd and reward travel as CDR bytes
# (quad_rl.cdr), published and taken raw; the layouts are the standard types'.

def encode_state(encoder: cdr.OdometryEncoder, stamp_ns: int, state: QuadState) -> bytes:
    """A QuadState as odom bytes: pose in the encoder's world frame, twist in its body frame
    (REP-105)."""
    return encoder.encode(stamp_ns, state.position_m.tolist() + state.quaternion_xyzw.tolist(),
                          state.velocity_body_mps.tolist() + state.angular_velocity_rad_s.tolist())


def decode_state(data) -> tuple[int, tuple, tuple]:
    """(stamp ns, pose (x, y, z, qx, qy, qz, qw), twist (vx, vy, vz, wx, wy, wz)) of odom
    bytes; a one-line ValueError for a buffer that is not an Odometry. The frames are each
    simulator's own (``<ns>/base_link``, its ``world_frame``): the layout of each pair seen is
    kept for the fast path (a few per process: one per namespace it observes)."""
    for layout in _ODOM_LAYOUTS:  # a list: another thread may append to it meanwhile
        hit = layout.match(data)
        if hit is not None:
            return hit
    stamp, frame, child, pose, twist = cdr.decode_odometry(data)
    if (len(_ODOM_LAYOUTS) < _MAX_ODOM_LAYOUTS
            and all(layout.frames != (frame, child) for layout in _ODOM_LAYOUTS)):
        _ODOM_LAYOUTS.append(cdr.OdometryEncoder(frame, child))
    return stamp, pose, twist


def state_of(pose, twist, rotor_rpm: np.ndarray | None = None) -> QuadState:
    return QuadState(position_m=np.array(pose[:3]), quaternion_xyzw=np.array(pose[3:]),
                     velocity_body_mps=np.array(twist[:3]),
                     angular_velocity_rad_s=np.array(twist[3:]),
                     rotor_rpm=np.zeros(4) if rotor_rpm is None else rotor_rpm)


def invalid_state_field(pose, twist) -> tuple[str, list[float]] | None:
    """(name, values) of the first odom pose or twist field with a NaN or infinite value
    (what a node uses of an Odometry), or None if all are finite."""
    for name, values in (('pose.pose.position', pose[:3]), ('pose.pose.orientation', pose[3:]),
                         ('twist.twist.linear', twist[:3]), ('twist.twist.angular', twist[3:])):
        if not all(math.isfinite(x) for x in values):
            return name, list(values)
    return None


def screen_state(logger, data, last_ns: int, consequence: str):
    """(stamp, pose, twist, usable) of odom bytes for an observer of the state (reward,
    disturbance): a state not newer than ``last_ns`` is stale, from an earlier step or
    episode (sim time never runs backwards; a warning), one with a NaN or infinite pose or
    twist or a broken buffer is an error. Each gets one log line ending in ``consequence``.
    Only a usable state's stamp counts as seen: a broken state with the next stamp (from a
    rogue publisher) must not make the simulator's own state stale. A buffer that cannot be
    read has stamp -1."""
    try:
        t, pose, twist = decode_state(data)
    except ValueError as exc:
        logger.error(f'odom rejected: {exc}: {consequence}')
        return -1, (), (), False
    if t <= last_ns:
        logger.warning(f'stale odom: header.stamp={t * 1e-9:.9f} s is not newer than the last '
                       f'state (t={last_ns * 1e-9:.9f} s): {consequence}')
        return t, pose, twist, False
    bad = invalid_state_field(pose, twist)
    if bad is not None:
        logger.error(f'odom at t={t * 1e-9:.6f} s rejected: {bad[0]}={bad[1]} is invalid: '
                     f'expected finite numbers: {consequence}')
        return t, pose, twist, False
    return t, pose, twist, True


def decode_rotor_command(data) -> tuple[int, tuple]:
    """(stamp ns, rotor speeds rad/s) of rotor_cmd bytes, or a one-line ValueError if it is
    not a JointState or its names are not rotor_0..3 (empty names are accepted: the order is
    then the contract)."""
    hit = _ROTORS.match(data)
    if hit is not None:
        return hit
    stamp, _, names, _, velocity, _ = cdr.decode_joint_state(data, 'rotor_cmd')
    if names and names != ROTOR_NAMES:
        raise ValueError(f'rotor_cmd names {names} are invalid: expected {ROTOR_NAMES}')
    return stamp, velocity


def rotor_encoder() -> cdr.JointStateEncoder:
    """rotor_cmd and rotor_speed bytes: rotor_0..3 with the speeds (rad/s) in ``velocity``."""
    return cdr.JointStateEncoder(ROTOR_NAMES, 'velocity', len(ROTOR_NAMES))


def reward_encoder() -> cdr.JointStateEncoder:
    """reward bytes: REWARD_NAMES with the values in ``position``."""
    return cdr.JointStateEncoder(REWARD_NAMES, 'position', len(REWARD_NAMES))


def reward_record(out: RewardOutput) -> list[float]:
    """One reward step's values in REWARD_NAMES order."""
    return [float(out.reward), float(out.env_reward), *out.q_values.tolist(),
            *out.weights.tolist()]


def decode_reward(data) -> tuple[int, dict[str, float]]:
    """(stamp ns, named values) of reward bytes, or a one-line ValueError."""
    hit = _REWARDS.match(data)
    if hit is not None:
        return hit[0], dict(zip(REWARD_NAMES, hit[1]))
    stamp, _, names, position, _, _ = cdr.decode_joint_state(data, 'reward')
    return stamp, _reward_dict(names, position)


# The layouts this project writes, for the decoders' fast path; odom's grow with the frames seen.
_ROTORS, _REWARDS = rotor_encoder(), reward_encoder()
_ODOM_LAYOUTS: list[cdr.OdometryEncoder] = []
_MAX_ODOM_LAYOUTS = 64


def _reward_dict(names, values) -> dict[str, float]:
    if list(names) != REWARD_NAMES or len(values) != len(REWARD_NAMES):
        raise ValueError(f'reward message names {list(names)} with {len(values)} values are '
                         f'invalid: expected {REWARD_NAMES}')
    return dict(zip(REWARD_NAMES, values))


def rotor_message(rad_s, stamp: Time, msg: JointState | None = None) -> JointState:
    """Rotor speeds (rad/s) as a JointState named rotor_0..3."""
    msg = msg or JointState(name=list(ROTOR_NAMES))
    msg.header.stamp = stamp
    msg.velocity = np.asarray(rad_s, float).tolist()
    return msg


def parameter(name: str, value) -> Parameter:
    """A typed rcl_interfaces Parameter (int, float, bool, str, list of str or of floats)."""
    pv = ParameterValue()
    if isinstance(value, bool):
        pv.type, pv.bool_value = ParameterType.PARAMETER_BOOL, value
    elif isinstance(value, int):
        pv.type, pv.integer_value = ParameterType.PARAMETER_INTEGER, value
    elif isinstance(value, float):
        pv.type, pv.double_value = ParameterType.PARAMETER_DOUBLE, value
    elif isinstance(value, str):
        pv.type, pv.string_value = ParameterType.PARAMETER_STRING, value
    elif value and all(isinstance(v, str) for v in value):
        pv.type, pv.string_array_value = ParameterType.PARAMETER_STRING_ARRAY, list(value)
    else:
        pv.type = ParameterType.PARAMETER_DOUBLE_ARRAY
        pv.double_array_value = [float(v) for v in value]
    return Parameter(name=name, value=pv)


def integer_array_parameter(name: str, values) -> Parameter:
    """A typed rcl_interfaces Parameter holding a list of integers."""
    pv = ParameterValue(type=ParameterType.PARAMETER_INTEGER_ARRAY,
                        integer_array_value=[int(v) for v in values])
    return Parameter(name=name, value=pv)


def parameter_value(param: Parameter):
    """The Python value of a typed rcl_interfaces Parameter."""
    value = parameter_value_to_python(param.value)
    return list(value) if not isinstance(value, (bool, int, float, str, type(None))) else value


def reward_values(msg: JointState) -> dict[str, float]:
    """The named values of a ``reward`` message object (a subscriber that takes messages,
    not bytes), or a one-line ValueError."""
    return _reward_dict(msg.name, msg.position)


# -- reset requests -----------------------------------------------------------------------
# A reset is an rcl_interfaces/srv/SetParameters call whose parameters are the reset's
# fields: every node takes the episode fields; the simulator also the start and, restarted
# in a running graph, the continue fields.

EPISODE_FIELDS = ('seed', 'episode')
START_FIELDS = ('position_m', 'rpy_rad', 'velocity_mps', 'angular_velocity_rad_s')
CONTINUE_FIELDS = ('after_stamp_ns', 'episode_number')


def reset_request(**fields) -> SetParameters.Request:
    return SetParameters.Request(parameters=[parameter(k, v) for k, v in fields.items()])


def parse_reset(request, counts: Sequence[str], vectors: Sequence[str] = ()) -> dict:
    """The fields of a reset request: ``counts`` must be integers >= 0; ``vectors`` are
    passed on for the core to check. A one-line ConfigError names an unknown or bad field."""
    values = {}
    for param in request.parameters:
        value = parameter_value(param)
        if param.name not in counts and param.name not in vectors:
            raise ConfigError(f'reset parameter {param.name!r} is unknown: expected one of '
                              f'{", ".join((*counts, *vectors))}')
        if param.name in counts and (not isinstance(value, int) or isinstance(value, bool)
                                     or value < 0):
            raise ConfigError(f'reset parameter {param.name}={value!r} is invalid: expected '
                              'an integer >= 0')
        values[param.name] = value
    return values


def answer_reset(node: Node, response, error: Exception | None = None):
    """Fill a reset's response: success, or the one-line reason (also logged)."""
    result = SetParametersResult(successful=error is None)
    if error is not None:
        result.reason = str(error)
        node.get_logger().error(f'reset rejected: {error}')
    response.results = [result]
    return response


# -- the learner's side ---------------------------------------------------------------------

class ResetCall:
    """One reset service call and its retries: Fast DDS can drop the answer to a client whose
    response reader it has not matched yet, so a call with no answer after ``answer_s`` is
    made again, ``attempts`` times in all. ``future`` ends with the result
    (SetParametersResult), or a TimeoutError when no attempt was answered."""

    def __init__(self, node: Node, client, request, answer_s: float, attempts: int):
        self.client, self.request = client, request
        self.answer_s, self.attempts_left = answer_s, attempts
        self.future = Future()
        self._call = None
        self._timer = wall_timer(node, min(0.05, answer_s), self._check)
        self._node = node
        self._send()

    def _send(self) -> None:
        self.attempts_left -= 1
        self._sent_at = time.monotonic()
        self._call = self.client.call_async(self.request)
        self._call.add_done_callback(self._answered)

    def _answered(self, call) -> None:
        if call is self._call and not call.cancelled() and not self.future.done():
            self._stop()
            self.future.set_result(call.result().results[0])

    def _check(self) -> None:
        if self.future.done() or time.monotonic() - self._sent_at < self.answer_s:
            return
        self.client.remove_pending_request(self._call)
        if self.attempts_left > 0:
            self._node.get_logger().warning(f'{self.client.srv_name} did not answer within '
                                            f'{self.answer_s:g} s: asking again')
            self._send()
        else:
            self._stop()
            self.future.set_exception(TimeoutError(f'{self.client.srv_name} did not answer '
                                                   'the reset'))

    def cancel(self) -> None:
        if self._call is not None and not self._call.done():
            self.client.remove_pending_request(self._call)
        self._stop()

    def _stop(self) -> None:
        if self._timer is not None:
            self._node.destroy_timer(self._timer)
            self._timer = None


def call_in_order(node: Node, stages, answer_s: float, attempts: int) -> tuple[Future, list]:
    """Make the calls of ``stages`` (each a list of (client, request)) stage after stage: a
    stage's calls go out together, each as a :class:`ResetCall`, and the next stage starts
    once all of them have accepted. The future ends with None once every call has accepted,
    or with a RuntimeError naming a refusal (or the TimeoutError of a call nobody answered).
    The list holds the calls in progress, for :meth:`ResetCall.cancel`."""
    done, current = Future(), []

    def next_stage(index: int) -> None:
        calls = [(client, ResetCall(node, client, request, answer_s, attempts))
                 for client, request in stages[index]]
        current[:] = [call for _, call in calls]
        waiting = set(range(len(calls)))

        def answered(k: int, client, future) -> None:
            if done.done():
                return
            error = future.exception()
            if error is not None:
                done.set_exception(error)
            elif not future.result().successful:
                done.set_exception(RuntimeError(f'{client.srv_name} refused the reset: '
                                                f'{future.result().reason}'))
            else:
                waiting.discard(k)
                if waiting:
                    return
                if index + 1 < len(stages):
                    next_stage(index + 1)
                else:
                    done.set_result(None)
        for k, (client, call) in enumerate(calls):
            call.future.add_done_callback(lambda f, k=k, c=client: answered(k, c, f))
    next_stage(0)
    return done, current


class EpisodeClient:
    """What the clients of both protocols share: the simulator's and the peers' reset
    clients, a reset made in order (the peers, then the simulator, whose first state starts
    the episode) and giving one up."""

    def __init__(self, node: Node, sim_reset: str, peer_resets: Sequence[str],
                 answer_s: float, attempts: int):
        self.node = node
        self.answer_s, self.attempts = answer_s, attempts
        self.sim_reset = node.create_client(SetParameters, sim_reset)
        self.peer_resets = [node.create_client(SetParameters, name) for name in peer_resets]
        self._calls: list[ResetCall] = []
        self.complaints = Complaints(node)

    def _reset(self, peer_request, sim_request) -> Future:
        stages = [[(c, peer_request)] for c in self.peer_resets]
        stages.append([(self.sim_reset, sim_request)])
        done, self._calls = call_in_order(self.node, stages, self.answer_s, self.attempts)
        return done

    def cancel(self) -> None:
        """Give up a reset in progress (its calls get no more retries)."""
        for call in self._calls:
            call.cancel()
        self._calls = []


class LockstepClient(EpisodeClient):
    """The learner's side of the lockstep protocol, shared by the controller node and the graph
    env: the rotor_cmd publisher, the odom (and reward) subscriptions, and the reset clients.
    Odom and reward are taken as bytes and handed over decoded: ``on_odom(stamp_ns, pose,
    twist)``, ``on_reward(stamp_ns, values)``. :meth:`missing` names the endpoints not
    matched yet; :meth:`reset` resets the peers (``peer_resets``, in order) before the
    simulator, whose first state starts the episode; :meth:`command` answers a state with
    rotor speeds stamped with that state's time."""

    def __init__(self, node: Node, on_odom: Callable, on_reward: Callable | None = None,
                 peer_resets: Sequence[str] = (), command_subscribers: int = 1,
                 answer_s: float = 3.0, attempts: int = 3):
        super().__init__(node, SIM_RESET, peer_resets, answer_s, attempts)
        self.command_subscribers = command_subscribers
        self._on_odom, self._on_reward = on_odom, on_reward
        self.cmd_pub = node.create_publisher(JointState, ROTOR_CMD, LOOP_QOS)
        self.odom_sub = node.create_subscription(Odometry, ODOM, self._take_odom, LOOP_SUB_QOS,
                                                 raw=True)
        self.reward_sub = (None if on_reward is None else node.create_subscription(
            JointState, REWARD, self._take_reward, LOOP_SUB_QOS, raw=True))
        self._encoder = rotor_encoder()

    def _take_odom(self, data: bytes) -> None:
        try:
            stamp, pose, twist = decode_state(data)
        except ValueError as exc:
            self.complaints.error(f'odom ignored: {exc}')
            return
        bad = invalid_state_field(pose, twist)
        if bad is not None:  # not the simulator's: it checks what it steps
            self.complaints.error(f'odom at t={stamp * 1e-9:.6f} s ignored: {bad[0]}={bad[1]} '
                                  'is invalid: expected finite numbers')
            return
        self._on_odom(stamp, pose, twist)

    def _take_reward(self, data: bytes) -> None:
        try:
            stamp, values = decode_reward(data)
        except ValueError as exc:
            self.complaints.error(f'reward ignored: {exc}')
            return
        self._on_reward(stamp, values)

    def missing(self) -> list[str]:
        """What the graph does not offer yet, for a one-line error."""
        checks = [('simulator odom publisher', self.odom_sub.get_publisher_count() > 0),
                  ('simulator rotor_cmd subscriber(s)',
                   self.cmd_pub.get_subscription_count() >= self.command_subscribers),
                  ('simulator reset service', self.sim_reset.service_is_ready())]
        if self.reward_sub is not None:
            checks.append(('reward node reward publisher',
                           self.reward_sub.get_publisher_count() > 0))
        checks += [(f'{c.srv_name} service', c.service_is_ready()) for c in self.peer_resets]
        return [name for name, ok in checks if not ok]

    def reset(self, peer_fields: dict, sim_fields: dict) -> Future:
        """Reset the peers one after the other, then the simulator; the future ends with None
        once all have accepted, or with a RuntimeError naming a refusal (or the TimeoutError
        of a call nobody answered). Call it only after the command's known subscribers are
        matched (``wait_for_known_subscribers``), so an observer gets the episode whole."""
        return self._reset(reset_request(**peer_fields), reset_request(**sim_fields))

    def command(self, rad_s, stamp_ns: int) -> bytes:
        """Publish the rotor speeds (rad/s) for the state stamped ``stamp_ns``; returns the
        message's bytes (publish them again to re-send the command)."""
        data = self._encoder.encode(stamp_ns, rad_s)
        self.cmd_pub.publish(data)
        return data


# -- the fleet protocol ---------------------------------------------------------------------
# One node set steps a fleet of K vehicles; every message of a step carries the whole fleet
# (docs/design.md §2). Vehicle i of fleet j is vehicle j*K + i of the graph, named quad_<n>,
# its body frame quad_<n>/base_link; the fleet's nodes live in /fleet_<j>.

FLEET_STATE = 'fleet/state'
FLEET_COMMAND = 'fleet/rotor_cmd'
FLEET_REWARD = 'fleet/reward'
FLEET_DISTURBANCE = 'fleet/disturbance'
FLEET_EPISODE = 'fleet/episode'
FLEET_REWARD_DESCRIPTION = 'fleet/reward/description'
FLEET_RESET = 'fleet/reset'
FLEET_REWARD_RESET = 'fleet/reward/reset'
FLEET_DISTURBANCE_RESET = 'fleet/disturbance/reset'
FLEET_RESET_FIELDS = ('vehicles', 'seed', 'episode')


def fleet_namespace(index: int) -> str:
    """The namespace of the index-th fleet's node set."""
    return f'/fleet_{index}'


def is_fleet_namespace(namespace: str) -> bool:
    """Whether a namespace is a fleet's (``.../fleet_<j>``, as fleet_namespace names them)."""
    return re.fullmatch(r'(.*/)?fleet_\d+', namespace.rstrip('/')) is not None


def vehicle_name(index: int) -> str:
    """The graph's index-th vehicle (env index ``j K + i``)."""
    return f'quad_{index}'


class FleetLayout:
    """The names and message layouts of one fleet: ``count`` vehicles numbered from ``first``.
    States and rewards list the vehicles they move (all of them for a step, those reset for a
    reset); commands always hold the whole fleet. Encoders of the whole fleet are built once,
    those of a subset when first needed (resets)."""

    def __init__(self, first: int, count: int, world_frame: str = 'world'):
        if count < 1 or first < 0:
            raise ValueError(f'a fleet of {count} vehicles from {first} is invalid: expected '
                             'at least one vehicle, numbered from 0 or more')
        self.first, self.count, self.world_frame = first, count, world_frame
        self.vehicles = [vehicle_name(first + i) for i in range(count)]
        self.frames = [f'{v}/base_link' for v in self.vehicles]
        self._index = {frame: i for i, frame in enumerate(self.frames)}
        self.command_names = [f'{v}/{r}' for v in self.vehicles for r in ROTOR_NAMES]
        self._reward_index = {f'{v}/{REWARD_NAMES[0]}': i for i, v in enumerate(self.vehicles)}
        self.command = cdr.JointStateEncoder(self.command_names, 'velocity', 4 * count)
        # The whole fleet's state and reward, for the decoders' fast path.
        self._all = tuple(range(count))
        self._state_all = cdr.MultiDofEncoder(self.frames, world_frame, ('transforms', 'twist'))
        self._reward_all = cdr.JointStateEncoder(
            [f'{v}/{name}' for v in self.vehicles for name in REWARD_NAMES], 'position',
            count * len(REWARD_NAMES))
        self._states: dict[tuple, cdr.MultiDofEncoder] = {self._all: self._state_all}
        self._disturbances: dict[tuple, cdr.MultiDofEncoder] = {}
        self._rewards: dict[tuple, cdr.JointStateEncoder] = {self._all: self._reward_all}

    def _encoder(self, cache: dict, indices: tuple, make):
        enc = cache.get(indices)
        if enc is None:
            if len(cache) >= 256:
                cache.clear()
            enc = cache[indices] = make(indices)
        return enc

    def _indices(self, names, what: str) -> list[int]:
        try:
            indices = [self._index[name] for name in names]
        except KeyError as exc:
            raise ValueError(f'{what} names vehicle frame {exc.args[0]!r}, which is not in this '
                             f'fleet: expected some of {self.frames[0]} .. '
                             f'{self.frames[-1]}') from None
        if len(set(indices)) != len(indices):
            raise ValueError(f'{what} names a vehicle twice: {list(names)}')
        return indices

    # state: pose (world) and body twist of each vehicle it moves
    def encode_state(self, stamp_ns: int, indices, poses, twists) -> bytes:
        enc = self._encoder(self._states, tuple(indices), lambda ix: cdr.MultiDofEncoder(
            [self.frames[i] for i in ix], self.world_frame, ('transforms', 'twist')))
        return enc.encode(stamp_ns, transforms=poses, twist=twists)

    def decode_state(self, data):
        """(stamp ns, vehicle indices, poses (n, 7), body twists (n, 6)); a one-line
        ValueError for anything else."""
        hit = self._state_all.match(data)
        if hit is not None:
            return hit[0], list(self._all), hit[1]['transforms'], hit[1]['twist']
        stamp, _, names, arrays = cdr.decode_multi_dof(data, FLEET_STATE)
        indices = self._indices(names, FLEET_STATE)
        if len(arrays['transforms']) != len(names) or len(arrays['twist']) != len(names):
            raise ValueError(f'{FLEET_STATE} without a pose and a twist for each of its '
                             f'{len(names)} vehicles is invalid')
        return stamp, indices, arrays['transforms'], arrays['twist']

    # command: every vehicle's rotor speeds, rad/s
    def decode_command(self, data):
        """(stamp ns, rotor speeds (K, 4) rad/s); a one-line ValueError for anything else."""
        hit = self.command.match(data)
        if hit is None:
            stamp, _, names, _, velocity, _ = cdr.decode_joint_state(data, FLEET_COMMAND)
            if names != self.command_names or len(velocity) != 4 * self.count:
                raise ValueError(f'{FLEET_COMMAND} with {len(names)} names and {len(velocity)} '
                                 f'speeds is invalid: expected {self.command_names[0]} .. '
                                 f'{self.command_names[-1]} ({4 * self.count}) with a speed each')
            hit = stamp, velocity
        return hit[0], np.asarray(hit[1], float).reshape(self.count, 4)

    # reward: one REWARD_NAMES record per vehicle it answers
    def encode_reward(self, stamp_ns: int, indices, records) -> bytes:
        enc = self._encoder(self._rewards, tuple(indices), lambda ix: cdr.JointStateEncoder(
            [f'{self.vehicles[i]}/{name}' for i in ix for name in REWARD_NAMES], 'position',
            len(ix) * len(REWARD_NAMES)))
        return enc.encode(stamp_ns, np.asarray(records, float).ravel().tolist())

    def decode_reward(self, data):
        """(stamp ns, vehicle indices, records (n, len(REWARD_NAMES)))."""
        width = len(REWARD_NAMES)
        hit = self._reward_all.match(data)
        if hit is not None:
            return hit[0], list(self._all), np.asarray(hit[1]).reshape(self.count, width)
        stamp, _, names, position, _, _ = cdr.decode_joint_state(data, FLEET_REWARD)
        if len(names) % width or len(position) != len(names):
            raise ValueError(f'{FLEET_REWARD} with {len(names)} names and {len(position)} '
                             f'values is invalid: expected {width} named values per vehicle')
        try:
            indices = [self._reward_index[name] for name in names[::width]]
        except KeyError as exc:
            raise ValueError(f'{FLEET_REWARD} names {exc.args[0]!r}, which is not a reward of '
                             'this fleet') from None
        expected = [f'{self.vehicles[i]}/{n}' for i in indices for n in REWARD_NAMES]
        if names != expected:
            raise ValueError(f'{FLEET_REWARD} names are invalid: expected <vehicle>/'
                             f'{", ".join(REWARD_NAMES)} per vehicle')
        return stamp, indices, np.asarray(position, float).reshape(len(indices), width)

    # disturbance: force and torque (wrench) and wind velocity (twist.linear), world frame
    def encode_disturbance(self, stamp_ns: int, indices, wrenches, winds) -> bytes:
        enc = self._encoder(self._disturbances, tuple(indices), lambda ix: cdr.MultiDofEncoder(
            [self.frames[i] for i in ix], self.world_frame, ('twist', 'wrench')))
        winds = np.asarray(winds, float)
        return enc.encode(stamp_ns, twist=np.hstack([winds, np.zeros_like(winds)]),
                          wrench=wrenches)

    def decode_disturbance(self, data):
        """(stamp ns, vehicle indices, wrenches (n, 6): force, torque; winds (n, 3))."""
        stamp, _, names, arrays = cdr.decode_multi_dof(data, FLEET_DISTURBANCE)
        indices = self._indices(names, FLEET_DISTURBANCE)
        if len(arrays['wrench']) != len(names) or len(arrays['twist']) != len(names):
            raise ValueError(f'{FLEET_DISTURBANCE} without a wrench and a wind (twist) for '
                             f'each of its {len(names)} vehicles is invalid')
        return stamp, indices, arrays['wrench'], arrays['twist'][:, :3]


def screen_fleet_state(complaints, layout: FleetLayout, data, last_ns: int, consequence: str):
    """(stamp, indices, poses, twists) of a fleet state that may be used, else None after one
    line to ``complaints``: a state that cannot be read, is not newer than ``last_ns``, or has
    a NaN or infinite pose or twist (the vehicle and the field named)."""
    try:
        t, indices, poses, twists = layout.decode_state(data)
    except ValueError as exc:
        complaints.error(f'{FLEET_STATE} rejected: {exc}: {consequence}')
        return None
    if t <= last_ns:
        complaints.warning(f'stale {FLEET_STATE}: header.stamp={t * 1e-9:.9f} s is not newer '
                           f'than the last (t={last_ns * 1e-9:.9f} s): {consequence}')
        return None
    if not (np.isfinite(poses).all() and np.isfinite(twists).all()):
        row = int(np.flatnonzero(~(np.isfinite(poses).all(1) & np.isfinite(twists).all(1)))[0])
        name, values = invalid_state_field(poses[row].tolist(), twists[row].tolist())
        complaints.error(f'{FLEET_STATE} at t={t * 1e-9:.6f} s rejected: '
                         f'{layout.frames[indices[row]]} {name}={values} is invalid: '
                         f'expected finite numbers: {consequence}')
        return None
    return t, indices, poses, twists


def fleet_reset_request(indices, seeds, episodes=None, positions=None,
                        after_stamp_ns: int | None = None) -> SetParameters.Request:
    """A fleet reset: which vehicles (indices in the fleet), each one's seed, and for the
    observers its episode number, for the simulator its start position (and, restarted in a
    running graph, the stamp its sim time goes on from)."""
    params = [integer_array_parameter('vehicles', indices),
              integer_array_parameter('seed', seeds)]
    if episodes is not None:
        params.append(integer_array_parameter('episode', episodes))
    if positions is not None:
        params.append(parameter('position_m', np.asarray(positions, float).ravel().tolist()))
    if after_stamp_ns is not None:
        params.append(parameter('after_stamp_ns', int(after_stamp_ns)))
    return SetParameters.Request(parameters=params)


def parse_fleet_reset(request, count: int, positions: bool = False) -> dict:
    """The fields of a fleet reset as lists per vehicle (``vehicles``, ``seed``, ``episode``
    and, with ``positions`` (the simulator's), ``position_m`` as 3-lists and the optional
    ``after_stamp_ns``); a one-line ConfigError names a bad or unknown field."""
    fields = FLEET_RESET_FIELDS + (('position_m', 'after_stamp_ns') if positions else ())
    values = {}
    for param in request.parameters:
        if param.name not in fields:
            raise ConfigError(f'reset parameter {param.name!r} is unknown: expected one of '
                              f'{", ".join(fields)}')
        values[param.name] = parameter_value(param)
    vehicles = values.get('vehicles')
    if (not isinstance(vehicles, list) or not vehicles
            or not all(isinstance(v, int) and 0 <= v < count for v in vehicles)
            or len(set(vehicles)) != len(vehicles)):
        raise ConfigError(f'reset parameter vehicles={vehicles!r} is invalid: expected distinct '
                          f'vehicle indices in 0..{count - 1}')
    for name in ('seed', 'episode'):
        value = values.get(name, [0] * len(vehicles))
        if (not isinstance(value, list) or len(value) != len(vehicles)
                or not all(isinstance(v, int) and v >= 0 for v in value)):
            raise ConfigError(f'reset parameter {name}={value!r} is invalid: expected one '
                              f'integer >= 0 per vehicle ({len(vehicles)})')
        values[name] = value
    after = values.get('after_stamp_ns', 0)
    if not isinstance(after, int) or isinstance(after, bool) or after < 0:
        raise ConfigError(f'reset parameter after_stamp_ns={after!r} is invalid: expected an '
                          'integer >= 0')
    if positions and 'position_m' in values:
        flat = values['position_m']
        if not isinstance(flat, list) or len(flat) != 3 * len(vehicles):
            raise ConfigError(f'reset parameter position_m={flat!r} is invalid: expected 3 '
                              f'numbers per vehicle ({3 * len(vehicles)})')
        values['position_m'] = [flat[3 * i:3 * i + 3] for i in range(len(vehicles))]
    return values


class FleetClient(EpisodeClient):
    """The controller's side of the fleet protocol, as :class:`LockstepClient` is of the
    per-vehicle one: the ``fleet/rotor_cmd`` publisher, the ``fleet/state`` subscription and
    the fleet reset clients of the fleet in the node's namespace. A state of the whole fleet is
    handed over decoded: ``on_state(stamp_ns, poses (K, 7), twists (K, 6))``. :meth:`reset`
    starts every vehicle's episode, vehicle i seeded as one vehicle flown alone with seed
    ``seed + first + i`` would be; :meth:`command` answers a state with every vehicle's rotor
    speeds."""

    def __init__(self, node: Node, layout: FleetLayout, on_state: Callable,
                 peer_resets: Sequence[str] = (), command_subscribers: int = 1,
                 answer_s: float = 3.0, attempts: int = 3):
        super().__init__(node, FLEET_RESET, peer_resets, answer_s, attempts)
        self.layout = layout
        self.command_subscribers = command_subscribers
        self._on_state = on_state
        self.cmd_pub = node.create_publisher(JointState, FLEET_COMMAND, LOOP_QOS)
        self.state_sub = node.create_subscription(MultiDOFJointState, FLEET_STATE,
                                                  self._take_state, LOOP_SUB_QOS, raw=True)

    def _take_state(self, data: bytes) -> None:
        got = screen_fleet_state(self.complaints, self.layout, data, -1, 'ignored')
        if got is None:
            return
        stamp, indices, poses, twists = got
        if len(indices) != self.layout.count:  # not a whole fleet's: the controller's are
            self.complaints.error(f'{FLEET_STATE} at t={stamp * 1e-9:.6f} s ignored: it moves '
                                  f'{len(indices)} of the fleet\'s {self.layout.count} vehicles')
            return
        order = np.argsort(indices)
        self._on_state(stamp, poses[order], twists[order])

    def missing(self) -> list[str]:
        """What the graph does not offer yet, for a one-line error."""
        checks = [('fleet simulator state publisher', self.state_sub.get_publisher_count() > 0),
                  ('fleet simulator rotor_cmd subscriber(s)',
                   self.cmd_pub.get_subscription_count() >= self.command_subscribers),
                  ('fleet simulator reset service', self.sim_reset.service_is_ready())]
        checks += [(f'{c.srv_name} service', c.service_is_ready()) for c in self.peer_resets]
        return [name for name, ok in checks if not ok]

    def reset(self, peer_fields: dict, sim_fields: dict) -> Future:
        """As :meth:`LockstepClient.reset`, for every vehicle of the fleet: the fields
        ``seed`` and ``episode`` become per-vehicle lists (the simulator is handed each
        vehicle's episode seed, as the one-vehicle simulator draws it)."""
        vehicles = list(range(self.layout.count))

        def request(fields: dict, simulator: bool) -> SetParameters.Request:
            seeds = [fields.get('seed', 0) + self.layout.first + i for i in vehicles]
            episodes = [fields.get('episode', 0)] * len(vehicles)
            if simulator:
                seeds = [episode_seed(s, e) for s, e in zip(seeds, episodes)]
            return fleet_reset_request(vehicles, seeds, episodes)
        return self._reset(request(peer_fields, False), request(sim_fields, True))

    def command(self, rad_s, stamp_ns: int) -> bytes:
        """Publish every vehicle's rotor speeds ((K, 4) rad/s) for the state stamped
        ``stamp_ns``; returns the message's bytes."""
        data = self.layout.command.encode(stamp_ns, np.asarray(rad_s, float).ravel().tolist())
        self.cmd_pub.publish(data)
        return data
