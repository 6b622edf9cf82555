"""
srrc-rig: start the whole node suite for one run, show progress, stop it cleanly.

Every node runs as its own process (``python -m srrc_ros.nodes.<node> --ros-args ...``, the
same command ``ros2 run srrc_ros <node>`` runs), or with ``--single-process`` the control nodes
in this process on one executor (the recorder, with ``--bag``, still in its own). The drive
ends the run after ``duration``; then the other nodes get SIGINT (the recorder closes its bag).
Exit status: 0 when every node ended cleanly, 1 when any failed, 2 for an invalid
configuration, 130 on Ctrl-C.
"""

import argparse
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import threading
import time

import yaml

from srrc_ros.core.config import load_experiment, node_parameters, read_parameter_file
from srrc_ros.core.rig import ConfigError
from srrc_ros.tools.common import confine_dds, confine_this_process

CONTROLLERS = ('disturbance_observer', 'speed_controller', 'disturbance_injector')


def parse_args(argv=None):
    """Command-line interface."""
    parser = argparse.ArgumentParser(prog='srrc-rig', description=__doc__.split('\n\n')[0])
    parser.add_argument('--params', required=True, type=Path, help='ROS 2 parameter file')
    parser.add_argument('--mode', choices=('lockstep', 'realtime'),
                        help="drive mode (default: the file's, else lockstep)")
    parser.add_argument('--duration', type=float, help='run length [s] (default: the file)')
    parser.add_argument('--bag', type=Path, help='record the run to this bag directory')
    parser.add_argument('--namespace', default='rig', help='namespace of the suite (rig)')
    parser.add_argument('--single-process', action='store_true',
                        help='the control nodes in this process on one executor (the '
                             'recorder keeps its own process)')
    parser.add_argument('--without', nargs='*', default=[], choices=CONTROLLERS,
                        help='nodes not to start (e.g. disturbance_observer for plain PI)')
    parser.add_argument('--use-sim-time', action='store_true',
                        help='the controllers follow /clock (lockstep)')
    parser.add_argument('--rt-priority', type=int, default=0, choices=range(0, 100),
                        metavar='0-99', help='realtime mode: run the control nodes under '
                        'SCHED_FIFO at this priority (needs CAP_SYS_NICE; 0 = off; the '
                        'recorder keeps normal scheduling)')
    parser.add_argument('--quiet', action='store_true', help='no per-node log lines')
    return parser.parse_args(argv)


class Plan:
    """Which nodes run with which ROS arguments."""

    def __init__(self, args):
        self.args = args
        self.namespace = '/' + args.namespace.strip('/')
        self.nodes = [n for n in CONTROLLERS if n not in args.without]
        if args.bag:
            self.nodes.insert(0, 'recorder')
        self.nodes.append('drive')
        overrides = {}
        if args.mode:
            overrides['mode'] = args.mode
        if args.duration is not None:
            overrides['duration'] = args.duration
        overrides['expected_subscribers'] = len(self.nodes) - 1
        if 'disturbance_injector' not in self.nodes:
            overrides['require_load_command'] = False
        if 'disturbance_observer' not in self.nodes:
            overrides['remap'] = 'motor_torque_command:=torque_reference'
        self.drive_overrides = overrides
        sections = read_parameter_file(args.params)
        self.mode = args.mode or node_parameters(sections, 'drive', self.namespace).get(
            'mode', 'lockstep')
        self.rt_priority = args.rt_priority if self.mode == 'realtime' else 0

    def overrides(self, node):
        """Parameters this run sets on ``node`` over the file's values."""
        overrides = {k: v for k, v in self.drive_overrides.items() if k != 'remap'} if (
            node == 'drive') else {}
        if node == 'recorder':
            overrides['bag_path'] = str(self.args.bag.resolve())
            overrides['wait_for_topics'] = self.published_topics()
        if self.args.use_sim_time and node in CONTROLLERS:
            overrides['use_sim_time'] = True
        return overrides

    def published_topics(self):
        """The controller topics this run publishes: the recorder waits until all match."""
        speed = node_parameters(read_parameter_file(self.args.params), 'speed_controller',
                                self.namespace)
        topics = {'speed_controller': ['torque_reference'] + (
                      ['speed_reference'] if speed.get('reference_source', 'profile') ==
                      'profile' else []),
                  'disturbance_observer': ['motor_torque_command', 'disturbance_estimate'],
                  'disturbance_injector': ['load_torque_command']}
        return [t for node in self.nodes for t in topics.get(node, [])]

    def write_overrides(self, directory):
        """
        Write the run's overrides as a second parameter file and return its path.

        ``-p name:=value`` would lose against the file's ``/**/drive`` section (rcl gives
        node-specific keys precedence over ``-p``); a later file with the same key wins.
        """
        document = {f'/**/{node}': {'ros__parameters': self.overrides(node)}
                    for node in self.nodes if self.overrides(node)}
        path = Path(directory) / 'srrc_rig_overrides.yaml'
        path.write_text(yaml.safe_dump(document))
        self.overrides_file = path
        return path

    def ros_args(self, node):
        """The ``--ros-args`` of one node."""
        args = ['--ros-args', '-r', f'__ns:={self.namespace}',
                '--params-file', str(self.args.params.resolve()),
                '--params-file', str(self.overrides_file)]
        if node == 'drive' and 'remap' in self.drive_overrides:
            args += ['-r', self.drive_overrides['remap']]
        return args


