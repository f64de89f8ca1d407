"""The quad-rl command line, on top of both layers: it wires the ROS-free core (training,
experiments, bags, reports) to the ROS side (the graph envs, the nodes, the recorder). ROS is
imported only by the commands that need it, so the others start without it."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from quad_rl.config import (ConfigError, FIRST_EVAL_SEED, first_line, load_ros_yaml, merge,
                            read_ros_value, require, split_params)
from quad_rl.learning.pretrained import POLICIES as PRETRAINED


def make_vec_env(cfg, log_dir: Path):
    """A run's envs (see quad_rl.learning.training.VecEnvFactory): in process, or over the
    ROS graph, whose side is imported only when a graph run asks for it."""
    if cfg.graph == 'in-process':
        from quad_rl.learning.training import in_process_vec_env
        return in_process_vec_env(cfg, log_dir)
    from quad_rl.ros.lockstep_env import graph_vec_env
    return graph_vec_env(cfg, log_dir)


def _thread_error_in_one_line(args) -> None:
    """A file error in a library's writer thread (TensorBoard's, on a full disk) as one line,
    not a traceback; the run itself says what it does about it."""
    if issubclass(args.exc_type, OSError):
        print(f'quad-rl train: {args.thread.name if args.thread else "a thread"}: '
              f'{args.exc_value}', file=sys.stderr)
    else:
        threading.__excepthook__(args)


def _fly(args) -> int:
    from quad_rl.paths import config_dir
    from quad_rl.sim.physics import SimConfig
    from quad_rl.control.pid_control import PidConfig
    from quad_rl.processes import apply_ros_environment
    from quad_rl.ros.nodes.controller import EpisodeConfig
    from quad_rl.ros.nodes.simulator import SimulatorNodeConfig
    from quad_rl.ros.protocol import fleet_namespace

    require(args.episodes >= 1, 'episodes', args.episodes, 'an integer >= 1')
    require(args.fleet_size >= 0, 'fleet_size', args.fleet_size, 'an integer >= 0')
    config = Path(args.config_dir or config_dir())
    sim_params = load_ros_yaml(config / 'simulator.yaml', 'simulator')
    ctrl_params = load_ros_yaml(config / 'controller.yaml', 'controller')
    ctrl_params.update(episodes=args.episodes, seed=args.seed)
    if args.fleet_size:
        ctrl_params['fleet_vehicles'] = args.fleet_size
    flown = 'the PID controller'
    if args.policy:
        from quad_rl.control.pilot import read_sidecar
        from quad_rl.learning.pretrained import POLICIES, policy_onnx
        onnx = policy_onnx(args.policy)
        meta = read_sidecar(onnx)
        ctrl_params['policy_onnx'] = str(onnx.resolve())
        flown = (f'the pretrained {args.policy} policy' if args.policy in POLICIES
                 else str(onnx)) + f' ({meta["algo"].upper()}, ONNX)'
    if args.view:  # paced, so the flight can be watched as it happens, from its start
        ctrl_params['real_time_factor'] = 1.0
        sim_params['odom_subscribers'] = 3  # the flight's observer, the controller, the viewer
    # Validated here so a bad file is one line from us, not a failed child process.
    split_params(sim_params, (SimConfig, SimulatorNodeConfig), 'simulator')
    pid_cfg, episode_cfg = split_params(ctrl_params, (PidConfig, EpisodeConfig), 'controller')
    target = np.asarray(meta['task']['target_position_m'] if args.policy
                        else pid_cfg.target_position_m, float)
    env = apply_ros_environment(announce='quad-rl fly')
    out = Path(args.out)
    mode = 'composed' if args.composed else 'multi-process'
    namespace = fleet_namespace(0) if args.fleet_size else None
    if args.fleet_size:
        flown += f' on a fleet of {args.fleet_size} ({namespace})'
    with _viewer(args, env, out / 'logs', namespace or '/'):
        print(f'flying {flown} against the simulator over ROS 2 topics ({mode})...',
              flush=True)
        from quad_rl.ros.graph import fly_over_topics
        traj, _ = fly_over_topics(sim_params, ctrl_params, composed=args.composed,
                                  log_dir=out / 'logs', namespace=namespace)
    _flight_report(traj, target, episode_cfg.episode_steps, out,
                   f'{flown} over ROS 2 topics ({mode})')
    return 0


# How long `fly --view` waits for its viewer to serve, s.
VIEWER_START_S = 30.0


@contextlib.contextmanager
def _viewer(args, env: dict, log_dir: Path, namespace: str):
    """With ``--view``, the Foxglove viewer (its own process) of the flight's namespace for
    the flight's duration."""
    if not args.view:
        yield
        return
    from quad_rl.processes import node_processes
    from quad_rl.ros.graph import node_executable, params_args
    cmd = [str(node_executable('viewer'))] + params_args(overrides={
        'namespaces': [namespace], 'port': args.port})
    with node_processes([cmd], env, log_dir) as (proc,):
        log = log_dir / 'viewer.log'
        deadline = time.monotonic() + VIEWER_START_S
        while 'to Foxglove at ws://' not in (log.read_text() if log.exists() else ''):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f'the Foxglove viewer did not start (port {args.port}); '
                                   f'see {log}')
            time.sleep(0.05)
        print(f'Foxglove live view: open ws://127.0.0.1:{args.port} as a "Foxglove WebSocket" '
              'connection (layout: config/foxglove/quad_rl.json); the flight runs at real '
              'time', flush=True)
        yield


