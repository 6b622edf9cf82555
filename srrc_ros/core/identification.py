"""
Identification of the two-inertia rig from a periodic excitation run (docs/architecture.md §10).

The run: a low-gain speed loop holds the rig near a working speed while the speed controller
adds a periodic M-sequence torque to its output. After the first period (the transient) the
loop is in periodic steady state, so at every harmonic ``f_k = k / P`` of the period P the
averaged spectra of the motor torque command ``U_k`` and of a measured speed ``Y_k`` obey
``Y_k = G(z_k) U_k`` exactly for the linear part of the plant, closed loop or not (Coulomb
friction of one sign and the working speed only touch DC, which is left out). The spread of
the per-period spectra gives the noise of each harmonic.

The model ``G`` is the sampled two-inertia plant of core.sampled.zoh_plant (parameters
J_M0, J_L, K_s, shaft damping C_s, viscous B_M, B_L), driven by the command ``d`` samples
late (the loop's sample delay), and seen either as the speed at the sample
('instantaneous') or as the backward difference of the angle over the last period
('difference', how a drive measures speed from encoder counts). Fit: a coarse grid over
(omega_a, omega_r) with J_M0 + J_L solved linearly, then a weighted nonlinear least-squares
refinement (scipy.optimize.least_squares) for every delay 0..3 and both speed models, the
best kept. Confidence intervals (95 %) from the Jacobian at the optimum with the residual
variance (the parameters are fitted in logarithms, so the intervals are asymmetric).

Nothing here prints or guesses: a run that cannot give a good fit raises
IdentificationError with one line saying why (too little excitation, too short, saturated,
a poor fit or too wide an interval).
"""

from dataclasses import dataclass, field, replace
import math

import numpy as np

from srrc_ros.core.design import anti_resonance
from srrc_ros.core.rig import ConfigError, RigParams
from srrc_ros.core.sampled import plant_matrices

CHANNELS = ('omega_M', 'omega_L')
SPEED_MODELS = ('instantaneous', 'difference')
MAX_DELAY = 3  # delays searched: 0 .. MAX_DELAY samples
Z95 = 1.959964  # two-sided 95 % quantile of the normal distribution
SATURATION_LEVEL = 0.99  # |T_M| at this fraction of T_M_max counts as saturated
MAX_SATURATED = 0.002  # allowed fraction of saturated samples in the analysed periods
MIN_SNR = 30.0  # response power / noise power over the fitted harmonics (about 15 dB)
MAX_RESIDUAL = 0.05  # residual power / response power of an acceptable fit
MAX_INTERVAL = 0.10  # largest acceptable relative 95 % half-interval of J_M0, J_L, K_s
MIN_INPUT = 0.05  # harmonics with |U_k| below this fraction of the median are not fitted


class IdentificationError(ValueError):
    """A run the rig cannot be identified from; the message says why in one line."""


@dataclass(frozen=True)
class Estimate:
    """An estimate with its 95 % confidence interval ``[low, high]`` (SI units)."""

    value: float
    low: float
    high: float

    @property
    def relative_halfwidth(self) -> float:
        """Half the interval width over the value (inf for a zero value)."""
        return (self.high - self.low) / 2.0 / abs(self.value) if self.value else math.inf

    def to_dict(self) -> dict:
        """``{'value', 'low', 'high'}`` as floats."""
        return {'value': float(self.value), 'low': float(self.low), 'high': float(self.high)}


@dataclass(frozen=True)
class Spectra:
    """
    Period-averaged spectra of a periodic run at the fitted harmonics.

    ``f`` [Hz]; ``U`` the torque command [N m]; ``Y[channel]`` the speeds [rad/s];
    ``noise[channel]`` the variance of ``Y`` (of the average) per harmonic; ``periods`` the
    number of periods averaged; ``input_noise`` the variance of ``U`` per harmonic.
    """

    f: np.ndarray
    U: np.ndarray
    Y: dict
    noise: dict
    input_noise: np.ndarray
    periods: int


