"""The peer nodes of one lockstep env (simulator, reward, disturbance) and their supervision:
started in this process (``composed``), as the installed executables (``processes``) or left
to someone else (``external``); watched through their processes and parameter-service probes;
restarted when the env's ``on_node_loss`` asks for it."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import time
from pathlib import Path
from typing import Callable

from rcl_interfaces.srv import GetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.task import Future

from quad_rl.disturbances.params import flatten_parameters
from quad_rl.hosts import configured_peers
from quad_rl.sim.hover_env import HoverTaskConfig
from quad_rl.sim.physics import SimConfig
from quad_rl.processes import NodeLost, node_processes, ros_environment, start_node_process
from quad_rl.ros.graph import node_executable, params_args
from quad_rl.control.reward import RewardConfig
from quad_rl.ros.nodes.disturbance import DisturbanceNode
from quad_rl.ros.nodes.reward import RewardNode
from quad_rl.ros.nodes.simulator import SimulatorNode

GRAPH_MODES = ('composed', 'processes', 'external')
PEER_NODES = {'simulator': SimulatorNode, 'reward': RewardNode, 'disturbance': DisturbanceNode}


def node_set_parameters(task: HoverTaskConfig, sim: SimConfig, reward: RewardConfig | None,
                        disturbance: dict | None, publish_clock: bool = True
                        ) -> dict[str, dict]:
    """The parameters of one env's node set (simulator, reward, and disturbance when
    ``disturbance`` holds its parameters), by node name: what the env gives the nodes it
    starts, and what ``quad-rl serve`` gives those it starts for a learner elsewhere."""
    sim_params = {f.name: getattr(sim, f.name) for f in dataclasses.fields(SimConfig)}
    sim_params['wait_for_disturbance'] = bool(disturbance)
    sim_params['publish_clock'] = publish_clock  # one simulator per graph: docs/design.md §3
    # The learner, the reward node and the disturbance node listen to odom, the learner to
    # reward: an episode's first state and reward, published once, must reach them.
    sim_params['odom_subscribers'] = 3 if disturbance else 2
    reward = dataclasses.replace(reward or RewardConfig(mode='env'),
                                 target_position_m=list(task.target_position_m),
                                 dt_s=sim.ctrl_dt_s)
    params = {'simulator': sim_params,
              'reward': dict(dataclasses.asdict(reward), reward_subscribers=1)}
    if disturbance:
        params['disturbance'] = dict(flatten_parameters(disturbance),
                                     ctrl_freq_hz=sim.ctrl_freq_hz, pyb_freq_hz=sim.pyb_freq_hz)
    return params


def node_set_commands(params: dict[str, dict], namespace: str | None,
                      executables: dict[str, str] | None = None) -> dict[str, list[str]]:
    """The command lines of a node set's processes (the installed executables, by default
    named as the nodes), by node name."""
    executables = executables or {}
    return {name: [str(node_executable(executables.get(name, name)))]
            + params_args(overrides=values, namespace=namespace)
            for name, values in params.items()}


class Peers:
    """``params`` maps each peer's node name to its parameters; ``nodes`` and ``executables``
    give each name's node class (composed) and executable (processes), by default the
    per-vehicle nodes'. ``lost`` holds the short names
    of the peers found lost and not yet back; ``processes`` the live processes this object
    started (graph ``processes``), ``commands`` the command lines that started them."""

    def __init__(self, node: Node, params: dict[str, dict], mode: str, executor,
                 log_dir: Path | None = None, nodes: dict | None = None,
                 executables: dict[str, str] | None = None):
        if mode not in GRAPH_MODES:
            raise ValueError(f'mode={mode!r} is invalid: expected one of {GRAPH_MODES}')
        self.node = node
        self._stack = contextlib.ExitStack()
        self._nodes: list[Node] = []
        self.processes: dict[str, object] = {}
        self.commands: dict[str, list[str]] = {}
        namespace = node.get_namespace()
        ns = {'namespace': namespace} if namespace != '/' else {}
        if mode == 'composed':
            for name, values in params.items():
                peer = (nodes or PEER_NODES)[name](context=node.context, parameter_overrides=[
                    Parameter(k, value=v) for k, v in values.items()], **ns)
                self._nodes.append(peer)
                executor.add_node(peer)
        elif mode == 'processes':
            self.commands = node_set_commands(params, ns.get('namespace'), executables)
            self._env = ros_environment(int(node.context.get_domain_id()))
            self._log_dir = log_dir
            self._procs = self._stack.enter_context(node_processes(
                list(self.commands.values()), self._env, log_dir))
            self.processes = dict(zip(self.commands, self._procs))
        # Fully qualified names (for the log) and liveness probes: every rclpy node serves
        # get_parameters, and a dead one cannot answer.
        prefix = namespace.rstrip('/')
        self.names = {name: f'{prefix}/{name}' for name in params}
        self._probes = {name: node.create_client(GetParameters, f'{fqn}/get_parameters')
                        for name, fqn in self.names.items()}
        self.lost: list[str] = []
        self._lost_at = 0.0

    def probe(self, names) -> dict[str, Future]:
        return {name: self._probes[name].call_async(GetParameters.Request()) for name in names}

    def drop(self, probes: dict[str, Future]) -> None:
        """Forget the probes that got no answer."""
        for name, f in probes.items():
            if not f.done():
                self._probes[name].remove_pending_request(f)

    def lose(self, names, detail: str) -> NodeLost:
        """Remember the lost peers (short names) and return the error naming them."""
        self.lost = sorted(set(self.lost) | set(names))
        self._lost_at = time.monotonic()
        return NodeLost([self.names[n] for n in names], detail)

    def check_processes(self, what: str) -> None:
        """NodeLost for the processes started here that have exited."""
        gone = {name: proc.returncode for name, proc in self.processes.items()
                if proc.poll() is not None}
        if gone:
            for name in gone:
                del self.processes[name]
            status = ', '.join(str(s) for s in gone.values())
            raise self.lose(list(gone), f'its process exited (status {status}) while the env '
                            f'waited for {what}')

    def _restart(self, names) -> None:
        """Start again (same command) the lost processes started here, first killing any that
        still runs; the others are someone else's to restart."""
        for name in names:
            if name not in self.commands:
                continue
            old = self.processes.pop(name, None)
            if old is not None and old.poll() is None:
                os.killpg(old.pid, signal.SIGKILL)
                old.wait()
            proc = start_node_process(self.commands[name], self._env, self._log_dir,
                                      append=True)
            self._procs.append(proc)  # node_processes stops it with the others
            self.processes[name] = proc
            self.node.get_logger().info(f'restarted {self.names[name]} (pid {proc.pid})')

    def await_return(self, policy: str, node_wait_s: float, spin: Callable, ok: Callable) -> list:
        """Wait up to ``node_wait_s`` (from the loss) for every lost peer to answer a probe
        again, restarting first those started here when ``policy`` is restart; NodeLost if
        one does not come back. ``spin(timeout_s)`` runs the executor, ``ok()`` is false once
        the context is shut down. Returns the names that came back."""
        names = list(self.lost)
        restarted = {}
        if policy == 'restart':
            self._restart(names)
            restarted = {n: self.processes[n] for n in names if n in self.processes}
        deadline = self._lost_at + node_wait_s
        pending = set(names)
        while pending:
            if not ok():
                raise KeyboardInterrupt
            for name, proc in restarted.items():
                if proc.poll() is not None:
                    self.processes.pop(name, None)
                    raise NodeLost([self.names[name]], f'restarted, but its process exited '
                                   f'again (status {proc.returncode})')
            probes = self.probe(sorted(pending))
            round_end = min(time.monotonic() + 0.5, deadline)
            while time.monotonic() < round_end and not all(f.done() for f in probes.values()):
                spin(0.05)
            pending -= {name for name, f in probes.items() if f.done()}
            self.drop(probes)
            if pending and time.monotonic() >= deadline:
                raise NodeLost([self.names[n] for n in sorted(pending)],
                               f'it did not come back within node_wait_s={node_wait_s:g} s '
                               f'(on_node_loss={policy})')
        # It answers: give discovery between it and the other peers a moment to settle.
        settle = time.monotonic() + 0.5
        while time.monotonic() < settle:
            spin(0.05)
        self.node.get_logger().info(
            f'{", ".join(self.names[n] for n in names)} answers again after '
            f'{time.monotonic() - self._lost_at:.1f} s: a new episode starts')
        self.lost = []
        return names

    def close(self) -> None:
        for peer in self._nodes:
            peer.destroy_node()
        self._nodes = []
        self._stack.close()