def _flight_report(traj: np.ndarray, target: np.ndarray, episode_steps: int, out: Path,
                   title: str) -> None:
    """flight.csv (every state), flight.png and report.md: per episode (and vehicle, for a
    fleet's rows: sim time, then x, y, z of each vehicle) the distance to the target at the
    start, at 3 s, at the end, and its mean over the last 5 s (the evaluation's metric)."""
    from quad_rl.learning.evaluation import LAST_S
    from quad_rl.files import write_atomically
    from quad_rl.analysis.plots import plot_flight

    vehicles = (traj.shape[1] - 1) // 3
    names = [f'quad_{n}' for n in range(vehicles)] if vehicles > 1 else []
    header = ['t_s'] + [f'{v}{axis}_m' for v in (names or ['']) for axis in
                        (('_x', '_y', '_z') if names else 'xyz')]
    write_atomically(out / 'flight.csv', lambda tmp: np.savetxt(
        tmp, traj, delimiter=',', header=','.join(header), comments=''))
    plot_flight(traj, target, out / 'flight.png', title)
    rows = []
    for k, ep in enumerate(np.array_split(traj, range(episode_steps + 1, len(traj),
                                                      episode_steps + 1))):
        t = ep[:, 0] - ep[0, 0]
        tail = int(round(LAST_S / (t[1] - t[0]))) if len(t) > 1 else 1  # as evaluate's
        for v in range(vehicles):
            err = np.linalg.norm(ep[:, 1 + 3 * v:4 + 3 * v] - target, axis=1)
            rows.append((k, (names or [''])[v], err[0],
                         err[min(np.searchsorted(t, 3.0), len(err) - 1)], err[-1],
                         float(np.mean(err[-tail:])), t[-1]))
    column = '| vehicle ' if names else ''
    lines = [f'# Flight report: {title}', '',
             f'Target {target.tolist()} m; {len(traj)} states.', '',
             f'| episode {column}| start [m] | at 3 s [m] | end [m] | mean over the last 5 s [m] '
             '| duration [s] |', '|---:' * (7 if names else 6) + '|']
    lines += [f'| {k} {f"| {v} " if names else ""}| {a:.3f} | {b:.4f} | {c:.4f} | {d:.4f} '
              f'| {e:.1f} |' for k, v, a, b, c, d, e in rows]
    lines += ['', '![flight](flight.png)', '']
    write_atomically(out / 'report.md', lambda tmp: Path(tmp).write_text('\n'.join(lines)))
    for k, v, a, b, c, d, e in rows:
        print(f'episode {k}{f" {v}" if names else ""}: distance to target {a:.3f} m at start, '
              f'{b:.4f} m at 3 s, {c:.4f} m at {e:.1f} s; mean over the last 5 s {d:.4f} m')
    print(f'wrote {out / "report.md"}, {out / "flight.png"} and {out / "flight.csv"}')


