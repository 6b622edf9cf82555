"""
The two-inertia torsional plant (Fig. 2, 3) with the nonlinearities of a real rig.

Equations (load-side quantities, SI units):

* ``J_M0 d omega_M/dt = T_M - T_s - B_M omega_M - F_M sgn(omega_M)``
* ``J_L  d omega_L/dt = T_s - T_L - B_L omega_L - F_L sgn(omega_L)``
* ``T_s = K_s dz(theta_M - theta_L) + C_s (omega_M - omega_L)`` while the backlash gap is
  closed, 0 inside it; ``dz(x) = sgn(x) max(|x| - backlash, 0)``.

Integration: each control period T_s is split into ``substeps`` equal steps under a
zero-order-hold input (the torques are constant over the period). Each step is semi-implicit
(symplectic) Euler: speeds first, then angles from the new speeds. Coulomb friction is
implicit: it removes up to ``F h / J`` of speed but never reverses it, so a shaft at rest
with less than the breakaway torque stays exactly at rest (no chatter at zero speed).

All coefficients may be arrays of variants (one plant per element) for batched simulation; a
batch without backlash and Coulomb friction steps with the exact map of one period of
sub-steps (one ``einsum`` per period instead of the sub-step loop).
"""

import math

import numpy as np

from srrc_ros.core.blocks import saturate