def _text(what) -> str:
    return what() if callable(what) else what


class StartMissed(TimeoutError):
    """Every peer answers, but the episode's first state or its reward did not come: a node
    that (re)joined had not yet matched the one it listens to, and what was published meanwhile
    is lost to it. The reset is made again, to the same start (the envs' reset does)."""


class PeerWaits:
    """Waiting on a node set while watching it, shared by the per-vehicle env and a fleet's
    link: needs ``context``, ``executor``, ``peers``, ``step_timeout_s`` and
    ``answer_timeout_s``."""

    def _spin(self, future: Future, timeout_s: float = 0.1) -> None:
        # spin_once until done, not spin_until_future_complete: rclpy's EventsExecutor leaks
        # one Python object per spin_until_future_complete call (the py::cpp_function it adds
        # as the future's done callback): +35 MB per million steps (bench/bench_soak.py).
        deadline = time.monotonic() + timeout_s
        try:
            while not future.done() and self.context.ok():
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    break
                self.executor.spin_once(timeout_sec=remaining)
        except Exception:
            # A signal shuts the context down under the executor, which may then fail in
            # the middle of a callback: that is an interrupt, not an error of the graph.
            if not self.context.ok():
                raise KeyboardInterrupt from None
            raise

    def _wait(self, future: Future, what, resend=None, busy_s: float = 0.0,
              timeout_s: float | None = None) -> None:
        """Spin until ``future`` is done. A third of ``step_timeout_s`` without it, call
        ``resend`` (the simulator steps once per stamp, so a repeated command is harmless) and
        probe the peers; a peer whose process has exited, or that has not answered its probe
        by ``step_timeout_s`` (plus ``busy_s``, for a peer that may be inside a callback that
        long), is lost (NodeLost). ``what`` (a string or a function giving one) names what is
        awaited, for the messages; with every peer answering, no answer within ``timeout_s``
        (default ``answer_timeout_s``) is a TimeoutError."""
        timeout_s = self.answer_timeout_s if timeout_s is None else timeout_s
        start = time.monotonic()
        period = self.step_timeout_s / 3
        next_check = start + period
        probes, probed_at = None, 0.0
        try:
            while not future.done():
                if not self.context.ok():
                    raise KeyboardInterrupt
                now = time.monotonic()
                if now - start > 0.1:  # never on the fast path of a step
                    self.peers.check_processes(_text(what))
                if now >= next_check:
                    next_check = now + period
                    if resend is not None:
                        resend()
                    if probes is None:
                        probes, probed_at = self.peers.probe(self.peers.names), now
                if probes is not None:
                    if all(f.done() for f in probes.values()):
                        probes = None
                    elif now - probed_at >= self.step_timeout_s - period + busy_s:
                        quiet = [name for name, f in probes.items() if not f.done()]
                        raise self.peers.lose(
                            quiet, f'it did not answer a probe within '
                            f'{now - probed_at:.1f} s while the env waited '
                            f'{now - start:.1f} s for {_text(what)}')
                if now > start + timeout_s:
                    raise TimeoutError(f'{_text(what)} did not arrive within {timeout_s:g} s, '
                                       'although every peer answers its probes')
                self._spin(future, 0.05)
        finally:
            if probes is not None:
                self.peers.drop(probes)


