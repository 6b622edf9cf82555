"""srrc-replay: publish a recorded bag again, with its original timing and a /clock.

``srrc-replay BAG [--rate R] [--topics T ...] [--start S] [--loop] [--remap OLD:=NEW ...]``

Messages are published as the recorded CDR bytes (``Publisher.publish(bytes)`` publishes a
serialized message without re-serialization), spaced like their log times divided by ``R``
(``--rate 0``: as fast as possible). ``/clock`` (rosgraph_msgs/Clock) carries the bag's log
times: just before every message whose log time is later than the last clock sent, and at
``--clock-hz`` (bag time) while waiting between messages, so nodes with ``use_sim_time:=true``
see the recorded time line. A recorded ``/clock`` is not replayed (the
generated one replaces it) unless named in ``--topics``.
"""

import argparse
import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from srrc_ros.bag import schemas
from srrc_ros.bag.reader import read_bag

REPLAY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)


def parse_remaps(items):
    """Turn ``['OLD:=NEW', ...]`` into ``{OLD: NEW}`` (names made absolute)."""
    remaps = {}
    for item in items or ():
        if ':=' not in item:
            raise ValueError(f'remap must look like OLD:=NEW, got {item!r}')
        old, new = item.split(':=', 1)
        remaps['/' + old.lstrip('/')] = '/' + new.lstrip('/')
    return remaps


def select_messages(bag, topics=None, start_s=0.0):
    """Return the bag's messages to replay: by topic (exact or suffix match), after start_s."""
    if topics:
        chosen = {bag.resolve(t) for t in topics} - {None}
    else:
        chosen = set(bag.topics) - {'/clock'}
    first = bag.start_ns or 0
    start_ns = first + int(start_s * 1e9)
    return [m for m in bag.raw_messages(sorted(chosen)) if m.log_time_ns >= start_ns]


class Replayer:
    """Publish selected messages of a bag through ``node`` (see module docstring).

    :param rate: time scale (2.0 = twice as fast; 0 = no waiting).
    :param clock_hz: /clock rate in bag time [Hz]; 0 disables /clock.
    """

    def __init__(self, node, bag, topics=None, start_s=0.0, rate=1.0, remap=None,
                 clock_hz=1000.0, progress=True):
        self.node = node
        self.bag = bag
        self.rate = float(rate)
        self.remap = remap or {}
        self.messages = select_messages(bag, topics, start_s)
        self.progress = progress
        self.clock_period_ns = int(1e9 / clock_hz) if clock_hz > 0 else 0
        self.publishers = {}
        for topic in sorted({m.topic for m in self.messages}):
            msg_class = schemas.import_message_class(bag.topics[topic].type)
            self.publishers[topic] = node.create_publisher(
                msg_class, self.remap.get(topic, topic), REPLAY_QOS)
        self.clock_pub = node.create_publisher(Clock, '/clock', 10) if clock_hz > 0 else None
        self.published = {t: 0 for t in self.publishers}

    def wait_for_subscribers(self, timeout_s):
        """Wait up to ``timeout_s`` until every publisher has a subscriber; returns whether so."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all(p.get_subscription_count() > 0 for p in self.publishers.values()):
                time.sleep(0.2)   # let the reliable endpoints finish matching
                return True
            time.sleep(0.02)
        return False

    def _clock(self, stamp_ns):
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(int(stamp_ns), 1_000_000_000)
        self.clock_pub.publish(msg)

    def run_once(self):
        """Publish every selected message once with its recorded spacing; returns the count."""
        if not self.messages:
            return 0
        first = self.messages[0].log_time_ns
        last = self.messages[-1].log_time_ns
        wall0 = time.monotonic()
        next_clock = first
        last_clock = -1
        next_report = wall0 + 1.0
        count = 0
        for msg in self.messages:
            if self.rate > 0:
                delay = wall0 + (msg.log_time_ns - first) * 1e-9 / self.rate - time.monotonic()
                if delay > 0:
                    # Publish /clock ticks that fall inside the wait.
                    while (self.clock_pub is not None and next_clock < msg.log_time_ns
                           and delay > 0):
                        self._clock(next_clock)
                        last_clock = next_clock
                        next_clock += self.clock_period_ns
                        delay = (wall0 + (msg.log_time_ns - first) * 1e-9 / self.rate
                                 - time.monotonic())
                        step = min(delay, self.clock_period_ns * 1e-9 / self.rate)
                        if step > 0:
                            time.sleep(step)
                    if delay > 0:
                        time.sleep(delay)
            if self.clock_pub is not None and msg.log_time_ns > last_clock:
                self._clock(msg.log_time_ns)
                last_clock = msg.log_time_ns
                next_clock = max(next_clock, msg.log_time_ns + self.clock_period_ns)
            self.publishers[msg.topic].publish(msg.data)
            self.published[msg.topic] += 1
            count += 1
            if self.progress and time.monotonic() >= next_report:
                next_report += 1.0
                done = (msg.log_time_ns - first) * 1e-9
                total = (last - first) * 1e-9
                print(f'\r[srrc-replay] {done:7.2f} / {total:.2f} s bag time '
                      f'({100 * done / total if total else 100:5.1f} %), {count} messages',
                      end='', file=sys.stderr, flush=True)
        if self.progress:
            print(f'\r[srrc-replay] done: {count} messages in '
                  f'{time.monotonic() - wall0:.2f} s', file=sys.stderr, flush=True)
        return count


def build_parser():
    """Return the argument parser of ``srrc-replay``."""
    parser = argparse.ArgumentParser(prog='srrc-replay', description=__doc__.split('\n')[0])
    parser.add_argument('bag', help='bag directory or .mcap file')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='time scale (2 = twice as fast, 0 = as fast as possible)')
    parser.add_argument('--topics', nargs='+', help='topics to replay (default: all)')
    parser.add_argument('--start', type=float, default=0.0, help='skip the first S seconds')
    parser.add_argument('--loop', action='store_true', help='replay until interrupted')
    parser.add_argument('--remap', nargs='+', default=[], metavar='OLD:=NEW',
                        help='publish topic OLD as NEW')
    parser.add_argument('--clock-hz', type=float, default=1000.0,
                        help='/clock rate in bag time, Hz (0: no /clock)')
    parser.add_argument('--wait', type=float, default=2.0,
                        help='wait up to S seconds for subscribers before starting')
    parser.add_argument('--quiet', action='store_true', help='no progress output')
    return parser


def main(argv=None):
    """Entry point of ``srrc-replay``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = []
    if '--ros-args' in argv:
        i = argv.index('--ros-args')
        argv, ros_args = argv[:i], argv[i:]
    args = build_parser().parse_args(argv)
    bag = read_bag(args.bag)
    rclpy.init(args=['srrc-replay'] + ros_args)
    node = rclpy.create_node('replay')
    try:
        replayer = Replayer(node, bag, args.topics, args.start, args.rate,
                            parse_remaps(args.remap), args.clock_hz, not args.quiet)
        replayer.wait_for_subscribers(args.wait)
        while True:
            replayer.run_once()
            if not args.loop:
                break
        # Give reliable readers a moment to fetch the last samples before the writer goes.
        time.sleep(0.5)
        print('published ' + ', '.join(f'{t}: {n}' for t, n in replayer.published.items()),
              flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
