"""
Closed-loop simulation of the whole Fig. 4 loop, sample by sample.

Sample k (t_k = k T_s): the encoders are read; the speed controller computes T_M'[k] from
omega_ref(t_k); the observer and resonance ratio feedback compute the limited T_M[k]; the
load drive commands T_L(t_k); the plant integrates [t_k, t_k+1] with the applied torques,
which are the commands of sample k, or of sample k-1 with ``delay_samples = 1`` (the
computation delay of a digital drive). The ROS graph in lockstep runs exactly these steps
through the same core blocks, so both give the same numbers.
"""

from dataclasses import dataclass, fields

import numpy as np

from srrc_ros.core.blocks import ResonanceRatioControl, SpeedController
from srrc_ros.core.design import torque_reference_limit
from srrc_ros.core.plant import TwoInertiaPlant
from srrc_ros.core.rig import sample_time


@dataclass
class SimResult:
    """
    Time series of a run; arrays shaped ``(N,)`` or ``(N, variants)`` for a batch.

    ``t`` [s]; measured ``theta_M``, ``theta_L`` [rad] and ``omega_M``, ``omega_L`` [rad/s];
    commands ``T_M`` (after the limiter), ``T_L``, ``T_M_ref`` (T_M') and ``T_d_hat`` [N m];
    ``omega_ref`` [rad/s]; ``T_M_applied``, ``T_L_applied`` over [t_k, t_k+1] and the true
    ``shaft_torque`` at t_k [N m].
    """

    t: np.ndarray
    theta_M: np.ndarray
    theta_L: np.ndarray
    omega_M: np.ndarray
    omega_L: np.ndarray
    T_M: np.ndarray
    T_L: np.ndarray
    T_M_ref: np.ndarray
    T_d_hat: np.ndarray
    omega_ref: np.ndarray
    T_M_applied: np.ndarray
    T_L_applied: np.ndarray
    shaft_torque: np.ndarray

    def variant(self, index):
        """The run of one variant of a batch as a SimResult of 1-D arrays."""
        return SimResult(**{f.name: (getattr(self, f.name) if f.name == 't'
                                     else getattr(self, f.name)[:, index]) for f in fields(self)})


class ClosedLoop:
    """The controller of Fig. 4 for a nominal rig and a design, as the nodes run it."""

    def __init__(self, nominal, design, feedback='motor'):
        self.feedback = feedback
        self.speed = SpeedController(
            design.K_p, design.K_i, design.b, nominal.T_s,
            torque_reference_limit(nominal.T_M_max, design.K, design.alpha))
        self.rrc = ResonanceRatioControl(nominal.J_M0, nominal.J_L, design.K, design.T_q,
                                         nominal.T_s, nominal.T_M_max)

    def update(self, omega_ref, omega_M, omega_L):
        """One sample -> ``(T_M_ref, T_M, T_d_hat)`` [N m]."""
        T_M_ref = self.speed.update(omega_ref, omega_M if self.feedback == 'motor' else omega_L)
        T_M, T_d_hat = self.rrc.update(T_M_ref, omega_M)
        return T_M_ref, T_M, T_d_hat


def simulate(experiment, plant_rigs=None):
    """
    Simulate an Experiment; ``plant_rigs`` (a list of RigParams) makes it a batch.

    A single RigParams as ``plant_rigs`` is the plant of a one-rig run; without
    ``plant_rigs`` the plant is ``experiment.true_rig``. The controller always uses
    the nominal ``experiment.rig`` and its design.
    """
    rig = experiment.rig
    design = experiment.control.design(rig)
    plant = TwoInertiaPlant(plant_rigs if plant_rigs is not None else experiment.true_rig)
    loop = ClosedLoop(rig, design, experiment.control.feedback)
    n = experiment.num_samples
    t = sample_time(np.arange(n, dtype=np.int64) * rig.period_ns)
    omega_ref = experiment.reference(t)
    T_L = experiment.disturbance(t)
    series = {f.name: np.zeros((n,) + plant.shape) for f in fields(SimResult)
              if f.name not in ('t', 'omega_ref')}
    held = (0.0, 0.0)
    delay = experiment.delay_samples
    rows = [series[name] for name in ('theta_M', 'theta_L', 'omega_M', 'omega_L',
                                      'shaft_torque', 'T_M_ref', 'T_M', 'T_d_hat', 'T_L',
                                      'T_M_applied', 'T_L_applied')]
    update, measure, step = loop.update, plant.measure, plant.step
    shaft_torque = plant.shaft_torque
    for k in range(n):
        theta_M, theta_L, omega_M, omega_L = measure()
        shaft = shaft_torque()
        T_M_ref, T_M, T_d_hat = update(omega_ref[k], omega_M, omega_L)
        command = (T_M, T_L[k])
        applied = step(*(held if delay else command))
        held = command
        for row, value in zip(rows, (theta_M, theta_L, omega_M, omega_L, shaft, T_M_ref, T_M,
                                     T_d_hat, command[1], applied[0], applied[1])):
            row[k] = value
    if plant.shape:
        omega_ref = np.repeat(omega_ref[:, None], plant.shape[0], axis=1)
    return SimResult(t=t, omega_ref=omega_ref, **series)


def monte_carlo_rigs(rig, n, spread, seed=0, keys=('J_M0', 'J_L', 'K_s')):
    """
    ``n`` true-plant variants of ``rig`` with the ``keys`` scaled uniformly in 1 +/- spread.

    Returns ``(rigs, factors)`` with ``factors`` an ``(n, len(keys))`` array.
    """
    rng = np.random.default_rng(seed)
    factors = rng.uniform(1.0 - spread, 1.0 + spread, size=(n, len(keys)))
    rigs = [rig.scaled(**dict(zip(keys, row))) for row in factors]
    return rigs, factors