def train_config(args):
    """The checked TrainConfig of ``quad-rl train`` and the changes it makes to a resumed run:
    with --resume the run's own config.yaml (the options that may change applied, see
    resume_config), else --config (default: the recipe of --algo) with the learner's ROS
    parameters (``args.ros_params``, see learner_main) and then the options over it, and no
    changes."""
    from quad_rl.paths import config_dir
    from quad_rl.learning.train_config import load_train_config, resume_config
    namespaces = {'namespaces': args.namespaces, 'n_envs': args.n_envs or len(args.namespaces)} \
        if args.namespaces else {'n_envs': args.n_envs}
    overrides = {'algo': args.algo, 'seed': args.seed, 'graph': args.graph,
                 'total_timesteps': args.steps, 'init_from': args.init_from,
                 'fleet_size': args.fleet_size, **namespaces}
    if args.resume:
        if args.config:
            raise ConfigError(f'--config {args.config} cannot be given with --resume: a '
                              "resumed run uses its own config.yaml")
        if args.ros_params:
            raise ConfigError(f'ROS parameters {", ".join(sorted(args.ros_params))} cannot be '
                              'given with --resume: a resumed run uses its own config.yaml')
        return resume_config(args.resume, overrides)
    return load_train_config(args.config or config_dir() / RECIPES[args.algo or 'ppo'],
                             overrides, args.ros_params), {}


def bag_name(run_dir: Path) -> str:
    """The run's bag: its own name, and for each resume of it the next free ``<name>_<k>``
    (a bag is never overwritten, and the one before the resume stays as it was)."""
    name, k = run_dir.name, 0
    while (run_dir / 'bags' / name).exists():
        k += 1
        name = f'{run_dir.name}_{k}'
    return name


def _train(args) -> int:
    from quad_rl.processes import NodeLost, apply_ros_environment
    from quad_rl.learning.train_config import record_resume, warm_start_source
    from quad_rl.learning.training import request_stop, run_dir_for, train

    started, cpu_before = time.monotonic(), os.times()
    cfg, changes = train_config(args)
    if not args.resume:
        warm_start_source(cfg)  # a bad init_from is one line before a run folder or bag exists
    if cfg.graph != 'in-process':  # an external graph is found where the user started it
        _cross_hosts(args.peers)
        apply_ros_environment(choose_domain=cfg.graph != 'external', announce='quad-rl train')
    # Ctrl-C and SIGTERM ask the run to stop (checkpoint written, nodes stopped); the handler
    # only asks: raising from it could interrupt rclpy's C++ mid-call.
    threading.excepthook = _thread_error_in_one_line
    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    print(f'training {cfg.algo.upper()} for {cfg.total_timesteps} steps on the hover task '
          f'({cfg.graph}, {cfg.n_envs} env(s))')
    run_dir = Path(args.resume) if args.resume else run_dir_for(cfg, Path(args.out))
    if changes:
        record_resume(run_dir, changes)
        print('resumed with ' + ', '.join(f'{k} {a} -> {b}' for k, (a, b) in changes.items())
              + f' (recorded in {run_dir / "resumes.yaml"})')
    record = cfg.graph != 'in-process' and not args.no_record
    recorder: contextlib.AbstractContextManager = contextlib.nullcontext()
    bag = bag_name(run_dir)
    if record:
        from quad_rl.ros.lockstep_env import recorded_topics
        from quad_rl.ros.recording import recording
        # A recorder that fails (its disk full) stops the run at its next step.
        namespaces, topics = recorded_topics(cfg)
        recorder = recording(namespaces, run_dir / 'bags', name=bag, topics=topics,
                             env=dict(os.environ), log_dir=run_dir / 'logs',
                             on_failure=request_stop)
    try:
        # Every loop topic of every env into one bag, started before the graph.
        with recorder:
            train(cfg, Path(args.out), run_dir=run_dir, vec_env_factory=make_vec_env)
    except KeyboardInterrupt:
        print('interrupted: the latest checkpoint is in the run folder (--resume it)',
              file=sys.stderr)
        return 130
    except NodeLost as exc:  # on_node_loss: stop, or the node did not come back
        print(f'quad-rl train: error: {exc}; the latest checkpoint is in '
              f'{run_dir / "checkpoints"} (--resume it)', file=sys.stderr)
        return 3
    result = json.loads((run_dir / 'eval.json').read_text())
    print(f'{result["train_steps"]} steps in {result["train_wall_s"]:.0f} s '
          f'({result["train_steps_per_s"]:.0f} steps/s); evaluation on '
          f'{len(result["episodes"])} held-out seeds: mean distance over the last 5 s '
          f'{result["mean_distance_last_5s_m"]:.3f} m, crashes {result["crashes"]}')
    print(f'wrote {run_dir}/final.zip, eval.json, eval.png'
          + (f', bags/{bag}/' if record else ''))
    print(cpu_share(started, cpu_before, f'{cfg.graph}, {cfg.n_envs} env(s)' + (
        f' in {cfg.n_envs // cfg.fleet_size} fleet(s) of {cfg.fleet_size}' if cfg.fleet_size
        else ', one node set each' if cfg.graph in ('composed', 'processes') else '')))
    return 0


