"""
Numerical tuning of the 'pid' controller over the nominal rig and its +-20 % corners (§3).

The stated cost (docs/architecture.md §3): for the plants P = the nominal rig and the 8
corners of (J_M0, J_L, K_s) x (1 +- 0.2), the experiment of the parameter file (Table I: a
10 rad/s step at t = 0, a 2 N m load step at 0.5 s, one sample of delay, the 3.84 N m limit)
simulated for each (core.simulation.simulate, one batch)::

    cost = mean_P [ ITAE_ref / (r omega_a^-2) + ITAE_load / (T_d/(J omega_a) omega_a^-2) ]
           + PEAK_WEIGHT max_P max_omega |omega_L/T_L| J omega_a

``ITAE_ref = integral t |omega_L - omega_ref| dt`` from the reference step to the load step,
``ITAE_load = integral (t - t_d)|omega_L - omega_ref| dt`` from the load step t_d to the end
(r the step, T_d the load, J = J_M0 + J_L, omega_a = sqrt(K_s/J_L)); the peak is the sampled
loop's (core.frequency.sampled_loop_response, the experiment's delay). Every term is
dimensionless: a rigid body under a PI of bandwidth omega_a scores about 1 in each. A gain
set that leaves any plant unstable (a closed-loop pole on or outside the unit circle,
core.frequency.closed_loop_poles) costs ``UNSTABLE_COST`` plus its largest pole radius.

:func:`tune_pid` minimises the cost over (K_p, K_i, K_d) by Nelder-Mead (scipy.optimize)
from the 'auto' gains; ``T_f`` and ``b`` stay as given. It runs offline (``srrc-design
--tune-pid``), never at node start.
"""

import dataclasses
import itertools
import math

import numpy as np

from srrc_ros.core.config import controller_for_design
from srrc_ros.core.controllers.pid import design_pid
from srrc_ros.core.design import anti_resonance
from srrc_ros.core.frequency import closed_loop_poles, sampled_loop_response
from srrc_ros.core.simulation import simulate

SPREAD = 0.2
CORNER_KEYS = ('J_M0', 'J_L', 'K_s')
PEAK_WEIGHT = 1.0
UNSTABLE_COST = 1e3
PEAK_FREQUENCIES = np.logspace(0.0, math.log10(0.9 * math.pi / 1e-3), 300)  # rad/s, T_s 1 ms


def corner_rigs(rig, spread=SPREAD) -> list:
    """The nominal ``rig`` and the 8 corners of its (J_M0, J_L, K_s) scaled by 1 +- spread."""
    corners = [rig.scaled(**dict(zip(CORNER_KEYS, factors)))
               for factors in itertools.product((1.0 - spread, 1.0 + spread), repeat=3)]
    return [rig] + corners


def _events(experiment):
    """``(reference step, its time, load step, its time)`` of the experiment's profiles."""
    reference, disturbance = experiment.reference, experiment.disturbance
    return reference.amplitude, reference.start, disturbance.amplitude, disturbance.start


def pid_cost(experiment, design, plants=None) -> float:
    """The cost of the module docstring for a PidDesign on ``experiment`` (lower is better)."""
    rig = experiment.rig
    plants = corner_rigs(rig) if plants is None else plants
    controller = controller_for_design(rig, design, 'pid')
    radius = max(float(np.max(np.abs(closed_loop_poles(p, controller,
                                                       experiment.delay_samples))))
                 for p in plants)
    if radius >= 1.0:
        return UNSTABLE_COST + radius
    r, t_r, T_d, t_d = _events(experiment)
    J = rig.J_M0 + rig.J_L
    omega_a = anti_resonance(rig.J_L, rig.K_s)
    run = simulate(experiment, plant_rigs=list(plants),
                   controller=controller_for_design(rig, design, 'pid'))
    t = run.t[:, None]
    error = np.abs(run.omega_L - run.omega_ref)
    before = (t >= t_r) & (t < t_d)
    after = t >= t_d
    T_s = rig.T_s
    itae_ref = np.sum(np.where(before, (t - t_r) * error, 0.0), axis=0) * T_s
    itae_load = np.sum(np.where(after, (t - t_d) * error, 0.0), axis=0) * T_s
    ref_scale = abs(r) / omega_a ** 2 if r else 1.0
    load_scale = abs(T_d) / (J * omega_a) / omega_a ** 2 if T_d else 1.0
    peak = max(float(np.max(np.abs(sampled_loop_response(
        PEAK_FREQUENCIES, p, rig, controller, delay_samples=experiment.delay_samples)
        ['omega_L/T_L']))) for p in plants)
    cost = (np.mean(itae_ref / ref_scale + itae_load / load_scale)
            + PEAK_WEIGHT * peak * J * omega_a)
    return float(cost) if np.isfinite(cost) else UNSTABLE_COST


def tune_pid(experiment, start=None, max_evaluations=400) -> tuple:
    """
    Minimise :func:`pid_cost` over (K_p, K_i, K_d); returns ``(PidDesign, cost)``.

    ``start``: the PidDesign to start from (default: ``experiment.control``'s resolved pid
    design). K_p and K_i move in log scale, K_d in units of J_M0.
    """
    from scipy.optimize import minimize

    rig = experiment.rig
    if start is None:
        start = (experiment.control.design(rig) if experiment.control.type == 'pid'
                 else design_pid(rig))
    plants = corner_rigs(rig)

    def candidate(x):
        return dataclasses.replace(start, K_p=math.exp(x[0]), K_i=math.exp(x[1]),
                                   K_d=float(x[2]) * rig.J_M0)

    def cost(x):
        if x[2] * rig.J_M0 + rig.J_M0 <= 0.0:
            return UNSTABLE_COST * 2.0
        return pid_cost(experiment, candidate(x), plants)

    x0 = np.array([math.log(start.K_p), math.log(start.K_i), start.K_d / rig.J_M0])
    result = minimize(cost, x0, method='Nelder-Mead',
                      options={'xatol': 1e-4, 'fatol': 1e-7, 'maxfev': max_evaluations,
                               'initial_simplex': x0 + np.vstack([np.zeros(3),
                                                                  0.2 * np.eye(3)])})
    return candidate(result.x), float(result.fun)