def relay(name, stream, quiet, lines):
    """Print a child's output lines with its name in front; keep the last ones."""
    for raw in iter(stream.readline, b''):
        line = raw.decode(errors='replace').rstrip()
        lines.append(line)
        del lines[:-20]
        if not quiet or 'ERROR' in line or 'run finished' in line or 'progress' in line:
            print(f'[{name}] {line}', flush=True)


def start_processes(plan, nodes, children, tails):
    """Start each of ``nodes`` as its own process (output relayed, last lines kept)."""
    env = confine_dds()
    env['PYTHONUNBUFFERED'] = '1'
    for node in nodes:
        command = [sys.executable, '-m', f'srrc_ros.nodes.{node}', *plan.ros_args(node)]
        child = subprocess.Popen(command, env=env, stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        if plan.rt_priority and node != 'recorder':
            # The child is still starting Python, single-threaded: its threads inherit this.
            fifo(plan.rt_priority, child.pid)
        children[node] = child
        tails[node] = []
        threading.Thread(target=relay, args=(node, child.stdout, plan.args.quiet,
                                             tails[node]), daemon=True).start()


def fifo(priority, pid=0):
    """Put a process under SCHED_FIFO at ``priority`` (threads it creates later inherit it)."""
    os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(priority))


def fifo_allowed(priority):
    """True when this process may use SCHED_FIFO at ``priority`` (tried, then undone)."""
    try:
        fifo(priority)
    except OSError:
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


def check_rt_priority(plan):
    """Turn ``--rt-priority`` off, saying why, when this machine does not allow it."""
    if plan.rt_priority and not fifo_allowed(plan.rt_priority):
        print(f'srrc-rig: SCHED_FIFO priority {plan.rt_priority} is not allowed here (needs '
              f'root or CAP_SYS_NICE); running with normal scheduling', file=sys.stderr)
        plan.rt_priority = 0


def run_processes(plan):
    """Start every node as its own process; return the exit status of the run."""
    children = {}
    tails = {}
    try:
        start_processes(plan, plan.nodes, children, tails)
        failed = watch(children)
    except KeyboardInterrupt:
        stop(children)
        print('srrc-rig: interrupted', file=sys.stderr)
        return 130
    stop(children)
    return 1 if report_failures(children, tails, failed) else 0


def report_failures(children, tails, failed=()):
    """Name every child that failed (or is in ``failed``) with its last lines; return them."""
    failed = set(failed) | {node for node, child in children.items()
                            if child.returncode not in (0, -signal.SIGINT)}
    for node in sorted(failed):
        print(f'srrc-rig: {node} failed (exit {children[node].returncode}); last lines:\n  '
              + '\n  '.join(tails[node][-8:]), file=sys.stderr)
    return failed