def cpu_share(started: float, before: os.times_result, layout: str) -> str:
    """One line: the layout and the CPU this process and its children (the node processes,
    the recorder: waited for by now) used since ``started``, against what the cores give."""
    wall, now, cores = time.monotonic() - started, os.times(), os.cpu_count() or 1
    cpu = sum(getattr(now, k) - getattr(before, k)
              for k in ('user', 'system', 'children_user', 'children_system'))
    return (f'layout: {layout}; CPU {100 * cpu / wall:.0f} % of the {100 * cores} % that '
            f'{cores} core(s) give, over the {wall:.0f} s of the command')


def _info(args) -> int:
    from quad_rl.bags.info import bag_info
    print(bag_info(args.bag))
    return 0


def _cross_hosts(peers) -> None:
    """--peers: what QUAD_RL_PEERS says (quad_rl.hosts), for this process and its children."""
    if peers:
        from quad_rl.hosts import PEERS_VARIABLE, peer_addresses
        os.environ[PEERS_VARIABLE] = ' '.join(peer_addresses(' '.join(peers)))


def _serve(args) -> int:
    from quad_rl.paths import config_dir
    from quad_rl.ros.peers import node_set_parameters, serve
    from quad_rl.ros.protocol import env_namespace
    from quad_rl.learning.train_config import load_train_config, require_namespaces

    require_namespaces('--namespaces', args.namespaces)
    cfg = load_train_config(args.config or config_dir() / 'train_hover.yaml')
    task, sim, reward = cfg.configs()
    _cross_hosts(args.peers)
    stopping = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.append(True))
    return serve(node_set_parameters(task, sim, reward, cfg.disturbance or None),
                 args.namespaces, Path(args.out), stop=lambda: bool(stopping),
                 restart=not args.no_restart, say=lambda line: print(line, flush=True),
                 clock_namespace=(cfg.namespaces or [env_namespace(0)])[0])


def _eval(args) -> int:
    from quad_rl.learning.evaluation import evaluate, plot_evaluation
    from quad_rl.learning.train_config import load_train_config

    run_dir = Path(args.run)
    cfg = load_train_config(run_dir / 'config.yaml')
    seeds = range(args.first_seed, args.first_seed + args.episodes)
    result = evaluate(run_dir / 'final.zip', cfg, seeds,
                      vecnorm_path=run_dir / 'final_vecnormalize.pkl')
    plot_evaluation(result, run_dir / 'eval_cli.png', f'{cfg.algo.upper()} hover evaluation')
    print(f'{args.episodes} episodes: mean distance over the last 5 s '
          f'{result["mean_distance_last_5s_m"]:.3f} m, mean rotor speed '
          f'{result["mean_rotor_rpm"]:.0f} rpm, crashes {result["crashes"]}')
    return 0


