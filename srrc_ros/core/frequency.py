"""
Frequency responses of the closed loop of Fig. 4, solved as linear equations per frequency.

This is an independent route to eq. 9, 10: instead of the paper's closed form, the loop is
written as its block equations (docs/architecture.md §3) and solved numerically at every
frequency, so it also covers what the closed form does not: a true plant that differs from
the nominal one, shaft damping and viscous friction, the PI speed loop closed on motor or load
speed, and a pure delay at the drive input (ZOH and computation delay). Continuous time; no
friction, backlash or limits (the linear part of the rig). Pure numpy.

Unknowns at each ``s = j omega``: ``omega_M``, ``omega_L`` [rad/s], shaft torque ``T_sh``,
motor torque command ``T_M``, estimate ``T_d_hat`` and torque reference ``T_M'`` [N m]::

    (J_M0 s + B_M) omega_M + T_sh - exp(-s delay) T_M = 0          true motor inertia
    (J_L s + B_L) omega_L - T_sh                      = -T_L       true load inertia
    T_sh - (K_s/s + C_s)(omega_M - omega_L)           = 0          true shaft
    T_d_hat - Q T_M + Q J_M0n s omega_M               = 0          observer, nominal J_M0n
    T_M - alpha T_M' - (1 - K) T_d_hat                = 0          resonance ratio feedback
    T_M' + (K_p + K_i/s) omega_fb                     = (b K_p + K_i/s) omega_ref   2-DOF PI

with ``Q = 1/(T_q s + 1)`` (``T_q = 0``: Q = 1, ``T_q = inf``: Q = 0). The observer sees the
command ``T_M`` undelayed, as the discrete observer does (it is fed the command it sent).
"""

import numpy as np

from srrc_ros.core.config import controller_for_design
from srrc_ros.core.controllers import Controller
from srrc_ros.core.design import dc_gain_factor, observer_filter
from srrc_ros.core.sampled import reduced_plant, zoh_plant

UNKNOWNS = ('omega_M', 'omega_L', 'T_sh', 'T_M', 'T_d_hat', 'T_M_ref')
_W_M, _W_L, _T_SH, _T_M, _T_D, _T_REF = range(len(UNKNOWNS))


def _loop_matrix(s, plant_rig, nominal_rig, design, feedback, delay, closed):
    """The (N, 6, 6) system matrix of the loop at frequencies ``s`` (see module docstring)."""
    n = s.size
    A = np.zeros((n, len(UNKNOWNS), len(UNKNOWNS)), dtype=complex)
    Q = observer_filter(s, design.T_q)
    J_M0n = nominal_rig.J_M0
    alpha = dc_gain_factor(J_M0n, nominal_rig.J_L, design.K)
    shaft = plant_rig.K_s / s + plant_rig.C_s
    A[:, 0, _W_M] = plant_rig.J_M0 * s + plant_rig.B_M
    A[:, 0, _T_SH] = 1.0
    A[:, 0, _T_M] = -np.exp(-s * delay)
    A[:, 1, _W_L] = plant_rig.J_L * s + plant_rig.B_L
    A[:, 1, _T_SH] = -1.0
    A[:, 2, _T_SH] = 1.0
    A[:, 2, _W_M] = -shaft
    A[:, 2, _W_L] = shaft
    A[:, 3, _T_D] = 1.0
    A[:, 3, _T_M] = -Q
    A[:, 3, _W_M] = Q * J_M0n * s
    A[:, 4, _T_M] = 1.0
    A[:, 4, _T_REF] = -alpha
    A[:, 4, _T_D] = -(1.0 - design.K)
    A[:, 5, _T_REF] = 1.0
    if closed:
        if feedback not in ('motor', 'load'):
            raise ValueError(f"feedback must be 'motor' or 'load', got {feedback!r}")
        A[:, 5, _W_M if feedback == 'motor' else _W_L] = design.K_p + design.K_i / s
    return A


