"""Running the ROS graph: the installed node executables (what ``ros2 run quad_rl <name>``
starts) with their --ros-args, and a PID flight over topics, as processes or composed on one
executor."""

from __future__ import annotations

import time
from pathlib import Path

from ament_index_python.packages import get_package_prefix

from quad_rl.paths import PACKAGE
from quad_rl.processes import apply_ros_environment, node_processes


def node_executable(name: str) -> Path:
    """What ``ros2 run quad_rl <name>`` runs: <prefix>/lib/quad_rl/<name>."""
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


def fly_over_topics(sim_params: dict, ctrl_params: dict, composed: bool = False,
                    timeout_s: float = 120.0, log_dir: Path | None = None,
                    domain_id: int | None = None, namespace: str | None = None):
    """Fly the controller against the simulator over real topics, as two processes (the
    installed executables) or composed in this process, and return the states seen by a
    third node: an (n, 1 + 3) array of (sim time s, x, y, z), one row per state, and the
    control steps per second of wall time that the observer saw. With the controller's
    ``fleet_vehicles`` K, the simulator is a fleet simulator of K vehicles and each row is
    (sim time s, then x, y, z of each vehicle): (n, 1 + 3 K)."""
    import rclpy

    from quad_rl.ros.nodes.trajectory import TrajectoryRecorder
    from quad_rl.ros.protocol import FleetLayout
    from quad_rl.ros.runtime import spin, wait_until

    env = apply_ros_environment(domain_id)
    fleet = ctrl_params.get('fleet_vehicles', 0)
    # The observer below must get every state from the first: the simulator waits for it.
    if fleet:
        sim_params = {'state_subscribers': 2, 'vehicles': fleet,
                      'first_vehicle': ctrl_params.get('first_vehicle', 0),
                      **{k: v for k, v in sim_params.items() if k != 'odom_subscribers'}}
    else:
        sim_params = {'odom_subscribers': 2, **sim_params}
    expected = ctrl_params.get('episodes', 1) * (ctrl_params.get('episode_steps', 240) + 1)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        ns = {'namespace': namespace} if namespace else {}
        recorder = TrajectoryRecorder(expected, context=context, fleet=FleetLayout(
            sim_params['first_vehicle'], fleet) if fleet else None, **ns)
        if composed:
            from rclpy.parameter import Parameter

            from quad_rl.ros.nodes.controller import ControllerNode
            from quad_rl.ros.nodes.fleet import FleetSimulatorNode
            from quad_rl.ros.nodes.simulator import SimulatorNode
            sim = (FleetSimulatorNode if fleet else SimulatorNode)(
                context=context, parameter_overrides=[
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
            simulator = 'fleet_simulator' if fleet else 'simulator'
            sim_cmd = [str(node_executable(simulator))] + params_args(
                overrides=sim_params, namespace=namespace)
            ctrl_cmd = [str(node_executable('controller'))] + params_args(
                overrides=ctrl_params, namespace=namespace)
            with node_processes([sim_cmd], env, log_dir):
                if not wait_until(lambda: recorder.publisher_count() > 0, 10.0):
                    raise TimeoutError('no state publisher matched after 10 s: the simulator '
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