def _export(args) -> int:
    from quad_rl.learning.export import export_onnx, onnx_deviation, recorded_observations

    onnx, sidecar = export_onnx(Path(args.run), args.out)
    observations = recorded_observations(Path(args.run), args.check)
    print(f'wrote {onnx} and {sidecar}; on {len(observations)} observations of the policy '
          'flying its held-out starts, the largest |ONNX action - SB3 action| is '
          f'{onnx_deviation(Path(args.run), onnx, observations):.2e}')
    return 0


def _view(args) -> int:
    from quad_rl.processes import apply_ros_environment
    from quad_rl.ros.nodes.viewer import run

    domain = args.domain if args.domain is not None else os.environ.get('ROS_DOMAIN_ID') or None
    if domain is None:
        raise ConfigError('the graph to join is not given: expected --domain N or '
                          'ROS_DOMAIN_ID (the one the graph to watch was started with)')
    apply_ros_environment(int(domain))
    ns = ', '.join(f'"{n}"' for n in args.namespaces)
    return run(['--ros-args', '-p', f'namespaces:=[{ns}]', '-p', f'port:={args.port}', '-p',
                f'host:={args.host}', '-p', f'rate_hz:={args.rate_hz}'])


def _bench(args) -> int:
    from quad_rl.processes import apply_ros_environment
    from quad_rl.ros.bench import run_benchmarks
    apply_ros_environment(announce='quad-rl bench')
    run_benchmarks(steps=args.steps)
    return 0


def _report(args) -> int:
    from quad_rl.analysis.report import write_report

    out = Path(args.out) if args.out else Path('runs') / 'report' / Path(args.bag).name
    result = write_report(args.bag, out, episode_figures=args.episode_figures)
    for line in result['warnings']:
        print(f'quad-rl report: warning: not in the bag: {line}', file=sys.stderr)
    print(f'{len(result["rows"])} episode(s); wrote {len(result["files"])} files to {out}')
    return 0


# The shipped recipe of each algorithm: what `quad-rl train --algo X` trains without --config.
RECIPES = {'ppo': 'train_hover.yaml', 'sac': 'train_sac.yaml', 'a2c': 'train_a2c.yaml'}


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version('quad_rl')
    except PackageNotFoundError:  # run from a source tree that was never installed
        return 'unknown (not installed)'


