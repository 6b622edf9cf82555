"""Recorder node: raw subscriptions written untouched into a rosbag2-compatible MCAP bag.

Every subscription is ``raw=True``; the CDR bytes are written as received (never
re-serialized). QoS: reliable, volatile, keep_last(``depth``, 1000 by default).

Executor (parameter ``executor``):

- ``events`` (default): ``rclpy.experimental.EventsExecutor``, about 5x cheaper per message
  (measured here: 6 topics at 2 kHz, 18 % CPU and nothing lost, against 80 % CPU and half the
  messages lost with the SingleThreadedExecutor). rclpy 7.1.6's EventsExecutor crashes
  ("SystemError: null argument to internal routine") on callbacks that take message info, so
  log time = publish time = system time at the callback (ns).
- ``single``: ``SingleThreadedExecutor`` with message info: log time = the middleware's
  ``received_timestamp``, publish time = the publisher's ``source_timestamp``, and gaps in
  ``publication_sequence_number`` are reported as drops in /diagnostics. Enough for one or two
  1 kHz topics, not for the whole suite.

Start-up order (parameters ``drive_topics``, ``wait_for_topics``, ``match_timeout_s``): the
drive's topics (``joint_states`` and ``/clock`` by default) are subscribed last, only once
every other recorded topic is matched: a publisher of a drive topic is in the graph (so the
drive, which ``srrc-rig`` starts after everything else, is up; a drive topic in the recorder's
namespace counts first, so another rig's global ``/clock`` does not open the gate), and every
other topic that has publishers in the graph has all of them matched by the recorder's subscription
(``Subscription.get_publisher_count()`` against the graph's ``count_publishers``, not counting
best-effort publishers, which a reliable subscription never matches). A topic nobody publishes
(``speed_reference`` when the speed controller takes its reference from that topic, and no
operator publishes yet) is not waited for. ``wait_for_topics`` replaces the automatic set by
an explicit list that must each have >= 1 matched publisher (useful when a node may come up
after the drive). In lockstep the drive waits until ``expected_subscribers`` joint_states
subscribers are matched, so it cannot publish sample 0 before the recorder has matched every
controller's publisher, and nothing of a run is lost (publishers keep 100 samples of reliable
history for a recorder that lags). After ``match_timeout_s`` (10 s) the drive topics are
subscribed anyway and the topics still unmatched are named in a warning.

Known rmw_fastrtps padding quirk: JointStates with empty arrays published through rclpy's
message objects arrive with 8 trailing bytes past the message (rmw_fastrtps_cpp counts
alignment padding of the empty double sequences in its serialized size); the suite's nodes
send exact-size bytes (``srrc_ros.wire``). Messages are stored as received; see
``srrc_ros.bag.reader`` for reading padded ones with ``rosbags``, whose strict
``deserialize_cdr`` rejects them.

Runs at ``niceness`` 10 by default (every thread, DDS's included): the recorder yields the
CPU to the control loop, and its 1000-deep queues absorb the delay.

Before and while recording, the recorder discovers the nodes in its namespace and fetches all
their parameters (rcl_interfaces ``list_parameters`` / ``get_parameters``, asynchronously with a
timeout), and writes them as metadata records ``params:<fully-qualified node name>`` (values
JSON-encoded), plus ``srrc_ros`` (package version, topics, start time). SIGINT / SIGTERM close
the bag properly (summary + ``metadata.yaml``).
"""

import datetime
import json
import os
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import IntegerRange, ParameterDescriptor, ParameterType
from rcl_interfaces.srv import GetParameters, ListParameters
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from srrc_ros.bag import schemas
from srrc_ros.bag.writer import BagWriter, package_version
from srrc_ros.nodes.common import on_stop_signals, settled_heap

DEFAULT_TOPICS = (
    'joint_states', 'speed_reference', 'torque_reference', 'motor_torque_command',
    'disturbance_estimate', 'load_torque_command', '/diagnostics', '/clock')
DRIVE_TOPICS = ('joint_states', '/clock')
KNOWN_TYPES = {
    'joint_states': JointState, 'speed_reference': JointState, 'torque_reference': JointState,
    'motor_torque_command': JointState, 'disturbance_estimate': JointState,
    'load_torque_command': JointState, 'diagnostics': DiagnosticArray, 'clock': Clock}


