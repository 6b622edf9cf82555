"""
drive node: the plant/drive interface, a lifecycle node over a drive backend.

Publishes ``joint_states`` (name [motor, load]; position rad, velocity rad/s, effort = the
torques actually applied [T_M, T_L] N m) and, in lockstep, ``/clock``; subscribes
``motor_torque_command`` and ``load_torque_command``. Backend by parameter (``sim`` or
``odrive_can``; each backend option is the parameter ``<backend>.<option>``).

Modes (DESIGN.md §5):

* ``lockstep``: publish sample k, wait for the commands stamped k, integrate one period,
  publish /clock and sample k+1. Deterministic; equals core.simulation.simulate. A sample
  that is not answered within ``resend_interval`` is published again (a late-joining node
  may have missed it); after ``lockstep_timeout`` the run fails naming the missing command.
* ``realtime``: a wall-clock timer at T_s samples the backend and applies the newest
  command (one sample of computation delay). A command that has not arrived by the next
  tick is a deadline miss. With no fresh motor command for ``command_timeout`` the watchdog
  applies zero torque, disables the drives and reports ERROR; it recovers when commands
  return. Backend faults do the same and latch until the node is re-activated.

Non-finite, misnamed or stale commands are dropped and counted, never applied.
"""

import time

from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rosgraph_msgs.msg import Clock as ClockMessage

from srrc_ros.core.rig import ConfigError, NS_PER_S
from srrc_ros.drives.base import backend_class
from srrc_ros.nodes.common import (
    current,
    declare,
    DIAGNOSTIC_PARAMS,
    JointPublisher,
    LOAD,
    LoopDiagnostics,
    MOTOR,
    Param,
    PUBLISH_QOS,
    rig_from,
    RIG_PARAMS,
    run,
    SrrcNode,
    subscribe_joints,
)
from srrc_ros.wire import FIELDS, single_value

DRIVE_PARAMS = [
    Param('backend', 'sim', "drive backend: 'sim' or 'odrive_can'", read_only=True),
    Param('mode', 'lockstep', "'lockstep' (simulation) or 'realtime' (wall clock)",
          read_only=True),
    Param('duration', 0.0, 'run length [s]; the node finishes after it (0 = run until '
          'stopped)', 0.0, 1e7),
    Param('delay_samples', 0, 'lockstep: samples of computation delay (0 or 1)', 0, 1),
    Param('command_timeout', 0.02, 'realtime watchdog: zero torque after this long without '
          'a fresh motor command [s]', 1e-4, 60.0),
    Param('require_load_command', True, 'lockstep: wait for load_torque_command too'),
    Param('expected_subscribers', 0, 'lockstep: joint_states subscribers to wait for before '
          'sample 0', 0, 100),
    Param('start_delay', 0.3, 'lockstep: wait this long after the graph is matched before '
          'sample 0, so every subscriber has matched the publishers too [s]', 0.0, 60.0),
    Param('resend_interval', 0.5, 'lockstep: re-publish an unanswered sample after [s]',
          1e-3, 60.0),
    Param('lockstep_timeout', 10.0, 'lockstep: fail when a sample stays unanswered [s]',
          1e-3, 3600.0),
    Param('autostart', True, 'configure and activate at start-up'),
]
STEADY = ClockType.STEADY_TIME
SENT_KEPT = 100  # realtime: send times kept for the latency of late commands
ACK_TIMEOUT_S = 5.0  # end of run: wait this long for readers to acknowledge the tail


