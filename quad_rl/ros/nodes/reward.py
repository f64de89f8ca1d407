"""reward node: the training reward of every state on ``odom``, made by
:class:`quad_rl.control.reward.MultiPidReward` in the mode that the one ``mode`` parameter selects.

Interface (the contract users, the learner and the recorder rely on):

* ``reward`` (sensor_msgs/JointState, reliable, volatile: LOOP_QOS), one message per new state
  on ``odom`` (a stamp newer than every earlier one), published after that state arrived:

  - ``header.stamp``: the odom's ``header.stamp`` (sim time of the step);
  - ``name``: ``REWARD_NAMES`` (quad_rl.ros.protocol) = reward, env_reward, q_0..q_4,
    weight_0..weight_4;
  - ``position``: the values in that order, float64: the training reward and D_t = 2 - e_t^k
    (both in [q_min, 2]), each PID evaluator's Q_t^i (in [q_min, 2]) and the weight of each
    Q in the reward (``RewardOutput.weights``: zeros in env mode, one-hot in single_pid, 1/5 in
    mean_pid, the softmin or attention weights otherwise); ``velocity`` and ``effort`` empty.

  JointState is used as a stamped list of named float64 values because no custom message can
  be built here. The episode's first state (the first odom after ``reward/reset``) gets a
  reward too: it starts the evaluators' integral and motion terms, as ``HoverEnv.reset()``
  steps the reward on the initial state; a learner ignores that value. A state with a NaN
  or infinite pose or twist value, or one not newer than the last state (stale), gets no
  message (one log line) and leaves the evaluators untouched.
* ``reward/description`` (std_msgs/String, reliable, transient local, depth 1): JSON of
  ``MultiPidReward.describe()`` plus ``"reset": {"seed", "episode"}`` of the last reset (null
  before the first), published at start and after every reset, so a bag or a late joiner
  knows how its rewards were made.
* ``reward/reset`` (rcl_interfaces/srv/SetParameters, optional integer parameters ``seed`` and
  ``episode``): starts an episode (evaluators reset; learned mode flushes the ended episode's
  return-to-go targets into its buffer). The next odom is the episode's first state, so call
  it before the simulator's ``reset``, as the controller does with ``reset_reward:=true``.
  The service is offered only once the ``odom`` subscription has matched a publisher, so a
  peer that waits for the service does not reset the simulator while this node is deaf.

Parameters are those of :class:`RewardConfig` plus :class:`RewardNodeConfig`, fixed at start.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import rclpy.logging
from nav_msgs.msg import Odometry
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from quad_rl.config import ConfigError, field, first_line, require
from quad_rl.files import write_atomically
from quad_rl.control.reward import MultiPidReward, RewardConfig
from quad_rl.ros.params import ConfigNode, declare_config, reject_unknown_parameters
from quad_rl.ros.protocol import (EPISODE_FIELDS, LATCHED_QOS, LOOP_QOS, LOOP_SUB_QOS, ODOM,
                                  REWARD, REWARD_DESCRIPTION, REWARD_RESET, answer_reset,
                                  parse_reset, reward_encoder, reward_record, screen_state)
from quad_rl.ros.runtime import (Complaints, one_torch_thread, run_node,
                                 wait_for_known_subscribers, wall_timer)


@dataclasses.dataclass
class RewardNodeConfig:
    """Parameters of the reward node beyond the reward itself."""

    weights_path: str = field('', 'learned mode: file of the attention weights and learner '
                              'state (not the per-episode evaluator state), loaded at start '
                              'if it exists and saved (atomically) on shutdown; empty = '
                              'neither')
    reward_subscribers: int = field(0, low=0,
                                    doc='At an episode start (reward/reset), wait (up to 2 s) '
                                        'until reward has this many matched subscribers, e.g. '
                                        '1: the learner, whose discovery of us may finish '
                                        'first.')

    def validate(self) -> None:
        require(isinstance(self.weights_path, str), 'weights_path', self.weights_path,
                'a file path or an empty string')
        require(isinstance(self.reward_subscribers, int) and self.reward_subscribers >= 0,
                'reward_subscribers', self.reward_subscribers, 'an integer >= 0')


def mode_summary(cfg: RewardConfig, node_cfg: RewardNodeConfig) -> str:
    """One line: the mode and the parameters that shape its rewards."""
    parts = [f'mode={cfg.mode}', f'target_position_m={cfg.target_position_m}',
             f'dt_s={cfg.dt_s:g}', f'k_exponent={cfg.k_exponent:g}', f'kp={cfg.kp}',
             f'ki={cfg.ki}', f'kd={cfg.kd}', f'integral_clip={cfg.integral_clip:g}',
             f'q_min={cfg.q_min:g}']
    if cfg.mode == 'single_pid':
        parts.append(f'single_pid_index={cfg.single_pid_index}')
    elif cfg.mode == 'softmin':
        parts.append(f'softmin_temperature={cfg.softmin_temperature:g}')
    elif cfg.mode in ('frozen', 'learned'):
        parts += [f'heads={cfg.heads}', f'embed_dim={cfg.embed_dim}', f'seed={cfg.seed}',
                  f'consensus_init={cfg.consensus_init}']
    if cfg.mode == 'learned':
        parts += [f'learning_rate={cfg.learning_rate:g}',
                  f'learned_discount={cfg.learned_discount:g}',
                  f'learned_horizon_steps={cfg.learned_horizon_steps}',
                  f'learned_buffer_size={cfg.learned_buffer_size}',
                  f'learned_batch_size={cfg.learned_batch_size}',
                  f'learned_update_every={cfg.learned_update_every}',
                  f'learned_grad_clip={cfg.learned_grad_clip:g}',
                  f'weights_path={node_cfg.weights_path!r}']
    return ' '.join(parts)


class RewardNode(ConfigNode):
    """Answers every new state on ``odom`` with its reward on ``reward`` (see the module
    docstring for the topics, the service and the message layout)."""

    def __init__(self, **kwargs):
        super().__init__('reward', **kwargs)
        self.complaints = Complaints(self)
        # Read-only: a reward that changed mid-run would make one run's rewards incomparable.
        self.cfg = declare_config(self, RewardConfig, read_only=True)
        self.node_cfg = declare_config(self, RewardNodeConfig, read_only=True)
        reject_unknown_parameters(self)
        self.reward = MultiPidReward(self.cfg)
        self._weights_path = (Path(self.node_cfg.weights_path).expanduser()
                              if self.node_cfg.weights_path and self.cfg.mode == 'learned'
                              else None)
        if self._weights_path is not None and self._weights_path.exists():
            self._load_weights(self._weights_path)
        self._last_stamp = 0  # every state is after it: a reset takes one control period
        self._last_reset: dict | None = None
        self._saved = False
        self._encoder = reward_encoder()
        self._reward_pub = self.create_publisher(JointState, REWARD, LOOP_QOS)
        self._description_pub = self.create_publisher(String, REWARD_DESCRIPTION, LATCHED_QOS)
        self._odom_sub = self.create_subscription(Odometry, ODOM, self._on_odom, LOOP_SUB_QOS,
                                                  raw=True)
        self._reset_service = None
        self._match_timer = wall_timer(self, 0.02, self._offer_reset)
        self._publish_description()
        log = self.get_logger()
        log.info(f'reward ready: {mode_summary(self.cfg, self.node_cfg)}')
        if self.node_cfg.weights_path and self.cfg.mode != 'learned':
            log.warning(f'weights_path={self.node_cfg.weights_path!r} is ignored: only '
                        f'learned mode has weights to save (mode={self.cfg.mode})')
        elif self.cfg.mode == 'learned' and self._weights_path is None:
            log.info('weights_path is empty: the learned attention is not saved')

    # -- parameters and weights ------------------------------------------------------

    def _load_weights(self, path: Path) -> None:
        import torch
        try:
            state = torch.load(path, map_location='cpu', weights_only=True)
            self.reward.load_state_dict(state)
        except ConfigError as exc:
            raise ConfigError(f'weights_path={str(path)!r} is invalid: {exc}') from None
        except Exception as exc:  # torch.load and load_state_dict raise many kinds
            raise ConfigError(f'weights_path={str(path)!r} is invalid: cannot load it '
                              f'({type(exc).__name__}: {first_line(exc)})') from None
        learner = self.reward.learner
        self.get_logger().info(f'loaded learned attention from {path} ({learner.updates} '
                               f'updates, {learner.samples} samples)')

    def save_weights(self) -> None:
        """Write the learned attention and learner state to ``weights_path`` atomically and
        synced to disk; no-op without a path."""
        if self._weights_path is None:
            return
        state = self.reward.state_dict()
        # Plain lists, so the file loads with torch.load(weights_only=True).
        state['learner']['pending_q'] = [q.tolist() for q in state['learner']['pending_q']]
        path = self._weights_path
        log = self._shutdown_safe_logger()
        import torch
        try:
            write_atomically(path, lambda tmp: torch.save(state, tmp), sync=True)
        except OSError as exc:
            log.error(f'cannot save learned attention to {path}: {exc}')
            return
        learner = self.reward.learner
        log.info(f'saved learned attention to {path} ({learner.updates} updates, '
                 f'{learner.samples} samples)')

    def _shutdown_safe_logger(self):
        # After Ctrl-C or SIGTERM the context is gone and the node's logger would also fail
        # to publish to /rosout (an extra warning line); a child logger only prints.
        if self.context.ok():
            return self.get_logger()
        return rclpy.logging.get_logger(f'{self.get_logger().name}.weights')

    # -- episode protocol ------------------------------------------------------------

    def _offer_reset(self) -> None:
        if self._odom_sub.get_publisher_count() > 0:
            self._match_timer.cancel()
            self._reset_service = self.create_service(SetParameters, REWARD_RESET,
                                                      self._on_reset)

    def _on_reset(self, request, response):
        try:
            values = parse_reset(request, EPISODE_FIELDS)
        except ConfigError as exc:
            return answer_reset(self, response, exc)
        self.reward.reset()
        self._last_reset = {name: values.get(name) for name in EPISODE_FIELDS}
        wait_for_known_subscribers(self, (self._reward_pub, self._description_pub),
                                   at_least={self._reward_pub: self.node_cfg.reward_subscribers})
        self._publish_description()
        return answer_reset(self, response)

    def _publish_description(self) -> None:
        info = self.reward.describe()
        info['reset'] = self._last_reset
        self._description_pub.publish(String(data=json.dumps(info)))

    # -- lockstep --------------------------------------------------------------------

    def _on_odom(self, data: bytes) -> None:
        # A second simulator or a replay can send old states; a broken one never reaches the
        # evaluators.
        t, pose, _, usable = screen_state(self.complaints, data, self._last_stamp, 'no reward')
        if not usable:
            return
        self._last_stamp = t
        try:
            out = self.reward.step(pose[:3])
        except (ValueError, FloatingPointError) as exc:
            self.complaints.error(f'no reward for the odom at t={t * 1e-9:.6f} s: {exc}')
            return
        self._reward_pub.publish(self._encoder.encode(t, reward_record(out)))

    def destroy_node(self):
        if not self._saved:
            self._saved = True
            self.save_weights()
        return super().destroy_node()


def main(args=None):
    sys.exit(run_node(lambda: one_torch_thread(RewardNode()), args))