def parameter_value(value):
    """Convert an ``rcl_interfaces/ParameterValue`` into a plain Python value."""
    kind = value.type
    table = {
        ParameterType.PARAMETER_BOOL: 'bool_value',
        ParameterType.PARAMETER_INTEGER: 'integer_value',
        ParameterType.PARAMETER_DOUBLE: 'double_value',
        ParameterType.PARAMETER_STRING: 'string_value',
        ParameterType.PARAMETER_BYTE_ARRAY: 'byte_array_value',
        ParameterType.PARAMETER_BOOL_ARRAY: 'bool_array_value',
        ParameterType.PARAMETER_INTEGER_ARRAY: 'integer_array_value',
        ParameterType.PARAMETER_DOUBLE_ARRAY: 'double_array_value',
        ParameterType.PARAMETER_STRING_ARRAY: 'string_array_value',
    }
    if kind not in table:
        return None
    result = getattr(value, table[kind])
    if kind == ParameterType.PARAMETER_BYTE_ARRAY:
        return [int.from_bytes(b, 'little') if isinstance(b, bytes) else int(b) for b in result]
    if isinstance(result, (list, tuple)) or hasattr(result, 'tolist'):
        return list(result.tolist() if hasattr(result, 'tolist') else result)
    return result


def set_niceness(value):
    """Give every thread of this process (DDS's included) at least nice ``value``."""
    for task in os.listdir('/proc/self/task'):
        tid = int(task)
        try:
            if os.getpriority(os.PRIO_PROCESS, tid) < value:
                os.setpriority(os.PRIO_PROCESS, tid, value)
        except OSError:  # a thread that ended meanwhile
            pass


def json_value(value):
    """JSON-encode a parameter value; NaN / inf become the strings JSON allows Python to read."""
    return json.dumps(value)