PEERS_HELP = ('cross hosts: the IPv4 addresses of every host of the graph (this one too), '
              'as QUAD_RL_PEERS; needs the same ROS_DOMAIN_ID on every host (default: '
              'localhost only)')


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='quad-rl', description=__doc__)
    parser.add_argument('--version', action='version', version=f'quad-rl {_version()}')
    sub = parser.add_subparsers(dest='command', required=True)
    fly = sub.add_parser('fly', help='fly the PID controller, or a policy, against the '
                         'simulator over ROS 2 topics and write a report of the flight')
    fly.add_argument('--policy', help='fly a pretrained policy instead of the PID: '
                     + ', '.join(f'{k} ({v})' for k, v in PRETRAINED.items())
                     + ', or a policy.onnx of quad-rl export')
    fly.add_argument('--view', action='store_true',
                     help='serve the flight to Foxglove (the viewer node) and fly at real time')
    fly.add_argument('--port', type=int, default=8765,
                     help='with --view, the WebSocket port (default 8765)')
    fly.add_argument('--composed', action='store_true',
                     help='run both nodes in this process on one executor')
    fly.add_argument('--fleet-size', type=int, default=0, metavar='K',
                     help='fly K vehicles on one fleet simulator (/fleet_0), vehicle n as '
                     'the one-vehicle flight with --seed + n (default 0: one vehicle)')
    fly.add_argument('--episodes', type=int, default=1,
                     help='episodes to fly, >= 1 (default 1)')
    fly.add_argument('--seed', type=int, default=0,
                     help='run seed: episode i starts from episode_seed(seed, i) (default 0)')
    fly.add_argument('--config-dir', help='folder with simulator.yaml and controller.yaml '
                     '(default: the installed config)')
    fly.add_argument('--out', default='runs/fly', help='output folder (default: runs/fly)')
    fly.set_defaults(func=_fly)
    tr = sub.add_parser('train', help='train PPO, SAC or A2C on the hover task')
    tr.add_argument('--config', help='training YAML (default: the installed recipe of --algo: '
                    'config/train_hover.yaml for PPO, train_sac.yaml, train_a2c.yaml)')
    tr.add_argument('--algo', choices=list(RECIPES),
                    help="algorithm; without --config it also picks that algorithm's recipe "
                    '(default: the config\'s, ppo for the default recipe)')
    tr.add_argument('--graph', choices=['in-process', 'composed', 'processes', 'external'],
                    help='where the envs run: in-process (no ROS), composed (the nodes in '
                    'this process, over real topics), processes (the node executables) or '
                    "external (nodes already running; keeps the environment's ROS_DOMAIN_ID) "
                    "(default: the config's)")
    tr.add_argument('--steps', type=int, help="total timesteps (default: the config's)")
    tr.add_argument('--n-envs', type=int, help='parallel envs; over the graph each drives its '
                    "own /quad_i simulator and reward node (default: the config's)")
    tr.add_argument('--seed', type=int, help='seed of Python, NumPy, torch and the envs, 0 to '
                    "2**32 - 1 (default: the config's)")
    tr.add_argument('--out', default='runs', help='parent of the run folder (default: runs)')
    tr.add_argument('--resume', metavar='RUN',
                    help="a run folder to continue from its latest checkpoint, with the run's "
                    'own config.yaml; --steps, --graph and --namespaces may change it '
                    '(recorded in RUN/resumes.yaml), any other flag that differs is refused')
    tr.add_argument('--init-from', metavar='RUN',
                    help="a finished run whose final policy, optimizer and normalization this "
                    "new run starts from, e.g. a curriculum's previous stage (default: the "
                    "config's init_from, empty: a fresh policy)")
    tr.add_argument('--fleet-size', type=int, metavar='K',
                    help='over the graph, fleets of K vehicles, one node set each, every step '
                    "one message per hop for the whole fleet; K divides --n-envs (default: "
                    "the config's, 0: one node set per env)")
    tr.add_argument('--no-record', action='store_true',
                    help='do not record the graph\'s topics to a bag (default: record)')
    tr.add_argument('--namespaces', nargs='+', metavar='NS',
                    help='the namespaces of the node sets, one env each (sets --n-envs; '
                    'default /quad_0 .. /quad_<n-envs - 1>)')
    tr.add_argument('--peers', nargs='+', metavar='ADDR', help=PEERS_HELP)
    tr.set_defaults(func=_train, ros_params={})
    srv = sub.add_parser('serve', help='start and supervise the node sets (simulator, '
                         'reward, disturbance) of this host for a learner running quad-rl '
                         'train --graph external, here or on another host')
    srv.add_argument('--namespaces', nargs='+', metavar='NS', default=['/quad_0'],
                     help='one node set per namespace (default /quad_0)')
    srv.add_argument('--config', help="training YAML whose task, sim, reward and disturbance "
                     "sections set the nodes' parameters: the learner's (default: the "
                     'installed config/train_hover.yaml)')
    srv.add_argument('--peers', nargs='+', metavar='ADDR', help=PEERS_HELP)
    srv.add_argument('--no-restart', action='store_true',
                     help='stop (exit 3) when a node exits instead of starting it again')
    srv.add_argument('--out', default='runs/serve',
                     help='log folder, one subfolder per namespace (default: runs/serve)')
    srv.set_defaults(func=_serve)
    ev = sub.add_parser('eval', help='evaluate a trained policy on held-out seeds')
    ev.add_argument('run', help='run folder written by quad-rl train')
    ev.add_argument('--episodes', type=int, default=20,
                    help='held-out episodes to fly (default 20)')
    ev.add_argument('--first-seed', type=int, default=FIRST_EVAL_SEED,
                    help='seed of the first of them, the others count on (default '
                         f'{FIRST_EVAL_SEED})')
    ev.set_defaults(func=_eval)
    ex = sub.add_parser('export', help='write a run\'s final policy as ONNX (normalization '
                        'folded in) with a JSON sidecar, to fly without SB3')
    ex.add_argument('run', help='run folder written by quad-rl train')
    ex.add_argument('--format', choices=['onnx'], default='onnx',
                    help='the format to write (default and only one: onnx)')
    ex.add_argument('--out', help='the .onnx file (default: RUN/policy.onnx; the sidecar is '
                    'the same name with .json)')
    ex.add_argument('--check', type=int, default=1000, metavar='N',
                    help='compare ONNX and SB3 actions on N observations (default 1000)')
    ex.set_defaults(func=_export)
    view = sub.add_parser('view', help='serve a running graph to Foxglove over a WebSocket '
                          '(join it by ROS_DOMAIN_ID and namespaces)')
    view.add_argument('--namespaces', nargs='+', default=['/quad_0'], metavar='NS',
                      help='the namespaces of the node sets to show (default: /quad_0)')
    view.add_argument('--port', type=int, default=8765,
                      help='WebSocket port Foxglove connects to (default 8765)')
    view.add_argument('--host', default='127.0.0.1',
                      help='address to listen on (default 127.0.0.1: this machine only)')
    view.add_argument('--rate-hz', type=float, default=30.0,
                      help='samples of each topic served per second (default 30)')
    view.add_argument('--domain', type=int, help='ROS_DOMAIN_ID of the graph (default: '
                      'the environment\'s)')
    view.set_defaults(func=_view)
    bench = sub.add_parser('bench', help='control steps/s of the core, the env and the graph')
    bench.add_argument('--steps', type=int, default=3000,
                       help='control steps per case (default 3000)')
    bench.set_defaults(func=_bench)
    rep = sub.add_parser('report', help='figures and a CSV/Markdown summary of a bag')
    rep.add_argument('bag', help='bag folder written by the recorder')
    rep.add_argument('--out', help='output folder (default: runs/report/<bag name>)')
    rep.add_argument('--episode-figures', type=int, default=10,
                     help='one figure for each of the first N episodes (default 10)')
    rep.set_defaults(func=_report)
    info = sub.add_parser('info', help='what a bag holds: duration, topics with types and '
                          'counts, episodes with outcome (like ros2 bag info)')
    info.add_argument('bag', help='bag folder (or its .mcap file)')
    info.set_defaults(func=_info)
    # The commands with a parser of their own get the words after their name.
    for name, help_text in PASSED_ON.items():
        sub.add_parser(name, add_help=False, help=f'{help_text} (see quad-rl {name} --help)'
                       ).set_defaults(passed_on=name)
    return parser


