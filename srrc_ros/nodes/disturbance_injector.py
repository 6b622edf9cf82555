"""
disturbance_injector node: the load-side motor's disturbance torque profile.

On every ``joint_states`` sample publishes ``load_torque_command`` (name [load], effort
[T_L] in N m, stamped with the sample) from the ``disturbance.*`` profile: step, ramp, sine,
chirp, M-sequence or piecewise, with start time and amplitude.
"""

from rclpy.node import Node

from srrc_ros import graph
from srrc_ros.core.profiles import Profile, ProfileCache
from srrc_ros.graph import LOAD, MOTOR
from srrc_ros.nodes.diagnostics import LoopDiagnostics
from srrc_ros.nodes.parameters import (
    current,
    declare,
    DIAGNOSTIC_PARAMS,
    overlay,
    ParameterGate,
    profile_from,
    profile_params,
    rig_from,
    RIG_PARAMS,
)
from srrc_ros.nodes.runtime import run, SrrcNode
from srrc_ros.nodes.transport import JointPublisher, subscribe_joints
from srrc_ros.wire import FIELDS

DISTURBANCE_PARAMS = profile_params('disturbance')


class DisturbanceInjectorNode(Node, SrrcNode):
    """The disturbance injector as an rclpy node (see module docstring)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(graph.DISTURBANCE_INJECTOR, **kwargs)
        self.init_run_state()
        declare(self, RIG_PARAMS + DISTURBANCE_PARAMS + DIAGNOSTIC_PARAMS)
        self.rig = rig_from(current(self, RIG_PARAMS, 'rig.'))
        self.profile = self.build({})
        self.profile_values = ProfileCache(self.profile, self.rig.period_ns)
        self.gate = ParameterGate(self, self.build)
        self.diagnostics = LoopDiagnostics(self, self.rig.T_s)
        self.first_stamp = None
        self.last_stamp = None
        self.last_torque = 0.0
        self.publisher = JointPublisher(self, graph.LOAD_TORQUE_COMMAND, [LOAD], ('effort',))
        subscribe_joints(self, graph.JOINT_STATES, self.on_joint_states, [MOTOR, LOAD], FIELDS,
                         count=self.diagnostics.count)

    def build(self, overrides) -> Profile:
        """Validate the disturbance profile (current values with ``overrides``)."""
        return profile_from(overlay(self, DISTURBANCE_PARAMS, overrides, 'disturbance.'),
                            'disturbance')

    def on_joint_states(self, msg) -> None:
        """Answer one sample with the profile's torque at its time."""
        stamp = msg.stamp_ns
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
        self.publisher.publish(stamp, self.last_torque)


def main(args=None) -> int:
    """Console script entry point."""
    return run(DisturbanceInjectorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