class Recorder(Node):
    """Record the suite's topics into a bag directory (see module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('recorder', **kwargs)
        self.declare_parameter('bag_path', '')
        self.declare_parameter('topics', list(DEFAULT_TOPICS))
        self.declare_parameter('chunk_size', 1024 * 1024)
        self.declare_parameter('chunk_period_s', 1.0)
        self.declare_parameter('depth', 1000)
        self.declare_parameter('param_timeout_s', 10.0)
        self.declare_parameter('discovery_period_s', 0.5)
        self.declare_parameter('diagnostics_period_s', 1.0)
        self.declare_parameter('executor', 'events')
        self.declare_parameter('drive_topics', list(DRIVE_TOPICS), ParameterDescriptor(
            description='topics subscribed only once every other topic is matched'))
        # [''] rather than []: rclpy types an empty list default as a byte array.
        self.declare_parameter('wait_for_topics', [''], ParameterDescriptor(
            description='topics that must be matched before the drive topics are subscribed '
                        "(['']: every other topic with publishers in the graph)"))
        self.declare_parameter('match_timeout_s', 10.0)
        self.declare_parameter('niceness', 10, ParameterDescriptor(
            description='run at this nice value or lower priority: the recorder yields the '
                        'CPU to the control loop and its queues absorb the delay',
            read_only=True, integer_range=[IntegerRange(from_value=0, to_value=19, step=1)]))
        bag_path = self.get_parameter('bag_path').value
        if not bag_path:
            stamp = datetime.datetime.now().strftime('%Y_%m_%d-%H_%M_%S')
            bag_path = os.path.join('bags', f'srrc_{stamp}')
        self.bag_path = bag_path
        self.writer = BagWriter(bag_path,
                                chunk_size=self.get_parameter('chunk_size').value,
                                chunk_period_s=self.get_parameter('chunk_period_s').value)
        depth = self.get_parameter('depth').value
        self.qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
        self.topics = [self.resolve_topic_name(t) for t in self.get_parameter('topics').value]
        self.subscriptions_by_topic = {}
        self.counts = {t: 0 for t in self.topics}
        self.gaps = {t: 0 for t in self.topics}
        self.last_sequence = {}
        self.params_pending = {}
        self.closed = False
        self.writer.add_metadata('srrc_ros', {
            'version': package_version(), 'topics': json.dumps(self.topics),
            'namespace': self.get_namespace(), 'started': datetime.datetime.now().isoformat(),
        })
        drive_topics = {self.resolve_topic_name(t) for t in self.get_parameter(
            'drive_topics').value}
        self.deferred = [t for t in self.topics if t in drive_topics]
        self.wait_for = [self.resolve_topic_name(t) for t in self.get_parameter(
            'wait_for_topics').value if t]
        self.gate_open = not self.deferred
        self.gate_since = time.monotonic()
        for topic in self.topics:
            if topic not in self.deferred:
                self._subscribe_known(topic)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        if not self.gate_open:
            self.gate_timer = self.create_timer(0.02, self._check_gate)
        self.create_timer(self.get_parameter('discovery_period_s').value, self._discover)
        self.create_timer(self.get_parameter('diagnostics_period_s').value, self._diagnose)
        self.get_logger().info(f'recording {len(self.topics)} topics to {bag_path}')

    # --- subscriptions -----------------------------------------------------------------------

    def _subscribe_known(self, topic):
        msg_type = KNOWN_TYPES.get(topic.rsplit('/', 1)[-1])
        if msg_type is not None:
            self._subscribe(topic, msg_type)

    def unmatched_topics(self):
        """Recorded topics (not the drive's) whose publishers are not all matched yet."""
        unmatched = []
        if self.wait_for:
            for topic in self.wait_for:
                sub = self.subscriptions_by_topic.get(topic)
                if sub is None or sub.get_publisher_count() < 1:
                    unmatched.append(topic)
            return unmatched
        for topic in self.topics:
            if topic in self.deferred:
                continue
            offered = sum(1 for i in self.get_publishers_info_by_topic(topic)
                          if i.qos_profile.reliability != ReliabilityPolicy.BEST_EFFORT)
            if offered == 0:
                continue
            sub = self.subscriptions_by_topic.get(topic)
            if sub is None or sub.get_publisher_count() < offered:
                unmatched.append(topic)
        return unmatched

    def _check_gate(self):
        """Subscribe the drive topics once everything else is matched (module docstring)."""
        if self.gate_open or self.closed:
            return
        namespace = self.get_namespace().rstrip('/') + '/'
        own = [t for t in self.deferred if namespace != '/' and t.startswith(namespace)]
        drive_up = any(self.count_publishers(t) > 0 for t in own or self.deferred)
        unmatched = self.unmatched_topics()
        waited = time.monotonic() - self.gate_since
        timed_out = waited > self.get_parameter('match_timeout_s').value
        if not (drive_up and not unmatched) and not timed_out:
            return
        self.gate_open = True
        self.gate_timer.cancel()
        if unmatched:
            self.get_logger().warning(
                f'after {waited:.1f} s still not matched to every publisher of: '
                f'{", ".join(unmatched)}; subscribing {", ".join(self.deferred)} anyway '
                f'(the start of the run may be missing on those topics)')
        elif not drive_up:
            self.get_logger().info(f'no publisher of {", ".join(self.deferred)} after '
                                   f'{waited:.1f} s; subscribing anyway')
        else:
            self.get_logger().info(f'every publisher matched after {waited:.2f} s; '
                                   f'subscribing {", ".join(self.deferred)}')
        for topic in self.deferred:
            self._subscribe_known(topic)

    def _subscribe(self, topic, msg_type):
        type_name = '{}/msg/{}'.format(msg_type.__module__.split('.')[0], msg_type.__name__)

        if self.get_parameter('executor').value == 'events':
            def callback(data, topic=topic, type_name=type_name):
                self._on_message(topic, type_name, data, None)
        else:
            def callback(data, info, topic=topic, type_name=type_name):
                self._on_message(topic, type_name, data, info)

        self.subscriptions_by_topic[topic] = self.create_subscription(
            msg_type, topic, callback, self.qos, raw=True)

    def _on_message(self, topic, type_name, data, info):
        if self.closed:
            return
        if not self.writer.has_topic(topic):
            offered = [i.qos_profile for i in self.get_publishers_info_by_topic(topic)]
            hashes = [str(i.topic_type_hash) for i in self.get_publishers_info_by_topic(topic)]
            type_hash = schemas.type_hash(type_name) or (hashes[0] if hashes else '')
            self.writer.add_topic(topic, type_name, qos_profiles=offered or None,
                                  type_hash=type_hash)
        if isinstance(info, dict):
            log_ns = info.get('received_timestamp') or time.time_ns()
            pub_ns = info.get('source_timestamp') or log_ns
            seq = info.get('publication_sequence_number')
        else:
            log_ns = pub_ns = time.time_ns()
            seq = None
        self.writer.write(topic, data, log_ns, pub_ns, seq or 0)
        self.counts[topic] = self.counts.get(topic, 0) + 1
        if seq is not None:
            # Per-publisher sequence numbers are not separable here; count only forward jumps
            # on single-publisher topics as drops.
            last = self.last_sequence.get(topic)
            if last is not None and seq > last + 1:
                self.gaps[topic] = self.gaps.get(topic, 0) + (seq - last - 1)
            self.last_sequence[topic] = seq

    # --- discovery: unknown topic types and node parameters -----------------------------------

    def _discover(self):
        if self.closed:
            return
        pending = [t for t in self.topics if t not in self.subscriptions_by_topic
                   and (self.gate_open or t not in self.deferred)]
        if pending:
            for name, types in self.get_topic_names_and_types():
                if name in pending and types:
                    try:
                        self._subscribe(name, schemas.import_message_class(types[0]))
                    except (ImportError, AttributeError, ValueError) as exc:
                        self.get_logger().warning(f'cannot record {name}: {exc}')
        own = self.get_fully_qualified_name()
        namespace = self.get_namespace()
        timeout = self.get_parameter('param_timeout_s').value
        now = time.monotonic()
        for name, ns in self.get_node_names_and_namespaces():
            fqn = (ns.rstrip('/') + '/' + name) if ns != '/' else '/' + name
            if fqn == own:
                continue
            if namespace != '/' and not (ns == namespace or ns.startswith(namespace + '/')):
                continue
            entry = self.params_pending.get(fqn)
            if entry is None:
                self.params_pending[fqn] = entry = {
                    'state': 'waiting', 'since': now,
                    'list': self.create_client(ListParameters, fqn + '/list_parameters'),
                    'get': self.create_client(GetParameters, fqn + '/get_parameters')}
            if entry['state'] != 'waiting':
                continue
            if entry['list'].service_is_ready() and entry['get'].service_is_ready():
                entry['state'] = 'listing'
                entry['since'] = now
                future = entry['list'].call_async(ListParameters.Request())
                future.add_done_callback(lambda f, fqn=fqn: self._on_list(fqn, f))
            elif now - entry['since'] > timeout:
                self._finish_params(fqn, 'failed')
                self.get_logger().warning(f'no parameter services on {fqn}')

    def _finish_params(self, fqn, state):
        entry = self.params_pending[fqn]
        entry['state'] = state
        for key in ('list', 'get'):
            if entry.get(key) is not None:
                self.destroy_client(entry[key])
                entry[key] = None

    def _on_list(self, fqn, future):
        result = future.result()
        if result is None or self.closed:
            self._finish_params(fqn, 'failed')
            return
        names = list(result.result.names)
        self.params_pending[fqn]['state'] = 'getting'
        future = self.params_pending[fqn]['get'].call_async(GetParameters.Request(names=names))
        future.add_done_callback(lambda f, fqn=fqn, names=names: self._on_get(fqn, names, f))

    def _on_get(self, fqn, names, future):
        result = future.result()
        self._finish_params(fqn, 'done' if result is not None else 'failed')
        if result is None or self.closed:
            return
        values = {n: json_value(parameter_value(v)) for n, v in zip(names, result.values)}
        self.writer.add_metadata('params:' + fqn, values)
        self.get_logger().info(f'stored {len(values)} parameters of {fqn}')

    # --- status -------------------------------------------------------------------------------

    def _diagnose(self):
        if self.closed:
            return
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK, name=self.get_fully_qualified_name(),
            message=f'recording to {self.bag_path}', hardware_id='')
        status.values = [KeyValue(key='messages ' + t, value=str(c))
                         for t, c in sorted(self.counts.items())]
        status.values += [KeyValue(key='dropped ' + t, value=str(g))
                          for t, g in sorted(self.gaps.items()) if g]
        if any(self.gaps.values()):
            status.level = DiagnosticStatus.WARN
            status.message += ' (gaps seen)'
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(msg)

    def close(self):
        """Close the bag (summary + ``metadata.yaml``); safe to call twice."""
        if self.closed:
            return
        self.closed = True
        self.writer.close()
        self.get_logger().info(
            f'closed {self.bag_path}: {self.writer.message_count} messages')


def main(args=None):
    """Run the recorder until SIGINT / SIGTERM, then close the bag."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    stop = {'flag': False}
    on_stop_signals(lambda: stop.update(flag=True))
    try:
        node = Recorder()
        # A process property, so set here and not by the node: a Recorder built inside
        # another process must not slow that process's other nodes down.
        set_niceness(node.get_parameter('niceness').value)
        if node.get_parameter('executor').value == 'events':
            from rclpy.experimental import EventsExecutor
            executor = EventsExecutor()
        else:
            executor = SingleThreadedExecutor()
        executor.add_node(node)
        with settled_heap():
            while rclpy.ok() and not stop['flag']:
                executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