def serve(params: dict[str, dict], namespaces: list[str], log_dir: Path, stop: Callable,
          restart: bool = True, say: Callable = print, clock_namespace: str | None = None
          ) -> int:
    """``quad-rl serve``: start the node set of each namespace (its processes' logs in
    ``log_dir/<namespace>/``) for a learner that runs elsewhere (graph external), and keep
    them running until ``stop()``: a node that exits is started again (same command) unless
    ``restart`` is false; one that exits with status 2 (a bad parameter) ends the serve.
    The simulator of ``clock_namespace`` alone publishes /clock (the learner's first env's,
    wherever it is served). Returns the exit status (0 when stopped)."""
    env = ros_environment()

    def params_of(ns: str) -> dict[str, dict]:
        if clock_namespace is None:
            return params
        return dict(params, simulator=dict(params['simulator'],
                                           publish_clock=ns == clock_namespace))
    commands = {f'{ns.rstrip("/")}/{name}': (cmd, log_dir / ns.strip('/'))
                for ns in namespaces
                for name, cmd in node_set_commands(params_of(ns), ns).items()}
    with node_processes([], env) as procs:  # stops whatever the list holds on exit
        running = {}
        for fqn, (cmd, logs) in commands.items():
            running[fqn] = start_node_process(cmd, env, logs)
            procs.append(running[fqn])
        peers = configured_peers()
        crossing = f'peers {" ".join(peers)}' if peers else env['ROS_AUTOMATIC_DISCOVERY_RANGE']
        say(f'serving {", ".join(namespaces)} ({len(running)} node processes) on '
            f'ROS_DOMAIN_ID={env["ROS_DOMAIN_ID"]} ({crossing}); logs in {log_dir}')
        while not stop():
            for fqn, proc in running.items():
                status = proc.poll()
                if status is None:
                    continue
                if status == 2 or not restart:
                    say(f'{fqn} exited (status {status}): stopping (see {commands[fqn][1]})')
                    return 2 if status == 2 else 3
                say(f'{fqn} exited (status {status}): starting it again')
                running[fqn] = start_node_process(commands[fqn][0], env, commands[fqn][1],
                                                  append=True)
                procs.append(running[fqn])
            time.sleep(0.2)
    return 0