def watch(children):
    """Wait for the drive to finish; a node that dies first fails the run."""
    drive = children['drive']
    while drive.poll() is None:
        early = {n for n, c in children.items() if n != 'drive' and c.poll() is not None}
        if early:
            return early
        time.sleep(0.05)
    return set() if drive.returncode == 0 else {'drive'}


def stop(children, grace=10.0):
    """SIGINT every running child, then SIGKILL what outlives ``grace`` seconds."""
    for child in children.values():
        if child.poll() is None:
            child.send_signal(signal.SIGINT)
    deadline = time.monotonic() + grace
    for child in children.values():
        try:
            child.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()


def run_single_process(plan):
    """
    The control nodes in this process on one executor; return the exit status.

    The recorder (with --bag) still runs as its own process: compressing chunks and writing
    the file must never hold up the loop's thread.
    """
    confine_this_process()
    import rclpy
    from rclpy.parameter import Parameter

    from srrc_ros.nodes import common

    classes = node_classes()
    recorder, tails = {}, {}
    if 'recorder' in plan.nodes:
        start_processes(plan, ['recorder'], recorder, tails)
    if plan.rt_priority:
        fifo(plan.rt_priority)  # after the recorder started: it keeps normal scheduling
    rclpy.init(args=['--ros-args', '-r', f'__ns:={plan.namespace}',
                     '--params-file', str(plan.args.params.resolve())])
    nodes = {}
    code = 0
    try:
        for name in plan.nodes:
            if name == 'recorder':
                continue
            kwargs = {'parameter_overrides': [Parameter(k, value=v)
                                              for k, v in plan.overrides(name).items()]}
            if name == 'drive' and 'remap' in plan.drive_overrides:
                kwargs['cli_args'] = ['--ros-args', '-r', plan.drive_overrides['remap']]
            nodes[name] = classes[name](**kwargs)
        executor = common.make_executor()
        for node in nodes.values():
            executor.add_node(node)
        with common.settled_heap():
            common.spin_until_done(executor, nodes['drive'].done)
        code = nodes['drive'].exit_code
    except ConfigError as error:
        print(f'srrc-rig: invalid configuration: {error}', file=sys.stderr)
        code = 2
    except KeyboardInterrupt:
        code = 130
    finally:
        for node in reversed(list(nodes.values())):
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
        stop(recorder)
    if report_failures(recorder, tails):
        code = code or 1
    return code


def node_classes():
    """The node classes by executable name (imported here: they need rclpy)."""
    from srrc_ros.nodes.disturbance_injector import DisturbanceInjectorNode
    from srrc_ros.nodes.disturbance_observer import DisturbanceObserverNode
    from srrc_ros.nodes.drive import DriveNode
    from srrc_ros.nodes.speed_controller import SpeedControllerNode
    return {'drive': DriveNode, 'disturbance_observer': DisturbanceObserverNode,
            'speed_controller': SpeedControllerNode,
            'disturbance_injector': DisturbanceInjectorNode}


def main(argv=None):
    """Console script entry point."""
    args = parse_args(argv)
    try:
        experiment = load_experiment(args.params)  # fail fast, naming the bad value
    except ConfigError as error:
        print(f'srrc-rig: invalid configuration in {args.params}: {error}', file=sys.stderr)
        return 2
    plan = Plan(args)
    check_rt_priority(plan)
    duration = args.duration if args.duration is not None else experiment.duration
    print(f"srrc-rig: {', '.join(plan.nodes)} in {plan.namespace}; "
          f"{plan.mode} mode, {duration:g} s"
          + (f', recording to {args.bag}' if args.bag else '')
          + (f', SCHED_FIFO priority {plan.rt_priority}' if plan.rt_priority else ''),
          flush=True)
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix='srrc-rig-') as directory:
        plan.write_overrides(directory)
        code = run_single_process(plan) if args.single_process else run_processes(plan)
    print(f'srrc-rig: {"done" if code == 0 else "FAILED"} in {time.monotonic() - started:.1f} s',
          flush=True)
    return code


if __name__ == '__main__':
    raise SystemExit(main())