@dataclass(frozen=True)
class Identification:
    """
    The identified rig: estimates, the model choice and the fit's evidence.

    ``J_M0``, ``J_L`` [kg m^2], ``K_s`` [N m/rad], ``C_s``, ``B_M``, ``B_L`` [N m s/rad],
    ``J_total`` = J_M0 + J_L, ``omega_a`` (eq. 5) and ``omega_r`` (eq. 4, the bare plant's
    resonance) [rad/s]: Estimates. ``delay_samples``: command-to-torque delay [samples];
    ``speed_model``: 'instantaneous' or 'difference'. ``spectra``: the measured harmonics;
    ``model``: the fitted FRF per channel at ``spectra.f``; ``residual``: residual power
    over response power; ``snr``: response power over noise power; ``identifiable``: per
    damping parameter, whether its interval excludes zero.
    """

    J_M0: Estimate
    J_L: Estimate
    K_s: Estimate
    C_s: Estimate
    B_M: Estimate
    B_L: Estimate
    J_total: Estimate
    omega_a: Estimate
    omega_r: Estimate
    delay_samples: int
    speed_model: str
    residual: float
    snr: float
    spectra: Spectra = field(repr=False)
    model: dict = field(repr=False)
    identifiable: dict = field(default_factory=dict)

    def rig(self, nominal) -> RigParams:
        """``nominal`` with the fields of :meth:`rig_section` replaced by the estimates."""
        return replace(nominal, **self.rig_section())

    def rig_section(self) -> dict:
        """The identified ``rig`` fields: J_M0, J_L, K_s and the identifiable dampings."""
        section = {name: float(getattr(self, name).value) for name in ('J_M0', 'J_L', 'K_s')}
        section.update({name: float(getattr(self, name).value)
                        for name in ('C_s', 'B_M', 'B_L') if self.identifiable[name]})
        return section

    def to_dict(self) -> dict:
        """Every number of the result (estimates as ``{value, low, high}``), JSON-ready."""
        estimates = {name: getattr(self, name).to_dict() for name in (
            'J_M0', 'J_L', 'K_s', 'C_s', 'B_M', 'B_L', 'J_total', 'omega_a', 'omega_r')}
        return {**estimates, 'delay_samples': int(self.delay_samples),
                'speed_model': self.speed_model, 'residual': float(self.residual),
                'snr': float(self.snr), 'periods': int(self.spectra.periods),
                'harmonics': int(self.spectra.f.size),
                'band_hz': [float(self.spectra.f[0]), float(self.spectra.f[-1])],
                'identifiable': dict(self.identifiable)}