def _responses(shape, x_closed, x_open, w_l, w_m, t_m):
    """
    The named transfer functions from the solved loop.

    ``x_closed[..., 0]`` answers omega_ref, ``x_closed[..., 1]`` T_L and ``x_open[..., 0]``
    T_M' (None: no open-loop keys); ``w_l``, ``w_m``, ``t_m`` index omega_L, omega_M and T_M
    among the closed loop's unknowns (omega_L, omega_M also among the open loop's).
    """
    def shaped(values):
        return values.reshape(shape)

    responses = {
        'omega_L/omega_ref': shaped(x_closed[:, w_l, 0]),
        'omega_M/omega_ref': shaped(x_closed[:, w_m, 0]),
        'T_M/omega_ref': shaped(x_closed[:, t_m, 0]),
        'omega_L/T_L': shaped(x_closed[:, w_l, 1]),
    }
    if x_open is not None:
        responses['omega_L/T_M_ref'] = shaped(x_open[:, w_l, 0])
        responses['omega_M/T_M_ref'] = shaped(x_open[:, w_m, 0])
    return responses


def loop_response(omega, plant_rig, nominal_rig, design, feedback='motor', delay=0.0) -> dict:
    """
    Closed-loop and open-loop frequency responses of Fig. 4 at ``omega`` [rad/s, > 0].

    ``plant_rig`` is the true plant (RigParams: J_M0, J_L, K_s, C_s, B_M, B_L are used),
    ``nominal_rig`` the controller's model (J_M0n, J_Ln), ``design`` a core.design.Design
    (K, T_q, K_p, K_i, b). ``feedback`` is the PI's speed signal ('motor' or 'load');
    ``delay`` [s] a pure delay between the command T_M and the torque on the plant (about
    T_s/2 for a zero-order hold, plus T_s with one sample of computation delay).

    Returns a dict of complex arrays shaped like ``omega``:

    * ``'omega_L/omega_ref'``: reference to load speed, PI closed [1]
    * ``'omega_L/T_L'``: load torque to load speed, PI closed [rad/s per N m]
    * ``'omega_L/T_M_ref'``, ``'omega_M/T_M_ref'``: T_M' to the speeds with the PI open
      (observer and resonance ratio feedback still closed), eq. 10 and eq. 9 when the plant is
      the nominal one, undamped, without delay [rad/s per N m]
    * ``'omega_M/omega_ref'``, ``'T_M/omega_ref'``: further closed-loop responses.
    """
    omega = np.asarray(omega, dtype=float)
    s = 1j * omega.reshape(-1)
    # Right-hand sides: columns omega_ref, T_L (closed) and T_M' (open).
    closed = _loop_matrix(s, plant_rig, nominal_rig, design, feedback, delay, closed=True)
    rhs = np.zeros((s.size, len(UNKNOWNS), 2), dtype=complex)
    rhs[:, 5, 0] = design.b * design.K_p + design.K_i / s
    rhs[:, 1, 1] = -1.0
    x_closed = np.linalg.solve(closed, rhs)
    open_loop = _loop_matrix(s, plant_rig, nominal_rig, design, feedback, delay, closed=False)
    rhs_open = np.zeros((s.size, len(UNKNOWNS), 1), dtype=complex)
    rhs_open[:, 5, 0] = 1.0
    x_open = np.linalg.solve(open_loop, rhs_open)

    return _responses(omega.shape, x_closed, x_open, _W_L, _W_M, _T_M)


def closed_loop_poles(plant_rig, controller, delay_samples=1, T_s=None) -> np.ndarray:
    """
    Poles (z-plane) of the sampled loop of ``plant_rig`` and a controller's LinearForm.

    The plant in :func:`reduced_plant` coordinates (the mean angle, a pole at 1 that no speed
    loop moves, is left out: the controller must read the angles as their difference),
    ``delay_samples`` whole samples of computation delay as a chain of held commands, then
    the controller's states. ``T_s`` defaults to the controller's nominal rig's. The loop is
    stable when every pole is inside the unit circle. Raises ValueError for a controller
    without a linear form or one reading an angle alone.
    """
    form = controller.linear_form()
    if form is None:
        raise ValueError(f'{type(controller).__name__} has no linear form')
    if not (np.allclose(form.B[:, 1], -form.B[:, 2]) and np.isclose(form.D[1], -form.D[2])):
        raise ValueError('closed_loop_poles needs a controller that reads theta_M - theta_L')
    Phi, Gamma = reduced_plant(plant_rig, controller.rig.T_s if T_s is None else T_s)
    B = form.B[:, [1, 3, 4]]  # columns of twist, omega_M, omega_L
    D = form.D[[1, 3, 4]]
    n, d = form.order, int(delay_samples)
    size = 3 + d + n
    A = np.zeros((size, size))
    A[:3, :3] = Phi
    c = 3 + d  # first controller state
    A[c:, :3] = B
    A[c:, c:] = form.A
    command = np.zeros(size)  # T_M as a row over the loop's state
    command[:3], command[c:] = D, form.C
    if d == 0:
        A[:3] += np.outer(Gamma[:, 0], command)
    else:
        A[3] = command
        for i in range(1, d):
            A[3 + i, 3 + i - 1] = 1.0
        A[:3, 3 + d - 1] = Gamma[:, 0]
    return np.linalg.eigvals(A)