class DriveNode(LifecycleNode, SrrcNode):
    """The drive as an rclpy lifecycle node (see module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('drive', **kwargs)
        self.init_run_state()
        declare(self, RIG_PARAMS + DRIVE_PARAMS + DIAGNOSTIC_PARAMS)
        self.rig = rig_from(current(self, RIG_PARAMS, 'rig.'))
        self.settings = current(self, DRIVE_PARAMS)
        name = self.settings['backend']
        self.backend_type = backend_class(name)
        self.option_table = [Param(f'{name}.{option}', default, description)
                             for option, (default, description)
                             in self.backend_type.OPTIONS.items()]
        declare(self, self.option_table)
        self.options = {option: self.get_parameter(f'{name}.{option}').value
                        for option in self.backend_type.OPTIONS}
        mode = self.settings['mode']
        if mode not in ('lockstep', 'realtime'):
            raise ConfigError(f"mode must be 'lockstep' or 'realtime', got {mode!r}")
        self.lockstep = mode == 'lockstep'
        self.backend = None
        self.loop_timers = []
        self.period_ns = self.rig.period_ns
        self.num_samples = int(round(self.settings['duration'] / self.rig.T_s)) + 1
        if self.settings['autostart']:
            self.backend = self.make_backend()  # configuration errors surface here, cleanly
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise ConfigError('drive failed to configure (see the log above)')
            self.trigger_activate()

    def make_backend(self):
        """Build the backend; ConfigError for a bad option or an unsupported mode."""
        backend = self.backend_type(self.rig, self.options,
                                    lambda: self.get_clock().now().nanoseconds)
        if self.lockstep and not getattr(backend, 'supports_lockstep', False):
            raise ConfigError(f"mode 'lockstep' needs a backend whose time only moves when "
                              f"stepped (sim); use mode 'realtime' with "
                              f"{self.settings['backend']!r}")
        return backend

    # lifecycle ------------------------------------------------------------------------------

    def on_configure(self, state):
        """Open the backend; create publishers and subscriptions."""
        try:
            if self.backend is None:
                self.backend = self.make_backend()
            self.backend.open()
        except (ConfigError, OSError) as error:
            self.get_logger().error(f'configure failed: {error}')
            return TransitionCallbackReturn.FAILURE
        self.diagnostics = LoopDiagnostics(self, self.rig.T_s)
        self.state_publisher = JointPublisher(self, 'joint_states', (MOTOR, LOAD), FIELDS)
        self.clock_publisher = self.create_publisher(ClockMessage, '/clock', PUBLISH_QOS)
        self.clock_message = ClockMessage()
        subscribe_joints(self, 'motor_torque_command', self.on_motor_command, [MOTOR],
                         ('effort',))
        subscribe_joints(self, 'load_torque_command', self.on_load_command, [LOAD],
                         ('effort',))
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state):
        """Enable the drives and start the loop."""
        try:
            self.backend.enable()
        except (ConfigError, OSError) as error:
            self.get_logger().error(f'activate failed: {error}')
            return TransitionCallbackReturn.FAILURE
        self.k = 0
        self.commands = {}
        self.held = (0.0, 0.0)
        self.sent_wall_ns = {}
        self.latched_fault = None
        self.watchdog_tripped = False
        self.started = False
        self.ready_since = None
        self.waiting_since = None
        self.last_progress_ns = time.monotonic_ns()
        self.loop_timers.append(self.create_timer(0.01, self.supervise, clock=Clock(
            clock_type=STEADY)))
        self.get_logger().info(f"active: {self.settings['mode']} at T_s = {self.rig.T_s} s, "
                               f"backend {self.settings['backend']}")
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state):
        """Stop the loop; zero torque and idle."""
        self.stop_loop()
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state):
        """Close the backend."""
        self.close()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state):
        """Stop and close."""
        self.close()
        return TransitionCallbackReturn.SUCCESS

    def stop_loop(self):
        """Cancel the loop timers and make the drives safe."""
        for timer in self.loop_timers:
            timer.cancel()
            self.destroy_timer(timer)
        self.loop_timers = []
        if self.backend is not None:
            self.backend.apply(0.0, 0.0)
            self.backend.disable()

    def close(self):
        """Zero torque, idle, release the backend (safe to call more than once)."""
        if self.backend is not None:
            self.stop_loop()
            self.backend.close()
            self.backend = None

    # commands -------------------------------------------------------------------------------

    def on_motor_command(self, msg):
        """File a motor torque command."""
        self.on_command(msg, MOTOR)

    def on_load_command(self, msg):
        """File a load torque command."""
        self.on_command(msg, LOAD)

    def on_command(self, msg, joint):
        """Validate a command; lockstep steps when the sample is answered."""
        if self.backend is None or not self.loop_timers:
            return
        try:
            value = single_value(msg, joint, 'effort')
        except ValueError as error:
            self.diagnostics.count(f'dropped {joint} command')
            self.get_logger().warning(f'{joint}_torque_command dropped: {error}',
                                      throttle_duration_sec=1.0)
            return
        stamp = msg.stamp_ns
        if self.lockstep:
            if stamp != self.k * self.period_ns or self.waiting_since is None:
                if stamp != (self.k - 1) * self.period_ns:  # a re-sent answer is harmless
                    self.diagnostics.count(f'dropped {joint} command: stale')
                return
            if joint == MOTOR:
                self.diagnostics.latency((time.monotonic_ns() - self.sent_wall_ns[stamp]) * 1e-9)
            self.commands[joint] = value
            self.try_step()
        else:
            newest = self.newest[joint]
            if newest is not None and stamp <= newest[0]:
                self.diagnostics.count(f'dropped {joint} command: stale')
                return
            self.newest[joint] = (stamp, value)
            sent = self.sent_wall_ns.get(stamp)
            if joint == MOTOR and sent is not None:
                self.diagnostics.latency((time.monotonic_ns() - sent) * 1e-9)

    # lockstep -------------------------------------------------------------------------------

    def supervise(self):
        """
        Start, watch and report the run (every 10 ms).

        Starts once the graph is matched; logs progress; in lockstep re-sends an unanswered
        sample and fails after ``lockstep_timeout``.
        """
        now = time.monotonic_ns()
        if not self.started:
            if self.ready_since is None and self.graph_ready():
                self.ready_since = now
            if self.ready_since is not None and (
                    now - self.ready_since >= self.settings['start_delay'] * NS_PER_S):
                self.start_run(now)
            return
        if now - self.last_progress_ns >= 2 * NS_PER_S:
            self.report_progress(now)
        if not self.lockstep or self.waiting_since is None:
            return
        waited = (now - self.waiting_since) * 1e-9
        if waited > self.settings['lockstep_timeout']:
            missing = [f'{j}_torque_command' for j in self.required_joints()
                       if j not in self.commands]
            self.get_logger().error(
                f'lockstep: no {" or ".join(missing)} for sample {self.k} '
                f'(t = {self.k * self.rig.T_s:.6f} s) within {waited:.1f} s; is the node that '
                f'publishes it running?')
            self.diagnostics.set_fault('lockstep', f'sample {self.k} unanswered: {missing}')
            self.diagnostics.publish()
            self.end_run(1)
        elif now - self.last_send_ns > self.settings['resend_interval'] * NS_PER_S:
            self.diagnostics.count('resent')
            self.send(*self.last_sample)

    def start_run(self, now):
        """Sample 0 (lockstep) or the first wall-clock tick (realtime)."""
        self.started = True
        self.start_wall_ns = now
        if self.lockstep:
            self.publish_sample()
            return
        self.last_sample_stamp = None
        self.newest = {MOTOR: None, LOAD: None}
        self.last_fresh_wall_ns = None  # the watchdog is armed by the first command
        self.loop_timers.append(self.create_timer(self.rig.T_s, self.realtime_tick,
                                                  clock=Clock(clock_type=STEADY)))

    def report_progress(self, now):
        """Log samples done and the rate (the launcher shows these lines)."""
        elapsed = (now - self.start_wall_ns) * 1e-9
        total = f' of {self.num_samples}' if self.settings['duration'] else ''
        self.get_logger().info(f'progress: sample {self.k}{total}, '
                               f'{self.k * self.rig.T_s:.2f} s of rig time, '
                               f'{self.k / max(elapsed, 1e-9):.0f} samples/s')
        self.last_progress_ns = now

    def graph_ready(self):
        """True when the command publishers and the expected subscribers are matched."""
        publishers = all(self.count_publishers(self.resolve(f'{j}_torque_command')) > 0
                         for j in self.required_joints())
        subscribers = (self.state_publisher.publisher.get_subscription_count()
                       >= self.settings['expected_subscribers'])
        return publishers and subscribers

    def resolve(self, topic):
        """Fully qualified name of a relative topic."""
        return self.resolve_topic_name(topic)

    def required_joints(self):
        """Joints whose commands a lockstep sample waits for."""
        return (MOTOR, LOAD) if self.settings['require_load_command'] else (MOTOR,)

    def publish_sample(self):
        """Publish sample k and /clock; wait for its commands."""
        feedback = self.backend.read()
        stamp = self.k * self.period_ns
        self.last_sample = (stamp, self.state_publisher.layout.encode(
            stamp, feedback.position, feedback.velocity, feedback.effort))
        self.commands = {}
        self.waiting_since = time.monotonic_ns()
        self.send(*self.last_sample)  # the loop's critical path first, then /clock
        clock = self.clock_message.clock
        clock.sec, clock.nanosec = divmod(stamp, NS_PER_S)
        self.clock_publisher.publish(self.clock_message)
        self.diagnostics.sample()

    def send(self, stamp, data):
        """Publish an encoded joint state and remember when."""
        self.last_send_ns = time.monotonic_ns()
        self.sent_wall_ns = {stamp: self.last_send_ns}
        self.state_publisher.publish_bytes(data)

    def try_step(self):
        """Integrate one period once every required command of sample k is in."""
        if any(j not in self.commands for j in self.required_joints()):
            return
        if self.check_backend():
            self.end_run(1)
            return
        command = (self.commands[MOTOR], self.commands.get(LOAD, 0.0))
        applied = self.held if self.settings['delay_samples'] else command
        self.held = command
        self.waiting_since = None
        self.backend.apply(*applied)
        self.backend.advance()
        self.k += 1
        if self.settings['duration'] and self.k >= self.num_samples:
            self.end_run(0)
        else:
            self.publish_sample()

    # realtime -------------------------------------------------------------------------------

    def realtime_tick(self):
        """One wall-clock period: sample, publish, apply the newest command."""
        now_wall = time.monotonic_ns()
        self.diagnostics.sample(now_wall)
        self.check_backend()
        command = self.fresh_command(now_wall)
        feedback = self.backend.read()
        stamp = self.get_clock().now().nanoseconds
        if feedback.fresh:
            sent = self.sent_wall_ns
            sent[stamp] = now_wall
            if len(sent) > SENT_KEPT:  # keep the last 100 ms at 1 kHz (oldest first)
                del sent[next(iter(sent))]
            self.state_publisher.publish(stamp, feedback.position, feedback.velocity,
                                         feedback.effort)
            self.last_sample_stamp = stamp
        else:
            self.diagnostics.count('stale feedback')
        if self.latched_fault is None and not self.watchdog_tripped:
            self.backend.apply(*command)
        self.backend.advance()
        self.k += 1
        if self.settings['duration'] and now_wall - self.start_wall_ns >= (
                self.settings['duration'] * NS_PER_S):
            self.end_run(0)

    def fresh_command(self, now_wall):
        """The command to hold over the next period; runs the deadline and watchdog checks."""
        motor = self.newest[MOTOR]
        if self.last_sample_stamp is not None:
            if motor is not None and motor[0] >= self.last_sample_stamp:
                self.last_fresh_wall_ns = now_wall
                if self.watchdog_tripped:
                    self.watchdog_tripped = False
                    self.diagnostics.set_fault('watchdog', None)
                    self.backend.enable()
                    self.get_logger().info('motor commands are back: watchdog released')
            elif self.last_fresh_wall_ns is not None:
                self.diagnostics.count('missed')  # hold the last command for one more period
        if self.last_fresh_wall_ns is None:
            return (0.0, 0.0)  # no command yet: zero torque
        silent = (now_wall - self.last_fresh_wall_ns) * 1e-9
        if not self.watchdog_tripped and silent > self.settings['command_timeout']:
            self.watchdog_tripped = True
            self.make_safe('watchdog', f'no fresh motor_torque_command for {silent * 1e3:.1f} '
                           f'ms (timeout {self.settings["command_timeout"] * 1e3:.1f} ms): '
                           f'zero torque, drives disabled')
        load = self.newest[LOAD]
        return (motor[1] if motor else 0.0, load[1] if load else 0.0)

    def check_backend(self):
        """Report the backend's status; a new fault makes the drives safe. True while faulted."""
        status = self.backend.status()
        self.diagnostics.backend_values = status.values  # read when the report goes out
        if status.faults and self.latched_fault is None:
            self.latched_fault = '; '.join(f'{f.axis}: {f.message} (code {f.code})'
                                           for f in status.faults)
            self.make_safe('fault', f'drive fault: {self.latched_fault}; zero torque, idle')
        return self.latched_fault is not None

    def make_safe(self, key, message):
        """Zero torque, disable the drives, report ERROR at once."""
        self.backend.apply(0.0, 0.0)
        self.backend.disable()
        self.diagnostics.set_fault(key, message)
        self.diagnostics.publish()
        self.get_logger().error(message)

    def end_run(self, code):
        """The run is over: make the drives safe and end the spin."""
        self.stop_loop()
        self.diagnostics.values['samples published'] = self.k
        self.diagnostics.publish()
        elapsed = (time.monotonic_ns() - self.start_wall_ns) * 1e-9 if self.started else 0.0
        self.get_logger().info(f'run finished after {self.k} samples '
                               f'({self.k * self.rig.T_s:.3f} s of rig time) in {elapsed:.2f} s')
        # Reliable readers that fall behind (a recorder, a test probe) get the tail of the run
        # from the publishers' history; it dies with this process, so wait for their acks.
        for publisher in (self.state_publisher.publisher, self.clock_publisher,
                          self.diagnostics.publisher):
            publisher.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S))
        self.finish(code)


def main(args=None):
    """Console script entry point."""
    return run(DriveNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