def _pass_on(name: str, argv: list[str]) -> int:
    """Run the command that parses its own arguments: ``quad-rl NAME ARGS...``."""
    if name == 'experiment':
        from quad_rl.experiments.cli import main as experiment_main
        return experiment_main(argv, vec_env_factory=make_vec_env)
    if name == 'tune':
        from quad_rl.experiments.tune_cli import main as tune_main
        return tune_main(argv)
    if name == 'robustness':
        from quad_rl.learning.robustness import main as robustness_main
        return robustness_main(argv)
    if name == 'focus':
        from quad_rl.control.focus import main as focus_main
        return focus_main(argv)
    if name == 'replay':
        from quad_rl.ros.nodes.replay import main as replay_main
        return replay_main(argv, prog='quad-rl replay')
    from quad_rl.disturbances.cli import main as disturbances_main
    return disturbances_main(argv)


PASSED_ON = {
    'experiment': "run one of the paper's studies",
    'tune': 'an equal-budget hyperparameter search per reward variant',
    'robustness': 'policies and the PID under a table of disturbances',
    'focus': 'where each weighing mode of the reward puts its weights on the shipped '
             'trajectories',
    'replay': 'publish a bag back onto its topics',
    'disturbances': 'sample the disturbance models to a CSV and a figure',
}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    if getattr(args, 'passed_on', None):  # its parser reads the words after its name
        return _pass_on(args.passed_on, rest)
    if rest:
        parser.error(f'unrecognized arguments: {" ".join(rest)}')
    return run_command(args)


