"""Running the ROS graph: an isolated, localhost-only DDS environment, the installed node
executables as processes, or the same nodes composed on one executor."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import time
from contextlib import contextmanager
from pathlib import Path

PACKAGE = 'quad_rl'


# What a lockstep env does when a peer node is lost (TrainConfig.on_node_loss).
NODE_LOSS_POLICIES = ('stop', 'wait', 'restart')


class NodeLost(RuntimeError):
    """A peer node of a lockstep graph went quiet (its process exited, or it stopped
    answering): ``nodes`` are the fully qualified names, e.g. ``['/quad_0/simulator']``."""

    def __init__(self, nodes: list[str], detail: str):
        self.nodes = list(nodes)
        self.detail = detail
        super().__init__(f'{", ".join(self.nodes)} went quiet: {detail}')


def share_dir() -> Path:
    """The package's share directory (installed), or the source tree's root."""
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory(PACKAGE))
    except (ImportError, LookupError, ValueError, OSError):
        return Path(__file__).resolve().parent.parent


def ros_environment(domain_id: int | None = None) -> dict[str, str]:
    """Environment variables for everything the project starts: localhost-only discovery, the
    fast-discovery Fast DDS profile, and a random domain unless one is given or set."""
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE',
                                                           'LOCALHOST'),
           'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp'}
    if domain_id is None:
        domain_id = int(os.environ.get('ROS_DOMAIN_ID') or random.randint(1, 101))
    env['ROS_DOMAIN_ID'] = str(domain_id)
    profile = share_dir() / 'config' / 'fastdds_localhost.xml'
    if profile.exists():
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(profile)
    return env


def apply_ros_environment(domain_id: int | None = None) -> dict[str, str]:
    """Set ros_environment() in this process (before rclpy.init) and return it."""
    env = ros_environment(domain_id)
    os.environ.update(env)
    return env


def node_executable(name: str) -> Path:
    """What ``ros2 run quad_rl <name>`` runs: <prefix>/lib/quad_rl/<name>."""
    from ament_index_python.packages import get_package_prefix
    try:
        path = Path(get_package_prefix(PACKAGE)) / 'lib' / PACKAGE / name
    except (LookupError, OSError):
        raise FileNotFoundError(f'package {PACKAGE!r} is not installed: run colcon build and '
                                'source install/setup.bash') from None
    if not path.exists():
        raise FileNotFoundError(f'executable {path} does not exist: run colcon build')
    return path


def params_args(*params_files: str | Path, overrides: dict | None = None,
                namespace: str | None = None) -> list[str]:
    """--ros-args for a node: parameter files, -p overrides and a namespace."""
    args = ['--ros-args']
    for f in params_files:
        args += ['--params-file', str(f)]
    for key, value in (overrides or {}).items():
        text = str(value).lower() if isinstance(value, bool) else str(value)
        args += ['-p', f'{key}:={text}']
    if namespace:
        args += ['-r', f'__ns:={namespace}']
    return args


def _die_with_parent() -> None:
    """In the child: SIGTERM when the parent dies, however it dies (Linux prctl), so a
    crashed or killed launcher never leaves nodes behind."""
    import ctypes
    PR_SET_PDEATHSIG = 1
    ctypes.CDLL('libc.so.6', use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def start_node_process(cmd: list[str], env: dict[str, str], log_dir: Path | None = None,
                       append: bool = False) -> subprocess.Popen:
    """Start one command as its own process group that dies with this process; its output
    goes to ``log_dir/<executable>.log`` (appended to, for a restart, when ``append``)."""
    out = subprocess.DEVNULL
    if log_dir is not None:
        log_dir.mkdir(parents=True, exist_ok=True)
        out = open(log_dir / f'{Path(cmd[0]).name}.log', 'ab' if append else 'wb')
    try:
        return subprocess.Popen(cmd, env=dict(os.environ, **env), stdout=out,
                                stderr=subprocess.STDOUT, start_new_session=True,
                                preexec_fn=_die_with_parent)
    finally:
        if out is not subprocess.DEVNULL:
            out.close()  # the child holds its own copy


@contextmanager
def node_processes(commands: list[list[str]], env: dict[str, str], log_dir: Path | None = None):
    """Start each command as its own process group; on exit stop them all (SIGINT, then
    SIGKILL after 5 s) so no process outlives the run. The yielded list may be appended to
    (a restarted node): whatever it holds on exit is stopped."""
    procs = []
    try:
        for cmd in commands:
            procs.append(start_node_process(cmd, env, log_dir))
        yield procs
    finally:
        for proc in procs:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
        deadline = time.monotonic() + 5.0
        for proc in procs:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()


def fly_over_topics(sim_params: dict, ctrl_params: dict, composed: bool = False,
                    timeout_s: float = 120.0, log_dir: Path | None = None,
                    domain_id: int | None = None, namespace: str | None = None):
    """Fly the controller against the simulator over real topics, as two processes (the
    installed executables) or composed in this process, and return the odom stream seen by a
    third node: an (n, 1 + 3) array of (sim time s, x, y, z), one row per state, and the
    control steps per second of wall time that the observer saw."""
    import rclpy

    from quad_rl.nodes.runtime import spin, wait_until
    from quad_rl.nodes.trajectory import TrajectoryRecorder

    env = apply_ros_environment(domain_id)
    # The observer below must get every state from the first: the simulator waits for it.
    sim_params = {'odom_subscribers': 2, **sim_params}
    expected = ctrl_params.get('episodes', 1) * (ctrl_params.get('episode_steps', 240) + 1)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        ns = {'namespace': namespace} if namespace else {}
        recorder = TrajectoryRecorder(expected, context=context, **ns)
        if composed:
            from rclpy.parameter import Parameter

            from quad_rl.nodes.controller import ControllerNode
            from quad_rl.nodes.simulator import SimulatorNode
            sim = SimulatorNode(context=context, parameter_overrides=[
                Parameter(k, value=v) for k, v in sim_params.items()], **ns)
            ctrl = ControllerNode(context=context, parameter_overrides=[
                Parameter(k, value=v) for k, v in ctrl_params.items()], **ns)
            try:
                spin([recorder, sim, ctrl], context=context, timeout_s=timeout_s)
            finally:
                ctrl.destroy_node()
                sim.destroy_node()
            status = ctrl.exit_status
        else:
            sim_cmd = [str(node_executable('simulator'))] + params_args(
                overrides=sim_params, namespace=namespace)
            ctrl_cmd = [str(node_executable('controller'))] + params_args(
                overrides=ctrl_params, namespace=namespace)
            with node_processes([sim_cmd], env, log_dir):
                if not wait_until(lambda: recorder.publisher_count() > 0, 10.0):
                    raise TimeoutError('no odom publisher matched after 10 s: the simulator '
                                       'did not start' + (f' (see {log_dir})' if log_dir else ''))
                with node_processes([ctrl_cmd], env, log_dir) as (ctrl_proc,):
                    exited = []

                    def controller_gone() -> bool:
                        # A failed controller does not cost the whole timeout; a finished
                        # one leaves a second for its last states to arrive.
                        if not exited and ctrl_proc.poll() is not None:
                            exited.append(time.monotonic())
                        return bool(exited) and time.monotonic() - exited[0] > 1.0
                    spin([recorder], context=context, timeout_s=timeout_s,
                         stop=controller_gone)
                    status = ctrl_proc.wait(timeout=10.0)
        if status != 0 or not recorder.done.done():
            raise RuntimeError(f'flight over topics failed: controller status {status}, '
                               f'{len(recorder.rows)}/{expected} states received'
                               + (f' (logs in {log_dir})' if log_dir else ''))
        return recorder.array(), recorder.steps_per_s()
    finally:
        recorder.destroy_node()
        rclpy.try_shutdown(context=context)
