"""
disturbance_injector node: the load-side motor's disturbance torque profile.

On every ``joint_states`` sample publishes ``load_torque_command`` (name [load], effort
[T_L] in N m, stamped with the sample) from the ``disturbance.*`` profile: step, ramp, sine,
chirp, M-sequence or piecewise, with start time and amplitude.
"""

from rclpy.node import Node
from sensor_msgs.msg import JointState

from srrc_ros.nodes.common import (
    CONTROL_QOS,
    current,
    declare,
    DIAGNOSTIC_PARAMS,
    JointBuffer,
    LOAD,
    LoopDiagnostics,
    overlay,
    ParameterGate,
    profile_from,
    profile_params,
    ProfileCache,
    PUBLISH_QOS,
    rig_from,
    RIG_PARAMS,
    run,
    SrrcNode,
    stamp_ns,
)

DISTURBANCE_PARAMS = profile_params('disturbance')


class DisturbanceInjectorNode(Node, SrrcNode):
    """The disturbance injector as an rclpy node (see module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('disturbance_injector', **kwargs)
        self.init_run_state()
        declare(self, RIG_PARAMS + DISTURBANCE_PARAMS + DIAGNOSTIC_PARAMS)
        self.rig = rig_from(current(self, RIG_PARAMS, 'rig.'))
        self.profile = self.build({})
        self.profile_values = ProfileCache(self.profile, self.rig.period_ns)
        self.load_buffer = JointBuffer([LOAD], ('effort',))
        self.gate = ParameterGate(self, self.build)
        self.diagnostics = LoopDiagnostics(self, self.rig.T_s)
        self.first_stamp = None
        self.last_stamp = None
        self.last_torque = 0.0
        self.publisher = self.create_publisher(JointState, 'load_torque_command', PUBLISH_QOS)
        self.create_subscription(JointState, 'joint_states', self.on_joint_states, CONTROL_QOS)

    def build(self, overrides):
        """Validate the disturbance profile (current values with ``overrides``)."""
        return profile_from(overlay(self, DISTURBANCE_PARAMS, overrides, 'disturbance.'),
                            'disturbance')

    def on_joint_states(self, msg):
        """Answer one sample with the profile's torque at its time."""
        stamp = stamp_ns(msg)
        if self.last_stamp is not None and stamp < self.last_stamp:
            self.diagnostics.count('dropped: stale sample')
            return
        if stamp != self.last_stamp:
            profile = self.gate.take()
            if profile is not None:
                self.profile = profile
                self.profile_values = ProfileCache(profile, self.rig.period_ns)
            if self.first_stamp is None:
                self.first_stamp = stamp
            self.last_torque = self.profile_values.value(stamp - self.first_stamp)
            self.last_stamp = stamp
            self.diagnostics.sample()
        self.publisher.publish(self.load_buffer.fill(stamp, self.last_torque))


def main(args=None):
    """Console script entry point."""
    return run(DisturbanceInjectorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
