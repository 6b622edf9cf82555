"""
The rclpy floor: a bare three-hop echo of the lockstep graph's JointState messages.

``source`` publishes sample k as a two-joint JointState (position, velocity, effort, like the
drive); ``relay1`` answers it with a one-joint JointState stamped k (like speed_controller),
``relay2`` answers that (like disturbance_observer), and the source publishes sample k+1 when
the answer arrives. Nothing else is computed: messages are preallocated and only their stamp
and values change, so the rate is what rclpy, the executor and Fast DDS allow.

Run as ``python -m srrc_ros.bench.echo --role relay1|relay2|source`` (one process per role)
or ``--role all`` (three nodes in one process on one executor). The source prints one JSON
line ``{"samples": n, "seconds": s, "rate": n/s}`` after ``--samples`` timed samples (after
``--warmup`` untimed ones). Executor: ``srrc_ros.nodes.common.make_executor`` (the same choice
as the nodes: EventsExecutor unless SRRC_EXECUTOR=single).
"""

import argparse
import json
import sys
import time

from rclpy.node import Node
from sensor_msgs.msg import JointState

TOPICS = ('echo/joint_states', 'echo/torque_reference', 'echo/motor_torque_command')


def qos():
    """The control QoS of the node suite (reliable, keep last 10)."""
    from srrc_ros.nodes.common import CONTROL_QOS
    return CONTROL_QOS


def one_joint(name, field):
    """A preallocated one-joint JointState with a zero value in ``field``."""
    msg = JointState()
    msg.name = [name]
    setattr(msg, field, [0.0])
    return msg


class Relay(Node):
    """Answer every message on ``inbox`` with a one-joint message on ``outbox``."""

    def __init__(self, name, inbox, outbox):
        super().__init__(name)
        self.out = one_joint('motor', 'effort')
        self.publisher = self.create_publisher(JointState, outbox, qos())
        self.create_subscription(JointState, inbox, self.on_message, qos())

    def on_message(self, msg):
        """Copy the stamp, publish the preallocated answer."""
        self.out.header.stamp = msg.header.stamp
        self.out.effort[0] = msg.velocity[0] if msg.velocity else msg.effort[0]
        self.publisher.publish(self.out)


class Source(Node):
    """Publish sample k+1 when the answer to sample k arrives; time ``samples`` of them."""

    def __init__(self, samples, warmup, relays=2):
        super().__init__('echo_source')
        from rclpy.task import Future
        self.samples, self.warmup, self.relays = samples, max(1, warmup), relays
        self.done = Future()
        self.k = 0
        self.started = None
        self.msg = JointState()
        self.msg.name = ['motor', 'load']
        self.msg.position = [0.0, 0.0]
        self.msg.velocity = [0.0, 0.0]
        self.msg.effort = [0.0, 0.0]
        self.publisher = self.create_publisher(JointState, TOPICS[0], qos())
        self.create_subscription(JointState, TOPICS[-1], self.on_answer, qos())
        self.timer = self.create_timer(0.05, self.wait_for_graph)
        self.ready_since = None
        self.sent = None
        self.resent = 0

    def wait_for_graph(self):
        """Start (from inside the executor) once the relays are matched and settled."""
        if self.sent is not None:  # running: re-send a sample lost before the graph matched
            if time.monotonic() - self.sent > 0.5:
                self.resent += 1
                self.publish_sample()
            return
        matched = (self.publisher.get_subscription_count() >= 1
                   and self.count_publishers(self.resolve_topic_name(TOPICS[-1])) >= 1)
        if not matched:
            return
        now = time.monotonic()
        if self.ready_since is None:
            self.ready_since = now
        elif now - self.ready_since > 0.3:
            self.publish_sample()

    def publish_sample(self):
        """Publish sample k (stamp k ms)."""
        stamp = self.msg.header.stamp
        stamp.sec, stamp.nanosec = divmod(self.k * 1_000_000, 1_000_000_000)
        self.msg.velocity[0] = float(self.k)
        self.sent = time.monotonic()
        self.publisher.publish(self.msg)

    def on_answer(self, msg):
        """Sample k answered: next one, or finish."""
        if msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec != self.k * 1_000_000:
            return
        self.k += 1
        if self.k == self.warmup:
            self.started = time.perf_counter()
            self.timer.cancel()  # no re-sends (nor their timer) inside the timed part
        if self.k >= self.warmup + self.samples:
            seconds = time.perf_counter() - self.started
            self.done.set_result({'samples': self.samples, 'seconds': seconds,
                                  'rate': self.samples / seconds, 'resent': self.resent})
            return
        self.publish_sample()


def make_nodes(role, samples, warmup):
    """The nodes of one role ('all' = the whole echo)."""
    nodes = []
    if role in ('relay1', 'all'):
        nodes.append(Relay('echo_relay1', TOPICS[0], TOPICS[1]))
    if role in ('relay2', 'all'):
        nodes.append(Relay('echo_relay2', TOPICS[1], TOPICS[2]))
    if role in ('source', 'all'):
        nodes.append(Source(samples, warmup))
    return nodes


def main(argv=None):
    """Run one role of the echo; the source prints its JSON result."""
    parser = argparse.ArgumentParser(prog='srrc-echo', description=__doc__.split('\n\n')[0])
    parser.add_argument('--role', required=True, choices=('source', 'relay1', 'relay2', 'all'))
    parser.add_argument('--samples', type=int, default=5000)
    parser.add_argument('--warmup', type=int, default=200)
    parser.add_argument('--timeout', type=float, default=120.0)
    args = parser.parse_args(argv)
    from srrc_ros.tools.common import confine_this_process
    confine_this_process()
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from srrc_ros.nodes.common import make_executor

    rclpy.init()
    nodes = make_nodes(args.role, args.samples, args.warmup)
    executor = make_executor()
    for node in nodes:
        executor.add_node(node)
    code = 0
    try:
        source = nodes[-1] if args.role in ('source', 'all') else None
        if source is None:
            from rclpy.task import Future

            from srrc_ros.nodes.common import spin_until_done
            spin_until_done(executor, Future())  # bounded slices: SIGINT ends it
        else:
            deadline = time.monotonic() + args.timeout
            while rclpy.ok() and not source.done.done() and time.monotonic() < deadline:
                executor.spin_until_future_complete(source.done, timeout_sec=0.5)
            if source.done.done():
                print(json.dumps(source.done.result()), flush=True)
            else:
                print(json.dumps({'error': f'echo stalled at sample {source.k}'}), flush=True)
                code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