def periodic_spectra(u, outputs, T_s, period, first, f_max=None) -> Spectra:
    """
    Average the spectra of ``u`` and ``outputs`` over whole periods from sample ``first``.

    ``u`` (N,) torque command [N m]; ``outputs`` ``{channel: (N,) speeds}``; ``period``
    samples per period; ``first`` the first sample of the first averaged period. Harmonics
    from the first one up to ``f_max`` [Hz] (default 0.4 / T_s) where the input is excited.
    Raises IdentificationError for fewer than two whole periods or an unexcited input.
    """
    u = np.asarray(u, dtype=float)
    periods = (u.size - first) // period
    if periods < 2:
        raise IdentificationError(
            f'the run holds {max(periods, 0)} whole excitation period(s) of '
            f'{period * T_s:g} s after the first one; at least 2 are needed (make '
            f'drive.duration longer)')
    stop = first + periods * period

    def per_period(x):
        blocks = np.asarray(x, dtype=float)[first:stop].reshape(periods, period)
        if not np.all(np.isfinite(blocks)):
            raise IdentificationError('non-finite samples inside the excitation periods')
        # A drift of the loop (its slow settling) is no part of the periodic response: its
        # slope is the mean change from one period to the next, which the periodic part does
        # not have; removed, it leaks no 1/f spectrum into the harmonics.
        slope = float(np.mean(blocks[1:] - blocks[:-1])) / period
        blocks = blocks - slope * np.arange(periods * period).reshape(periods, period)
        return np.fft.rfft(blocks, axis=1) / period

    U_all = per_period(u)
    f = np.fft.rfftfreq(period, T_s)
    f_max = 0.4 / T_s if f_max is None else f_max
    U = U_all.mean(axis=0)
    band = (f > 0.0) & (f <= f_max)
    magnitude = np.abs(U)
    if not np.any(band) or not np.any(magnitude[band] > 0.0):
        raise IdentificationError('the torque command has no periodic excitation: is '
                                  'excitation.amplitude 0?')
    band &= magnitude >= MIN_INPUT * np.median(magnitude[band])
    Y, noise = {}, {}
    for name, y in outputs.items():
        Y_all = per_period(y)
        Y[name] = Y_all.mean(axis=0)[band]
        noise[name] = Y_all.var(axis=0, ddof=1)[band] / periods
    input_noise = U_all.var(axis=0, ddof=1)[band] / periods
    return Spectra(f=f[band], U=U[band], Y=Y, noise=noise, input_noise=input_noise,
                   periods=periods)


def sampled_motor_plant(rig, T_s) -> tuple:
    """
    ``(Phi, Gamma_M)``: the zero-order-hold plant over ``T_s`` for the motor torque input.

    The plant of core.sampled.plant_matrices, as core.sampled.zoh_plant discretizes it.

    Computed by scaling and squaring of a 12-term Taylor series (agrees with
    scipy.linalg.expm to 1e-9 relative, test/test_identification.py) at a fraction of its
    cost: the fit evaluates it a thousand times.
    """
    A, B = plant_matrices(rig)
    augmented = np.zeros((5, 5))
    augmented[:4, :4] = A * T_s
    augmented[:4, 4] = B[:, 0] * T_s
    norm = float(np.max(np.sum(np.abs(augmented), axis=1)))
    squarings = max(0, int(math.ceil(math.log2(norm / 0.25)))) if norm > 0.25 else 0
    scaled = augmented / 2.0 ** squarings
    term = np.eye(5)
    transition = np.eye(5)
    for order in range(1, 13):
        term = term @ scaled / order
        transition = transition + term
    for _ in range(squarings):
        transition = transition @ transition
    return transition[:4, :4], transition[:4, 4]


def model_response(f, T_s, J_M0, J_L, K_s, C_s=0.0, B_M=0.0, B_L=0.0, delay=0,
                   speed_model='instantaneous', channels=CHANNELS) -> dict:
    """
    The sampled plant's response from the motor torque command to the measured speeds.

    At ``z = exp(j 2 pi f T_s)``: ``C (z I - Phi)^-1 Gamma_M z^-delay`` with ``C`` the speed
    rows ('instantaneous') or the angle rows times ``(1 - 1/z) / T_s`` ('difference').
    Returns ``{channel: complex array}`` [rad/s per N m].
    """
    rig = _Plant(J_M0, J_L, K_s, C_s, B_M, B_L)
    Phi, Gamma = sampled_motor_plant(rig, T_s)
    z = np.exp(2j * math.pi * np.asarray(f, dtype=float) * T_s)
    matrices = z[:, None, None] * np.eye(4) - Phi
    states = np.linalg.solve(matrices, np.broadcast_to(Gamma, (z.size, 4))[..., None])
    states = states[..., 0] * (z ** -float(delay))[:, None]
    rows = {'omega_M': 0, 'omega_L': 1}
    if speed_model == 'difference':
        states = states * ((1.0 - 1.0 / z) / T_s)[:, None]
    else:
        rows = {name: row + 2 for name, row in rows.items()}
    return {name: states[:, rows[name]] for name in channels}


