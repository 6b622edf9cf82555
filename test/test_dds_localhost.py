"""A real rclpy node owns no UDP socket bound to a non-loopback address (SHM-only profile).

/proc/<pid>/net/udp lists every socket of the network namespace, so the process's own sockets
are found through its file descriptors (``socket:[inode]``) and matched against those tables.
"""

from pathlib import Path
import socket
import subprocess
import sys
import time

from helpers import (
    is_loopback,
    make_ros_env,
    process_output,
    process_tree,
    REPO_ROOT,
    socket_inodes,
    sockets_of,
    start_command,
    stop_process,
    wait_for_output,
)
import pytest

UDP_TABLES = ('udp', 'udp6', 'udplite', 'udplite6')

TINY_NODE = r"""
import rclpy
from rclpy.executors import ExternalShutdownException
from sensor_msgs.msg import JointState

rclpy.init()
node = rclpy.create_node('dds_localhost_probe')
pub = node.create_publisher(JointState, 'joint_states', 10)
node.create_timer(0.01, lambda: pub.publish(JointState(name=['motor', 'load'])))
print('ready', flush=True)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
finally:
    node.destroy_node()
    rclpy.try_shutdown()
"""

UDP_ANY = r"""
import socket, sys, time
family, host = (socket.AF_INET6, sys.argv[2]) if ':' in sys.argv[2] else (socket.AF_INET,
                                                                         sys.argv[2])
s = socket.socket(family, socket.SOCK_DGRAM)
s.bind((host, 0))
print('ready', flush=True)
time.sleep(float(sys.argv[1]))
"""


SUBSCRIBER = r"""
import time

import rclpy
from sensor_msgs.msg import JointState

rclpy.init()
node = rclpy.create_node('dds_localhost_listener')
got = []
node.create_subscription(JointState, 'joint_states', got.append, 10)
start = time.monotonic()
while not got and time.monotonic() - start < 30.0:
    rclpy.spin_once(node, timeout_sec=0.1)
print(f'received {len(got)} after {time.monotonic() - start:.2f} s', flush=True)
node.destroy_node()
rclpy.try_shutdown()
"""


def udp_sockets(pid):
    """The UDP sockets (helpers.Socket) held by ``pid``'s tree (a launcher's nodes count too)."""
    return sockets_of(process_tree(pid), UDP_TABLES)


def non_loopback(sockets):
    return [s for s in sockets if not is_loopback(s.ip)]


def _observe(proc, seconds=1.5, interval=0.25):
    """Collect the UDP sockets of proc's tree over a short window (catches late ones)."""
    seen = set()
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and proc.poll() is None:
        seen.update(udp_sockets(proc.pid))
        time.sleep(interval)
    return sorted(seen, key=str)


def _total_sockets(pid):
    return sum(len(socket_inodes(p)) for p in process_tree(pid))


def _drive_node_available(env):
    probe = subprocess.run([sys.executable, '-c', 'import srrc_ros.nodes.drive'], env=env,
                           capture_output=True, timeout=120)
    return probe.returncode == 0


def _start_node(target, env):
    if target == 'tiny_node':
        return start_command([sys.executable, '-c', TINY_NODE], env=env), 'ready'
    if not _drive_node_available(env):
        pytest.skip('srrc_ros.nodes.drive does not import yet')
    argv = [sys.executable, '-m', 'srrc_ros.nodes.drive']
    config = REPO_ROOT / 'config'
    params = sorted(config.glob('table1*.yaml')) or sorted(config.glob('*.yaml'))
    if params:
        argv += ['--ros-args', '--params-file', str(params[0])]
    return start_command(argv, env=env), None


@pytest.mark.ros
@pytest.mark.parametrize('target', ['tiny_node', 'drive_node'])
def test_node_has_no_non_loopback_udp_socket(target, record_property):
    env = make_ros_env()
    proc, ready = _start_node(target, env)
    try:
        if ready:
            assert wait_for_output(proc, ready, timeout=60), process_output(proc)
        time.sleep(2.0)  # the participant, its discovery and its transports are up by now
        assert proc.poll() is None, f'node exited early:\n{process_output(proc)}'
        sockets = _observe(proc)
        total = _total_sockets(proc.pid)
        assert proc.poll() is None, f'node exited while observed:\n{process_output(proc)}'
    finally:
        stop_process(proc)
        proc.log_path.unlink(missing_ok=True)
    record_property('udp_sockets', len(sockets))
    print(f'{target}: {total} sockets, {len(sockets)} UDP: {sockets}')
    bad = non_loopback(sockets)
    assert not bad, f'{target} owns UDP sockets bound off the loopback: {bad}'


@pytest.mark.ros
def test_shm_only_graph_communicates():
    """The SHM-only profile still lets two processes talk (discovery works without UDP)."""
    env = make_ros_env()
    proc = start_command([sys.executable, '-c', TINY_NODE], env=env)
    try:
        assert wait_for_output(proc, 'ready', timeout=60), process_output(proc)
        result = subprocess.run([sys.executable, '-c', SUBSCRIBER], env=env,
                                capture_output=True, text=True, timeout=120)
    finally:
        stop_process(proc)
        proc.log_path.unlink(missing_ok=True)
    print(result.stdout, result.stderr)
    assert 'received 1' in result.stdout, result.stdout + result.stderr


@pytest.mark.ros
def test_checker_flags_localhost_discovery_range():
    """Positive control on a real node: the check sees what LOCALHOST does to the profile.

    With ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, rmw_fastrtps_cpp 8.4.3 ignores the SHM-only
    profile and opens UDP sockets on 0.0.0.0.

    If this starts failing after an rmw upgrade, LOCALHOST may have become safe; the suite
    still uses SYSTEM_DEFAULT (srrc_ros.DDS_ENV).
    """
    env = make_ros_env({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
    proc = start_command([sys.executable, '-c', TINY_NODE], env=env)
    try:
        assert wait_for_output(proc, 'ready', timeout=60), process_output(proc)
        time.sleep(2.0)
        sockets = _observe(proc)
    finally:
        stop_process(proc)
        proc.log_path.unlink(missing_ok=True)
    print(f'LOCALHOST range: {len(sockets)} UDP sockets: {sockets}')
    assert non_loopback(sockets), sockets


def binder_sockets(host):
    """The UDP sockets of a process that binds one UDP socket to ``host``."""
    proc = start_command([sys.executable, '-c', UDP_ANY, '60', host], env=make_ros_env())
    try:
        assert wait_for_output(proc, 'ready', timeout=30), process_output(proc)
        return udp_sockets(proc.pid)
    finally:
        stop_process(proc)
        proc.log_path.unlink(missing_ok=True)


@pytest.mark.parametrize('host, flagged', [('0.0.0.0', True), ('127.0.0.1', False)])
def test_checker_flags_wildcard_bind(host, flagged):
    """Positive control: the same check catches a socket bound to 0.0.0.0."""
    sockets = binder_sockets(host)
    assert len(sockets) == 1, sockets
    assert bool(non_loopback(sockets)) is flagged, sockets


def test_checker_flags_ipv6_wildcard_bind():
    if not socket.has_ipv6 or not Path('/proc/net/udp6').exists():
        pytest.skip('no IPv6 on this machine')
    assert non_loopback(binder_sockets('::')), binder_sockets
