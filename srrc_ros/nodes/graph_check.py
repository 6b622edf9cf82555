"""
Foreign publishers: every input topic of a node must have exactly one publisher.

``watch_publishers(node, topic)`` (called by ``common.subscribe_joints``) adds a topic to the
node's check, which runs on a slow wall-clock timer, never per sample. A second publisher is
an ERROR fault on the node's diagnostics, ``publishers <topic>``, naming every publishing
node; it clears when the topic is back to one publisher.
"""

from rclpy.clock import Clock, ClockType

CHECK_PERIOD_S = 1.0


class PublisherCheck:
    """The set of input topics of one node and the timer that checks them."""

    def __init__(self, node, period_s=CHECK_PERIOD_S) -> None:
        self.node = node
        self.topics = []
        self.faulted = set()
        self.timer = node.create_timer(period_s, self.check,
                                       clock=Clock(clock_type=ClockType.STEADY_TIME))

    def watch(self, topic) -> None:
        """Check ``topic`` (relative or absolute) from the next timer tick on."""
        name = self.node.resolve_topic_name(topic)
        if name not in self.topics:
            self.topics.append(name)

    def check(self) -> None:
        """Raise or clear the fault of each watched topic."""
        diagnostics = getattr(self.node, 'diagnostics', None)
        if diagnostics is None:
            return
        for topic in self.topics:
            publishers = self.node.get_publishers_info_by_topic(topic)
            key = f'publishers {topic}'
            if len(publishers) > 1:
                names = sorted(qualified(p.node_namespace, p.node_name) for p in publishers)
                message = (f'{len(publishers)} publishers on {topic} ({", ".join(names)}); '
                           f'exactly one expected')
                if diagnostics.faults.get(key) != message:
                    diagnostics.set_fault(key, message)
                    self.node.get_logger().error(message)
                    diagnostics.publish()
                self.faulted.add(topic)
            elif topic in self.faulted:
                self.faulted.discard(topic)
                diagnostics.set_fault(key, None)
                self.node.get_logger().info(f'{topic} is back to {len(publishers)} publisher(s)')


def qualified(namespace, name) -> str:
    """Fully qualified node name."""
    return f"{namespace.rstrip('/')}/{name}"


def watch_publishers(node, topic) -> None:
    """Add ``topic`` to ``node``'s publisher check (created on first use)."""
    check = getattr(node, 'publisher_check', None)
    if check is None:
        check = node.publisher_check = PublisherCheck(node)
    check.watch(topic)