@dataclass(frozen=True)
class _Plant:
    """The fields of RigParams that core.sampled.plant_matrices reads (no validation)."""

    J_M0: float
    J_L: float
    K_s: float
    C_s: float
    B_M: float
    B_L: float


def _physical(x):
    """Fit vector -> (J_M0, J_L, K_s, C_s, B_M, B_L); x = logs of J_tot, omega_a, omega_r."""
    J_total, omega_a, omega_r = np.exp(x[:3])
    R0 = (omega_r / omega_a) ** 2 - 1.0
    J_M0 = J_total / (1.0 + R0)
    J_L = J_total - J_M0
    K_s = omega_a ** 2 * J_L
    C_s = x[3] * J_L * omega_a
    B_M = x[4] * J_total * omega_a
    B_L = x[5] * J_total * omega_a
    return J_M0, J_L, K_s, C_s, B_M, B_L


def _weights(spectra):
    """One noise scale per channel [rad/s]: the rms noise of a harmonic, floored."""
    scales = {}
    for name, Y in spectra.Y.items():
        power = float(np.mean(np.abs(Y) ** 2))
        scales[name] = math.sqrt(max(float(np.mean(spectra.noise[name])), 1e-12 * power))
    return scales


def _residuals(x, spectra, T_s, delay, speed_model, scales, fit_load_friction):
    params = _physical(x if fit_load_friction else np.append(x, 0.0))
    model = model_response(spectra.f, T_s, *params, delay=delay, speed_model=speed_model,
                           channels=tuple(spectra.Y))
    parts = []
    for name, Y in spectra.Y.items():
        error = (Y - model[name] * spectra.U) / scales[name]
        parts += [error.real, error.imag]
    return np.concatenate(parts)


def _grid_start(spectra, T_s, nominal, scales):
    """The best (log J_tot, log omega_a, log omega_r) on a coarse grid around ``nominal``."""
    omega_a0 = anti_resonance(nominal.J_L, nominal.K_s)
    best = (math.inf, None)
    for omega_a in omega_a0 * np.geomspace(0.5, 2.0, 19):
        for ratio in np.geomspace(1.02, 3.0, 19):
            omega_r = omega_a * ratio
            x = np.array([0.0, math.log(omega_a), math.log(omega_r), 0.02, 0.0, 0.0])
            unit = model_response(spectra.f, T_s, *_physical(x), delay=1,
                                  channels=tuple(spectra.Y))
            # Y = (1 / J_total) * unit U: the best 1 / J_total in closed form.
            a = np.concatenate([unit[n] * spectra.U / scales[n] for n in spectra.Y])
            y = np.concatenate([spectra.Y[n] / scales[n] for n in spectra.Y])
            gain = float(np.real(np.vdot(a, y)) / np.real(np.vdot(a, a)))
            if gain <= 0.0:
                continue
            cost = float(np.sum(np.abs(y - gain * a) ** 2))
            if cost < best[0]:
                best = (cost, np.array([-math.log(gain), math.log(omega_a), math.log(omega_r)]))
    if best[1] is None:
        raise IdentificationError('no two-inertia model matches the measured response')
    return best[1]