def _sampled_loop(z, Phi, Gamma, form, held, columns):
    """
    Solve the sampled plant closed with a controller's LinearForm at ``z`` (N points).

    Unknowns: the plant state ``[theta_M, theta_L, omega_M, omega_L]``, the controller state
    (``form.order``) and T_M. ``columns`` are the right-hand sides: ``'r'`` (the form's input
    r) and/or ``'T_L'``. Returns the (N, unknowns, len(columns)) solution.
    """
    n, order = z.size, form.order
    size = 5 + order
    t_m = size - 1
    A = np.zeros((n, size, size), dtype=complex)
    A[:, :4, :4] = z[:, None, None] * np.eye(4) - Phi
    A[:, :4, t_m] = -Gamma[:, 0] * held[:, None]
    A[:, 4:t_m, 4:t_m] = z[:, None, None] * np.eye(order) - form.A
    A[:, 4:t_m, :4] = -form.B[:, 1:]
    A[:, t_m, t_m] = 1.0
    A[:, t_m, 4:t_m] = -form.C
    A[:, t_m, :4] = -form.D[1:]
    rhs = np.zeros((n, size, len(columns)), dtype=complex)
    for column, name in enumerate(columns):
        if name == 'r':
            rhs[:, 4:t_m, column] = form.B[:, 0]
            rhs[:, t_m, column] = form.D[0]
        else:
            rhs[:, :4, column] = Gamma[:, 1] * held[:, None]
    return np.linalg.solve(A, rhs)


def sampled_loop_response(omega, plant_rig, nominal_rig, design, feedback='motor',
                          delay_samples=0) -> dict:
    """
    Exact frequency responses of the sampled loop as core.simulation runs it (no limits).

    ``design`` is a core.controllers.Controller with a linear form, or a core.design.Design
    (then the 'rrc' controller for ``nominal_rig`` with ``feedback``). The plant is
    discretized with a zero-order hold at ``nominal_rig.T_s`` (:func:`zoh_plant`) and closed
    with the controller's discrete state space (Controller.linear_form; for 'rrc' the blocks
    of core.blocks: backward-Euler PI integral, observer ``T_d_hat = (1 - a)/(z - a)
    (T_M + g omega_M) - g omega_M``, ``a = exp(-T_s/T_q)``, ``g = J_M0n/T_q``);
    ``delay_samples`` (0 or 1) delays both applied torques by whole samples. Evaluated at
    ``z = exp(j omega T_s)``, ``omega`` in rad/s below the Nyquist frequency. Returns a dict
    with the keys of :func:`loop_response` (the T_M' keys only for a controller with an
    ``open_linear_form``): responses between the sampled signals (what a cross-spectrum of
    the samples measures).
    """
    if isinstance(design, Controller):
        controller = design
    else:
        if feedback not in ('motor', 'load'):
            raise ValueError(f"feedback must be 'motor' or 'load', got {feedback!r}")
        controller = controller_for_design(nominal_rig, design, feedback=feedback)
    form = controller.linear_form()
    if form is None:
        raise ValueError(f'{type(controller).__name__} has no linear form')
    omega = np.asarray(omega, dtype=float)
    T_s = nominal_rig.T_s
    z = np.exp(1j * omega.reshape(-1) * T_s)
    Phi, Gamma = zoh_plant(plant_rig, T_s)
    held = z ** (-float(delay_samples))
    x_closed = _sampled_loop(z, Phi, Gamma, form, held, ('r', 'T_L'))
    open_form = controller.open_linear_form()
    x_open = (None if open_form is None
              else _sampled_loop(z, Phi, Gamma, open_form, held, ('r',)))
    return _responses(omega.shape, x_closed, x_open, 3, 2, 4 + form.order)