def run_command(args, prog: str | None = None) -> int:
    try:
        return args.func(args)
    except (ConfigError, FileNotFoundError, RuntimeError, TimeoutError) as exc:
        # BagError is a RuntimeError: a bad bag is one line too.
        print(f'{prog or "quad-rl " + args.command}: error: {exc}', file=sys.stderr)
        return 2


ROS_ARGS_HELP = 'expected -r __ns:=/NS, -p NAME:=VALUE or --params-file FILE'


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """(the program's own arguments, the ROS ones): rcl's reading of them
    (``rclpy.utilities.remove_ros_args``), the ROS ones being the rest in their order, less
    the ``--ros-args`` and ``--`` that delimit them."""
    from rclpy.utilities import remove_ros_args
    try:
        own = remove_ros_args(['learner'] + argv)[1:]
    except Exception as exc:  # RCLInvalidROSArgsError, from rclpy's C extension
        # "Failed to parse ROS arguments: Couldn't parse remap rule: '-r x'. Error: ..., at"
        what = first_line(exc).split(', at ')[0].split('. Error:')[0]
        raise ConfigError(f'{what.removeprefix("Failed to parse ROS arguments: ")} (rcl): '
                          + ROS_ARGS_HELP) from None
    ros, kept = [], iter(own)
    want = next(kept, None)
    for arg in argv:
        if arg == want:
            want = next(kept, None)
        elif arg not in ('--ros-args', '--'):
            ros.append(arg)
    return own, ros


def learner_ros_args(ros: list[str]) -> tuple[str | None, dict]:
    """(namespace, training parameters) of the learner's ROS arguments: ``-r __ns:=/NS`` is
    the namespace of the node set it drives (one env, as ``--namespaces /NS``), ``-p
    NAME:=VALUE`` (the value read as YAML, as rcl reads it; ``task.action_scale`` names a key
    of a section) and the ``ros__parameters`` that ``--params-file`` gives the node
    ``learner`` are keys of the training config, over the recipe. Anything else (other
    remappings, --log-level, ...) would be dropped, so it is a one-line ConfigError."""
    namespace, params, files = None, {}, []
    pairs = iter(ros)
    for flag in pairs:
        value = next(pairs, None)
        if flag not in ('-r', '--remap', '-p', '--param', '--params-file'):
            raise ConfigError(f'ROS argument {flag!r} is not supported by the learner: '
                              + ROS_ARGS_HELP)
        if value is None:
            raise ConfigError(f'ROS argument {flag!r} has no value: ' + ROS_ARGS_HELP)
        if flag == '--params-file':
            files.append(value)
            continue
        name, sep, text = value.partition(':=')
        if not sep or not name or (flag in ('-r', '--remap') and name != '__ns'):
            raise ConfigError(f'{flag} {value} is invalid for the learner: {ROS_ARGS_HELP} '
                              '(its topics are the lockstep protocol\'s, in the namespace)')
        if flag in ('-r', '--remap'):
            namespace = text
            continue
        section = params
        *path, last = name.split('.')
        for key in path:
            section = section.setdefault(key, {})
        section[last] = read_ros_value(text)
    from_files: dict = {}  # -p over the files, as rcl applies them
    for path in files:
        from_files = merge(from_files, load_ros_yaml(path, f'{namespace or ""}/learner'))
    return namespace, merge(from_files, params)


def learner_main(argv=None) -> int:
    """``ros2 run quad_rl learner [train options] [--ros-args ...]``: the learner joining a
    graph that is already running (launch/train.launch.py), i.e. ``quad-rl train --graph
    external``; its ROS arguments as learner_ros_args reads them."""
    try:
        own, ros = split_ros_args(list(sys.argv[1:] if argv is None else argv))
        namespace, params = learner_ros_args(ros)
        if namespace is not None:
            require('--namespaces' not in own, '-r __ns', namespace,
                    'either it or --namespaces, not both')
            own = ['--namespaces', namespace] + own
    except ConfigError as exc:
        print(f'learner: error: {exc}', file=sys.stderr)
        return 2
    if '--graph' not in own:
        own = ['--graph', 'external'] + own
    args = build_parser().parse_args(['train'] + own)
    args.ros_params = params
    return run_command(args, prog='learner')


if __name__ == '__main__':
    sys.exit(main())