def identify(T_M, outputs, T_s, period, first, nominal, T_M_applied=None, f_max=None,
             max_delay=MAX_DELAY) -> Identification:
    """
    Identify the rig from a periodic excitation run (see module docstring).

    ``T_M``: (N,) motor torque commands [N m] (sample k's command); ``outputs``:
    ``{'omega_M': (N,), 'omega_L': (N,) or absent}`` measured speeds [rad/s]; ``period``
    samples per excitation period; ``first``: first sample of the first analysed period (one
    period after the excitation began); ``nominal``: the nominal RigParams (the grid's
    centre, the torque limit). ``T_M_applied`` (N,): the applied torque, checked against
    ``nominal.T_M_max`` for saturation. Raises IdentificationError with the reason.
    """
    if 'omega_M' not in outputs:
        raise IdentificationError('the motor speed omega_M is needed')
    outputs = {name: y for name, y in outputs.items()
               if y is not None and np.all(np.isfinite(np.asarray(y)[first:]))}
    check_saturation(T_M if T_M_applied is None else T_M_applied, nominal.T_M_max, first,
                     period)
    spectra = periodic_spectra(T_M, outputs, T_s, period, first, f_max)
    scales = _weights(spectra)
    signal_power = sum(float(np.sum(np.abs(Y) ** 2)) / scales[n] ** 2
                       for n, Y in spectra.Y.items())
    noise_power = sum(float(np.sum(spectra.noise[n])) / scales[n] ** 2 for n in spectra.Y)
    snr = signal_power / max(noise_power, 1e-300)
    if snr < MIN_SNR:
        raise IdentificationError(
            f'too little excitation: response/noise power {snr:.3g} over '
            f'{spectra.f.size} harmonics (need >= {MIN_SNR:g}): the response does not repeat '
            'from period to period (noise, or a nonlinearity such as backlash); raise '
            'excitation.amplitude or lengthen the run')
    fit_load = 'omega_L' in spectra.Y
    start = np.concatenate([_grid_start(spectra, T_s, nominal, scales), [0.01, 1e-4]]
                           + ([[1e-4]] if fit_load else []))
    best = None
    from scipy.optimize import least_squares  # imported here: scipy.optimize loads slowly

    lower = [-np.inf] * 3 + [0.0] * (start.size - 3)

    def refine(x0, delay, speed_model, tolerance, evaluations):
        return least_squares(_residuals, x0, bounds=(lower, np.inf), x_scale='jac',
                             args=(spectra, T_s, delay, speed_model, scales, fit_load),
                             xtol=tolerance, ftol=tolerance, gtol=tolerance,
                             max_nfev=evaluations)

    # A short fit of every (delay, speed model) picks the model, a long one refines it.
    for speed_model in SPEED_MODELS:
        for delay in range(max_delay + 1):
            fit = refine(start, delay, speed_model, 1e-6, 25)
            if best is None or fit.cost < best[0].cost:
                best = (fit, delay, speed_model)
    delay, speed_model = best[1:]
    fit = refine(best[0].x, delay, speed_model, 1e-12, 400)
    return _result(fit, delay, speed_model, spectra, T_s, scales, snr, fit_load)


def check_saturation(torque, limit, first, period) -> None:
    """Raise IdentificationError if the torque sits at ``limit`` too often from ``first`` on."""
    if not math.isfinite(limit):
        return
    window = np.abs(np.asarray(torque, dtype=float)[first:])
    window = window[np.isfinite(window)]
    if window.size == 0:
        return
    fraction = float(np.mean(window >= SATURATION_LEVEL * limit))
    if fraction > MAX_SATURATED:
        raise IdentificationError(
            f'saturated run: the motor torque is at the {limit:g} N m limit in '
            f'{100 * fraction:.2g} % of the analysed samples (allowed '
            f'{100 * MAX_SATURATED:g} %); lower excitation.amplitude')