class TwoInertiaPlant:
    """
    The rig's true dynamics; ``rigs`` is one RigParams or a list of them (batched variants).

    Batched variants must share ``T_s``, ``substeps``, ``encoder_cpr``, ``speed_noise`` and
    ``noise_seed``. State arrays are 0-d for one rig and shaped ``(len(rigs),)`` for a list.
    """

    def __init__(self, rigs) -> None:
        batched = isinstance(rigs, (list, tuple))
        rig_list = list(rigs) if batched else [rigs]
        first = rig_list[0]
        for key in ('T_s', 'substeps', 'encoder_cpr', 'speed_noise', 'noise_seed'):
            if any(getattr(r, key) != getattr(first, key) for r in rig_list):
                raise ValueError(f'batched plant variants must share {key}')
        self.T_s = first.T_s
        self.substeps = first.substeps
        self.h = first.T_s / first.substeps
        self.quantum = 2.0 * math.pi / first.encoder_cpr if first.encoder_cpr else 0.0
        self.speed_noise, self.noise_seed = first.speed_noise, first.noise_seed

        def column(key):
            values = np.array([getattr(r, key) for r in rig_list], dtype=float)
            return values if batched else values[0]

        self.shape = (len(rig_list),) if batched else ()
        self.K_s = column('K_s')
        self.C_s = column('C_s')
        self.B_M, self.B_L = column('B_M'), column('B_L')
        self.backlash = column('backlash')
        self.T_M_max, self.T_L_max = column('T_M_max'), column('T_L_max')
        self.h_over_J_M = self.h / column('J_M0')
        self.h_over_J_L = self.h / column('J_L')
        self.friction_M = column('F_M') * self.h_over_J_M
        self.friction_L = column('F_L') * self.h_over_J_L
        # Without backlash and Coulomb friction a period of sub-steps is a linear map of
        # (state, held torques): a batch then steps with that map (see _step_batch).
        self.linear = not (np.any(self.backlash) or np.any(self.friction_M)
                           or np.any(self.friction_L))
        self.period_map = self._period_map() if self.shape and self.linear else None
        self.reset()

    def _period_map(self):
        """
        The ``(4, 6, n)`` map of one period for every variant.

        It takes ``(theta_M, theta_L, omega_M, omega_L, T_M, T_L)`` to the new state; column j
        is the sub-step loop applied to the j-th unit vector.
        """
        columns = []
        for unit in np.eye(6):
            self.theta_M, self.theta_L, self.omega_M, self.omega_L = (
                np.full(self.shape, value) for value in unit[:4])
            self._substeps(unit[4], unit[5])
            columns.append(np.stack([self.theta_M, self.theta_L, self.omega_M, self.omega_L]))
        return np.stack(columns, axis=1)

    def reset(self, theta_M=0.0, theta_L=0.0, omega_M=0.0, omega_L=0.0) -> None:
        """Set the state: angles [rad] and speeds [rad/s]."""
        zeros = np.zeros(self.shape)
        self.theta_M = zeros + theta_M
        self.theta_L = zeros + theta_L
        self.omega_M = zeros + omega_M
        self.omega_L = zeros + omega_L
        self.previous_angles = self.quantize(self.theta_M), self.quantize(self.theta_L)
        self.noise = np.random.default_rng(self.noise_seed) if self.speed_noise else None

    def quantize(self, theta) -> 'float | np.ndarray':
        """Encoder reading of an angle [rad] (identity for an ideal encoder)."""
        if not self.quantum:
            return theta
        return np.round(theta / self.quantum) * self.quantum

    def measure(self) -> tuple:
        """
        Sample the encoders once: ``(theta_M, theta_L, omega_M, omega_L)``.

        With a finite ``encoder_cpr`` angles are quantized and speeds are the backward
        difference of quantized angles over T_s, as a drive without a tachometer measures
        them; with an ideal encoder the true state is returned. With ``speed_noise`` > 0 both
        speeds get white Gaussian noise of that standard deviation [rad/s] from the
        generator seeded by ``noise_seed`` at reset (motor then load, one draw per sample:
        the same sequence in every run of the same rig). Call once per sample.
        """
        if not self.quantum:
            angles = self.theta_M, self.theta_L
            speeds = self.omega_M, self.omega_L
        else:
            angles = self.quantize(self.theta_M), self.quantize(self.theta_L)
            speeds = [(a - b) / self.T_s for a, b in zip(angles, self.previous_angles)]
            self.previous_angles = angles
        if self.noise is not None:
            draws = self.noise.normal(0.0, self.speed_noise, (2,) + self.shape)
            speeds = [v + (float(d) if not self.shape else d) for v, d in zip(speeds, draws)]
        return angles[0], angles[1], speeds[0], speeds[1]

    def shaft_torque(self) -> 'float | np.ndarray':
        """Torque transmitted by the shaft to the load [N m] at the current state."""
        if not self.shape:
            return _shaft_scalar(float(self.theta_M) - float(self.theta_L), float(self.omega_M),
                                 float(self.omega_L), float(self.K_s), float(self.C_s),
                                 float(self.backlash))
        twist = self.theta_M - self.theta_L
        if self.linear:  # no backlash: the dead zone is the identity
            return self.K_s * twist + self.C_s * (self.omega_M - self.omega_L)
        elastic = np.sign(twist) * np.maximum(np.abs(twist) - self.backlash, 0.0)
        in_contact = np.abs(twist) >= self.backlash
        return self.K_s * elastic + np.where(in_contact, self.C_s * (self.omega_M - self.omega_L),
                                             0.0)

    def step(self, T_M, T_L) -> tuple:
        """
        Integrate one control period with motor torque T_M and load torque T_L [N m] held.

        The drives' limiters clip the commands first; returns the applied ``(T_M, T_L)``.
        """
        T_M = saturate(T_M, self.T_M_max)
        T_L = saturate(T_L, self.T_L_max)
        if not self.shape:
            self._step_scalar(float(T_M), float(T_L))
        elif self.period_map is not None and np.ndim(T_M) <= 1 and np.ndim(T_L) <= 1:
            self._step_batch(T_M, T_L)
        else:
            self._substeps(T_M, T_L)
        return T_M, T_L

    def _substeps(self, T_M, T_L):
        """The sub-step loop of one period (any shapes; the general formulas)."""
        for _ in range(self.substeps):
            T_s = self.shaft_torque()
            omega_M = self.omega_M + self.h_over_J_M * (T_M - T_s - self.B_M * self.omega_M)
            omega_L = self.omega_L + self.h_over_J_L * (T_s - T_L - self.B_L * self.omega_L)
            self.omega_M = coulomb(omega_M, self.friction_M)
            self.omega_L = coulomb(omega_L, self.friction_L)
            self.theta_M = self.theta_M + self.h * self.omega_M
            self.theta_L = self.theta_L + self.h * self.omega_L

    def _step_scalar(self, T_M, T_L):
        """The substep loop of one rig on Python floats (same IEEE operations, in order)."""
        h, h_J_M, h_J_L = float(self.h), float(self.h_over_J_M), float(self.h_over_J_L)
        K_s, C_s, backlash = float(self.K_s), float(self.C_s), float(self.backlash)
        B_M, B_L = float(self.B_M), float(self.B_L)
        loss_M, loss_L = float(self.friction_M), float(self.friction_L)
        theta_M, theta_L = float(self.theta_M), float(self.theta_L)
        omega_M, omega_L = float(self.omega_M), float(self.omega_L)
        for _ in range(self.substeps):
            T_s = _shaft_scalar(theta_M - theta_L, omega_M, omega_L, K_s, C_s, backlash)
            new_M = omega_M + h_J_M * (T_M - T_s - B_M * omega_M)
            new_L = omega_L + h_J_L * (T_s - T_L - B_L * omega_L)
            omega_M = _sign(new_M) * _max0(abs(new_M) - loss_M)
            omega_L = _sign(new_L) * _max0(abs(new_L) - loss_L)
            theta_M = theta_M + h * omega_M
            theta_L = theta_L + h * omega_L
        self.theta_M, self.theta_L = theta_M, theta_L
        self.omega_M, self.omega_L = omega_M, omega_L

    def _step_batch(self, T_M, T_L):
        """
        One period of a linear batch: ``x_next = P [x; T_M; T_L]`` with the period map P.

        P is the sub-step loop itself applied to unit vectors, so this is the same discrete
        system as ``_substeps``, evaluated in a different order: results agree to rounding
        (about 1e-13 relative, ``test/test_core_plant.py``) at a tenth of the numpy work.
        """
        augmented = np.empty((6,) + self.shape)
        augmented[0], augmented[1], augmented[2], augmented[3] = (
            self.theta_M, self.theta_L, self.omega_M, self.omega_L)
        augmented[4], augmented[5] = T_M, T_L
        # A new state array each period: arrays handed out by measure() keep their sample.
        state = np.einsum('ijn,jn->in', self.period_map, augmented)
        self.theta_M, self.theta_L, self.omega_M, self.omega_L = state


def coulomb(speed, loss) -> 'float | np.ndarray':
    """Speed after implicit Coulomb friction removing at most ``loss`` rad/s, never reversing."""
    return np.sign(speed) * np.maximum(np.abs(speed) - loss, 0.0)


def _sign(x):
    """``np.sign`` of a Python float (NaN stays NaN, both zeros give +0.0)."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0 if x == 0.0 else x


def _max0(x):
    """``np.maximum(x, 0.0)`` of a Python float (NaN propagates; ties give the +0.0)."""
    return x if (x > 0.0 or x != x) else 0.0


def _shaft_scalar(twist, omega_M, omega_L, K_s, C_s, backlash):
    """``TwoInertiaPlant.shaft_torque`` of one rig on Python floats, operation for operation."""
    magnitude = abs(twist)
    elastic = _sign(twist) * _max0(magnitude - backlash)
    return K_s * elastic + (C_s * (omega_M - omega_L) if magnitude >= backlash else 0.0)
