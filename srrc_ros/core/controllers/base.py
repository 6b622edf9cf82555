"""
The controller seam: what every controller of the suite provides (docs/architecture.md §3, §9).

A controller is built from the nominal rig (core.rig.RigParams) and the ``control`` settings
(core.config.ControlSettings); ``resolve`` turns the settings into its resolved design (an
object with ``to_dict()``, SI units). Per sample, ``update`` maps the reference and the
measurements to the motor torque command; what it computed on the way (for recording) is in
``internals``. Like the blocks in core.blocks it has explicit state, reads no clock and works on
floats and, unchanged, on numpy arrays of plant variants.

Stages. A controller runs in the ROS graph as one or two stages (``STAGES``): the first is
hosted by the speed_controller node, a second by the disturbance_observer node, with the first
stage's output (``torque_reference``) between them. A one-stage controller publishes the motor
torque command from the speed_controller node and runs without the observer node.

Linear form. A controller that is linear between its limits gives ``linear_form()``: the
discrete state space of one sample, ``x[k+1] = A x[k] + B u[k]``, ``T_M[k] = C x[k] + D u[k]``
with ``u = [r, theta_M, theta_L, omega_M, omega_L]`` (``LINEAR_INPUTS``; r = omega_ref
[rad/s], angles in rad, speeds in rad/s, T_M in N m). ``open_linear_form()`` is the same with
the outer (speed) loop cut, r then being the torque reference T_M' [N m]; None if the
controller has no such point. core.frequency closes either with the sampled plant.
"""

from dataclasses import dataclass

import numpy as np

LINEAR_INPUTS = ('r', 'theta_M', 'theta_L', 'omega_M', 'omega_L')


@dataclass(frozen=True)
class LinearForm:
    """
    Discrete state space of a controller over one sample (see module docstring).

    ``A`` (n, n), ``B`` (n, 5), ``C`` (n,), ``D`` (5,) as float arrays; n may be 0.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray

    def __post_init__(self):
        n = np.shape(self.A)[0] if np.ndim(self.A) else 0
        shapes = {'A': (n, n), 'B': (n, len(LINEAR_INPUTS)), 'C': (n,),
                  'D': (len(LINEAR_INPUTS),)}
        for name, shape in shapes.items():
            value = np.asarray(getattr(self, name), dtype=float).reshape(shape)
            object.__setattr__(self, name, value)

    @property
    def order(self) -> int:
        """Number of controller states n."""
        return self.A.shape[0]


class Controller:
    """
    Base of every controller (see module docstring); subclasses register in CONTROLLERS.

    ``rig`` is the nominal rig, ``settings`` the ControlSettings; ``design`` a resolved
    design to use instead of ``resolve(rig, settings)``.
    """

    STAGES = ('speed',)  # 'speed' (speed_controller node) [, 'observer' (disturbance_observer)]
    RECORDED = ()  # keys of ``internals`` worth recording (core.simulation.SimResult fields)
    # Its parameter table (core.controllers.params.Spec), under ``control.<SECTION>``; None:
    # at the top of ``control`` (only 'rrc', for the files written before the seam).
    SECTION = None
    PARAMS = ()

    def __init__(self, rig, settings, design=None) -> None:
        self.rig = rig
        self.settings = settings
        self.design = self.resolve(rig, settings) if design is None else design
        self.internals = {}

    @classmethod
    def resolve(cls, rig, settings) -> object:
        """The resolved design for ``rig`` and ``settings``; raises ConfigError if invalid."""
        raise NotImplementedError

    def reset(self) -> None:
        """Return to the initial state (rig at rest, nothing integrated)."""
        raise NotImplementedError

    def retune(self, settings) -> None:
        """
        Take new settings (resolved again) bumplessly from the next ``update``.

        This default swaps settings and design; a controller whose state depends on the
        design overrides it.
        """
        self.settings = settings
        self.design = self.resolve(self.rig, settings)

    def update(self, omega_ref, omega_M, omega_L, theta_M, theta_L,
               T_M_applied=None) -> 'float | np.ndarray':
        """
        One sample -> motor torque command T_M [N m] (limited).

        Speeds in rad/s, angles in rad; ``T_M_applied`` [N m] is the motor torque applied over
        the period that just ended (None: unknown). A two-stage controller runs both stages.
        """
        upstream = self.first_stage(omega_ref, omega_M, omega_L, theta_M, theta_L, T_M_applied)
        if len(self.STAGES) == 1:
            return upstream
        return self.second_stage(upstream, omega_M)

    def measured(self) -> tuple:
        """The measurements ``first_stage`` reads (the others may be NaN when hosted)."""
        return ('omega_M', 'omega_L', 'theta_M', 'theta_L')

    def first_stage(self, omega_ref, omega_M, omega_L, theta_M, theta_L,
                    T_M_applied=None) -> 'float | np.ndarray':
        """The first stage (speed_controller node): T_M [N m], or the second stage's input."""
        raise NotImplementedError

    def second_stage(self, upstream, omega_M) -> 'float | np.ndarray':
        """
        The second stage (disturbance_observer node), if any: ``upstream`` -> T_M [N m].

        It sees the first stage's output and the motor speed omega_M [rad/s] of the sample.
        """
        raise NotImplementedError(f'{type(self).__name__} has one stage')

    def linear_form(self) -> 'LinearForm | None':
        """The LinearForm between the limits, or None for a nonlinear controller."""
        return None

    def open_linear_form(self) -> 'LinearForm | None':
        """The LinearForm with the speed loop cut (input T_M'), or None."""
        return None

    def design_record(self) -> dict:
        """The resolved design as a plain dict (SI units) for the ``design`` topic."""
        return dict(self.design.to_dict())

    def describe(self, record) -> str:
        """One log line for a ``design_record`` (None stands for a non-finite number)."""
        return 'design: ' + ' '.join(f'{key}={value}' for key, value in record.items())