def _result(fit, delay, speed_model, spectra, T_s, scales, snr, fit_load):
    """The Identification of a finished fit, with intervals and the acceptance checks."""
    x = fit.x if fit_load else np.append(fit.x, 0.0)
    params = _physical(x)
    J_M0, J_L, K_s, C_s, B_M, B_L = params
    model = model_response(spectra.f, T_s, *params, delay=delay, speed_model=speed_model,
                           channels=tuple(spectra.Y))
    response = sum(float(np.sum(np.abs(Y) ** 2)) / scales[n] ** 2 for n, Y in spectra.Y.items())
    residual = 2.0 * fit.cost / response
    dof = max(fit.fun.size - fit.x.size, 1)
    jacobian = fit.jac
    try:
        covariance = np.linalg.pinv(jacobian.T @ jacobian) * (2.0 * fit.cost / dof)
    except np.linalg.LinAlgError:
        covariance = np.full((fit.x.size, fit.x.size), np.inf)
    if not fit_load:
        covariance = np.pad(covariance, ((0, 1), (0, 1)))
    # Intervals of derived quantities by the delta method on the fitted vector x.
    steps = 1e-6 * np.maximum(np.abs(x), 1.0)

    def interval(function):
        value = function(x)
        gradient = np.array([(function(x + step * unit) - value) / step
                             for step, unit in zip(steps, np.eye(x.size))])
        width = Z95 * math.sqrt(max(float(gradient @ covariance @ gradient), 0.0))
        return value, width

    def log_estimate(function):
        value, width = interval(lambda v: math.log(function(v)))
        return Estimate(math.exp(value), math.exp(value - width), math.exp(value + width))

    def linear_estimate(function):
        value, width = interval(function)
        return Estimate(value, max(value - width, 0.0), value + width)

    def part(index):
        return lambda v: _physical(v)[index]

    estimates = {name: log_estimate(part(i)) for i, name in enumerate(('J_M0', 'J_L', 'K_s'))}
    estimates.update({name: linear_estimate(part(i + 3))
                      for i, name in enumerate(('C_s', 'B_M', 'B_L'))})
    estimates['J_total'] = log_estimate(lambda v: math.exp(v[0]))
    estimates['omega_a'] = log_estimate(lambda v: math.exp(v[1]))
    estimates['omega_r'] = log_estimate(lambda v: math.exp(v[2]))
    if not fit_load:
        estimates['B_L'] = Estimate(0.0, 0.0, 0.0)
    identifiable = {name: bool(estimates[name].low > 0.0 and estimates[name].value > 0.0
                               and estimates[name].relative_halfwidth < 0.5)
                    for name in ('C_s', 'B_M', 'B_L')}
    result = Identification(delay_samples=delay, speed_model=speed_model, residual=residual,
                            snr=snr, spectra=spectra, model=model, identifiable=identifiable,
                            **estimates)
    if residual > MAX_RESIDUAL:
        raise IdentificationError(
            f'the two-inertia model does not fit: residual {100 * residual:.3g} % of the '
            f'response (allowed {100 * MAX_RESIDUAL:g} %); backlash, a second resonance or '
            'friction reversing sign? (raise the working speed)')
    widest = max(('J_M0', 'J_L', 'K_s'), key=lambda n: estimates[n].relative_halfwidth)
    if estimates[widest].relative_halfwidth > MAX_INTERVAL:
        raise IdentificationError(
            f'{widest} is not determined: 95 % interval +/-'
            f'{100 * estimates[widest].relative_halfwidth:.3g} % (allowed '
            f'{100 * MAX_INTERVAL:g} %); raise excitation.amplitude or lengthen the run')
    return result


def band_limit(excitation) -> float:
    """
    The highest frequency fitted [Hz]: 0.6 / bit_period of an M-sequence excitation.

    The sequence's spectrum falls as sinc^2 to a null at 1 / bit_period; beyond 0.6 / bit_period
    (12 % of its low-frequency power) the torque hardly excites the rig.
    """
    return 0.6 / excitation.bit_period


def excitation_window(excitation, T_s) -> tuple:
    """
    ``(period, first, end)`` in samples of a core.profiles.Profile M-sequence excitation.

    The first analysed period starts one period after the excitation begins; ``end`` is the
    sample where a finite ``duration`` ends it (None: endless). Raises IdentificationError
    for anything but an M-sequence whose bit time is a whole number of samples.
    """
    if excitation.type != 'msequence':
        raise IdentificationError(
            f'excitation.type is {excitation.type!r}: identification needs a periodic '
            "'msequence' excitation (see config/identify.yaml)")
    if excitation.amplitude == 0.0:
        raise IdentificationError('too little excitation: excitation.amplitude is 0')
    bit = excitation.bit_period / T_s
    if abs(bit - round(bit)) > 1e-6 or round(bit) < 1:
        raise IdentificationError(
            f'excitation.bit_period {excitation.bit_period:g} s is not a whole number of '
            f'samples of {T_s:g} s')
    period = int(round(bit)) * (2 ** excitation.bits - 1)
    begin = int(math.ceil(excitation.start / T_s - 1e-9))
    end = begin + int(round(excitation.duration / T_s)) if excitation.duration > 0 else None
    return period, begin + period, end


def check_rig(nominal) -> RigParams:
    """The nominal rig as RigParams (raising IdentificationError for a bad one)."""
    try:
        return nominal if isinstance(nominal, RigParams) else RigParams.from_dict(nominal)
    except (ConfigError, TypeError) as error:
        raise IdentificationError(f'nominal rig: {error}') from None


def tuned_design(rig, T_q_min, b=0.0, K_candidates=None) -> 'Design':  # noqa: F821
    """
    Slow resonance ratio control for ``rig`` by the procedure III.E (core.design).

    K by step (4) (core.design.largest_feasible_K: the largest K whose eq. 15 time constant
    is at least ``T_q_min`` [s]), T_q by eq. 15, the PI by eq. 17, 18 (T_omega = 1/omega_a)
    with the 2-DOF weight ``b``. ``K_candidates`` default: 1.00 .. 20.00 in steps of 0.01.
    Returns the core.design.Design.
    """
    from srrc_ros.core.design import design, largest_feasible_K

    if K_candidates is None:
        K_candidates = np.round(np.arange(100, 2001) / 100.0, 2)
    K = largest_feasible_K(rig, K_candidates, T_q_min)
    return design(rig, float(K), b=b)


def verification_metrics(t, omega_L, step, t_load, t_end=None) -> dict:
    """
    Metrics of a verification run (a speed step at t = 0, a load step at ``t_load``).

    ``step`` [rad/s], ``t_load`` [s]; returns ``overshoot_pct`` and ``settling_time_s``
    (2 %) of omega_L, the ``residual_vibration`` (rms of omega_L, detrended, over the 0.2 s
    before the load step) and the load step's ``dip`` [rad/s] and ``recovery_time_s``
    (core.metrics).
    """
    from srrc_ros.core import metrics

    t, omega_L = np.asarray(t, dtype=float), np.asarray(omega_L, dtype=float)
    before = t < t_load
    step_part = metrics.step_metrics(t[before], omega_L[before], 0.0, step)
    window = min(0.2, t_load / 2.0)
    dip = metrics.disturbance_dip(t, omega_L, t_load, t_end=t_end)
    return {'overshoot_pct': step_part['overshoot_pct'],
            'settling_time_s': step_part['settling_time_s'],
            'residual_vibration': metrics.residual_vibration(t, omega_L, t_load - window,
                                                             window),
            'dip': dip['dip'], 'recovery_time_s': dip['recovery_time_s']}


def load_response_peak(plant_rig, nominal_rig, design, delay_samples=1) -> tuple:
    """
    Peak of |omega_L/T_L| of the sampled loop (core.frequency.sampled_loop_response).

    Returns ``(peak [rad/s per N m], frequency [rad/s])`` on a log grid up to 0.9 x Nyquist.
    """
    from srrc_ros.core.frequency import sampled_loop_response

    omega = np.geomspace(1.0, 0.9 * math.pi / nominal_rig.T_s, 4000)
    response = sampled_loop_response(omega, plant_rig, nominal_rig, design,
                                     delay_samples=delay_samples)['omega_L/T_L']
    index = int(np.argmax(np.abs(response)))
    return float(np.abs(response[index])), float(omega[index])
