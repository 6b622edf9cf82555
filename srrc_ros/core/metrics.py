"""Performance metrics of recorded or simulated runs (pure numpy / scipy, no ROS).

Every function takes sample times ``t`` [s] (1-D, increasing) and signals in SI units
(rad/s, N·m) as 1-D arrays of the same length, and returns plain floats (NaN when undefined),
so results serialize to JSON directly. Conventions:

- a *step* goes from ``y0`` to ``y1`` at ``t_step``; times are measured from ``t_step``;
- the settling / recovery *band* is relative (fraction of the step size) unless named ``_abs``;
- spectra use ``scipy.signal`` Welch estimates on uniformly resampled data.
"""

import math

import numpy as np
from scipy import signal


def _arrays(t, y):
    t = np.asarray(t, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if t.shape != y.shape:
        raise ValueError(f't and y differ in length: {t.size} != {y.size}')
    return t, y


def sample_period(t) -> float:
    """Return the median sample period of ``t`` [s]."""
    t = np.asarray(t, dtype=float)
    return float(np.median(np.diff(t))) if t.size > 1 else math.nan


def resample(t, y, fs=None) -> tuple:
    """Linearly resample ``y(t)`` on a uniform grid; returns ``(t_uniform, y_uniform, fs)``.

    :param fs: sample rate [Hz]; default 1 / median period.
    """
    t, y = _arrays(t, y)
    if fs is None:
        fs = 1.0 / sample_period(t)
    n = int(math.floor((t[-1] - t[0]) * fs)) + 1
    tu = t[0] + np.arange(n) / fs
    return tu, np.interp(tu, t, y), float(fs)


def _crossing(t, y, level, rising):
    """First time ``y`` crosses ``level`` in the given direction (linear interpolation)."""
    above = y >= level if rising else y <= level
    idx = np.flatnonzero(above)
    if idx.size == 0:
        return math.nan
    i = idx[0]
    if i == 0:
        return float(t[0])
    y_a, y_b = y[i - 1], y[i]
    frac = (level - y_a) / (y_b - y_a) if y_b != y_a else 0.0
    return float(t[i - 1] + frac * (t[i] - t[i - 1]))


def rise_time(t, y, y0, y1, t_step=0.0, low=0.1, high=0.9) -> float:
    """Time [s] to go from ``low`` to ``high`` of the step ``y0 -> y1`` (10-90 % by default)."""
    t, y = _arrays(t, y)
    mask = t >= t_step
    t, y = t[mask], y[mask]
    rising = y1 >= y0
    t_low = _crossing(t, y, y0 + low * (y1 - y0), rising)
    t_high = _crossing(t, y, y0 + high * (y1 - y0), rising)
    return t_high - t_low


def overshoot(t, y, y0, y1, t_step=0.0) -> float:
    """Peak overshoot [%] of the step ``y0 -> y1``: max excursion past ``y1`` / |y1 - y0|."""
    t, y = _arrays(t, y)
    size = y1 - y0
    if size == 0:
        return math.nan
    peak = np.max((y[t >= t_step] - y1) * np.sign(size))
    return float(max(peak, 0.0) / abs(size) * 100.0)


def settling_time(t, y, y_final, band_abs, t_step=0.0) -> float:
    """Time [s] after ``t_step`` from which ``|y - y_final| <= band_abs`` holds to the end.

    Linearly interpolated at the last exit from the band; NaN if the end is outside it.
    """
    t, y = _arrays(t, y)
    mask = t >= t_step
    t, e = t[mask], np.abs(y[mask] - y_final)
    outside = np.flatnonzero(e > band_abs)
    if outside.size == 0:
        return 0.0
    i = outside[-1]
    if i == e.size - 1:
        return math.nan
    frac = (e[i] - band_abs) / (e[i] - e[i + 1]) if e[i] != e[i + 1] else 0.0
    return float(t[i] + frac * (t[i + 1] - t[i]) - t_step)


def steady_state_error(t, y, reference, window_s) -> float:
    """Mean of ``reference - y`` over the last ``window_s`` seconds [units of y]."""
    t, y = _arrays(t, y)
    r = np.broadcast_to(np.asarray(reference, dtype=float), y.shape)
    mask = t >= t[-1] - window_s
    return float(np.mean(r[mask] - y[mask]))


def step_metrics(t, y, y0, y1, t_step=0.0, band=0.02, t_end=None, window_s=None) -> dict:
    """Rise time, overshoot, settling time and steady-state error of one step response.

    :param band: settling band as a fraction of |y1 - y0| (0.02 = 2 %).
    :param t_end: evaluate only up to this time [s] (e.g. the next event); default: the end.
    :param window_s: steady-state window [s]; default 10 % of the evaluated span.
    :returns: ``{'rise_time_s', 'overshoot_pct', 'settling_time_s', 'steady_state_error'}``.
    """
    t, y = _arrays(t, y)
    if t_end is not None:
        keep = t <= t_end
        t, y = t[keep], y[keep]
    if window_s is None:
        window_s = 0.1 * (t[-1] - t_step)
    return {
        'rise_time_s': rise_time(t, y, y0, y1, t_step),
        'overshoot_pct': overshoot(t, y, y0, y1, t_step),
        'settling_time_s': settling_time(t, y, y1, band * abs(y1 - y0), t_step),
        'steady_state_error': steady_state_error(t[t >= t_step], y[t >= t_step], y1,
                                                 window_s),
    }


def disturbance_dip(t, y, t_step, baseline=None, band_abs=None, band=0.1, t_end=None) -> dict:
    """Largest deviation after a load step and the time to come back within a band.

    :param baseline: undisturbed value; default: mean of ``y`` over the 50 ms before t_step.
    :param band_abs: recovery band [units of y]; default ``band`` × |dip|.
    :returns: ``{'dip', 'dip_time_s', 'recovery_time_s'}``: dip signed (y - baseline at the
        extreme), dip time and recovery time measured from ``t_step``.
    """
    t, y = _arrays(t, y)
    if t_end is not None:
        keep = t <= t_end
        t, y = t[keep], y[keep]
    if baseline is None:
        before = (t < t_step) & (t >= t_step - 0.05)
        baseline = float(np.mean(y[before])) if np.any(before) else float(y[0])
    after = t >= t_step
    dev = y[after] - baseline
    if dev.size == 0:
        return {'dip': math.nan, 'dip_time_s': math.nan, 'recovery_time_s': math.nan}
    i = int(np.argmax(np.abs(dev)))
    dip = float(dev[i])
    if band_abs is None:
        band_abs = band * abs(dip)
    recovery = settling_time(t[after], y[after], baseline, band_abs, t_step)
    return {'dip': dip, 'dip_time_s': float(t[after][i] - t_step), 'recovery_time_s': recovery}


def residual_vibration(t, y, t_start, window_s, detrend='linear') -> float:
    """RMS [units of y] of ``y`` in ``[t_start, t_start + window_s]`` after detrending.

    :param detrend: ``'linear'`` or ``'constant'`` (scipy.signal.detrend), removing the
        steady value (and a ramp) so only the oscillation remains.
    """
    t, y = _arrays(t, y)
    mask = (t >= t_start) & (t <= t_start + window_s)
    if np.count_nonzero(mask) < 3:
        return math.nan
    return float(np.sqrt(np.mean(signal.detrend(y[mask], type=detrend) ** 2)))


def high_frequency_rms(t, x, cutoff_hz, order=4, t_start=None, t_end=None) -> float:
    """RMS [units of x] of the content of ``x`` above ``cutoff_hz``.

    Zero-phase Butterworth high-pass (``scipy.signal.butter`` + ``sosfiltfilt``) of order
    ``order`` on the uniformly resampled signal, then RMS over ``[t_start, t_end]``.
    """
    tu, xu, fs = resample(t, x)
    if not 0 < cutoff_hz < fs / 2:
        raise ValueError(f'cutoff_hz must be in (0, {fs / 2}) Hz, got {cutoff_hz}')
    sos = signal.butter(order, cutoff_hz, btype='highpass', fs=fs, output='sos')
    hp = signal.sosfiltfilt(sos, xu)
    mask = np.ones_like(tu, dtype=bool)
    if t_start is not None:
        mask &= tu >= t_start
    if t_end is not None:
        mask &= tu <= t_end
    return float(np.sqrt(np.mean(hp[mask] ** 2)))


def time_in_saturation(t, x, limit, rel_tol=1e-6) -> float:
    """Total time [s] during which ``|x| >= limit·(1 - rel_tol)`` (sample-and-hold)."""
    t, x = _arrays(t, x)
    if not np.isfinite(limit) or t.size < 2:
        return math.nan
    dt = np.diff(t, append=t[-1] + sample_period(t))
    return float(np.sum(dt[np.abs(x) >= abs(limit) * (1.0 - rel_tol)]))


def frequency_response(t, x, y, nperseg=None, fs=None) -> tuple:
    """Estimate ``H(jω) = S_xy / S_xx`` from input ``x`` to output ``y`` with coherence.

    Welch cross/auto spectra (``scipy.signal.csd`` / ``welch``, Hann window, 50 % overlap) on
    uniformly resampled data.

    :returns: ``(f_hz, H, coherence)``: frequencies [Hz], complex H [units of y per x],
        magnitude-squared coherence in [0, 1].
    """
    t = np.asarray(t, dtype=float)
    if fs is None:
        fs = 1.0 / sample_period(t)
    _, xu, _ = resample(t, x, fs)
    _, yu, _ = resample(t, y, fs)
    if nperseg is None:
        nperseg = min(xu.size, 1024)
    f, s_xy = signal.csd(xu, yu, fs=fs, nperseg=nperseg)
    _, s_xx = signal.welch(xu, fs=fs, nperseg=nperseg)
    _, coh = signal.coherence(xu, yu, fs=fs, nperseg=nperseg)
    with np.errstate(divide='ignore', invalid='ignore'):
        h = s_xy / s_xx
    return f, h, coh


def count_levels(x, tol=1e-9) -> tuple:
    """Number of distinct values of ``x`` (to ``tol``) and of switches between them."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return 0, 0
    levels = np.unique(np.round(x / tol) * tol) if tol > 0 else np.unique(x)
    switches = int(np.count_nonzero(np.abs(np.diff(x)) > tol))
    return int(levels.size), switches


def find_steps(t, x, min_jump, min_separation_s=0.0) -> list:
    """Times [s] and sizes of the jumps of a piecewise-constant signal ``x``.

    :param min_jump: smallest |Δx| between consecutive samples counted as a step.
    :returns: list of ``(t_step, x_before, x_after)``.
    """
    t, x = _arrays(t, x)
    steps = []
    for i in np.flatnonzero(np.abs(np.diff(x)) >= min_jump):
        if steps and t[i + 1] - steps[-1][0] < min_separation_s:
            continue
        steps.append((float(t[i + 1]), float(x[i]), float(x[i + 1])))
    return steps


def periodic_response(x, y, period, skip_periods=1) -> tuple:
    """
    Frequency response ``H = Y/X`` from a periodic excitation, one DFT bin per harmonic.

    ``x`` and ``y`` are sampled signals (uniform period T_s) and ``x`` repeats every
    ``period`` samples (an M-sequence of 2^n - 1 bits, each one sample or a whole number of
    samples long). The last whole periods after the first ``skip_periods`` (the transient)
    are averaged and transformed; for a linear time-invariant loop in periodic steady state
    this is the exact response between the sampled signals at the harmonics
    ``omega_k = 2 pi k / (period T_s)``, with no window or leakage.

    :returns: ``(k, H)``: harmonic numbers 1 .. period // 2 whose input content is at least
        1e-6 of the largest, and complex H [units of y per x] there. Multiply ``k`` by
        ``2 pi / (period T_s)`` for rad/s.
    """
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if x.shape != y.shape:
        raise ValueError(f'x and y differ in length: {x.size} != {y.size}')
    period = int(period)
    whole = x.size // period - int(skip_periods)
    if period < 2 or whole < 1:
        raise ValueError(f'need more than {skip_periods} whole periods of {period} samples, '
                         f'got {x.size} samples')
    tail = slice(x.size - whole * period, x.size)
    X = np.fft.rfft(x[tail].reshape(whole, period).mean(axis=0))
    Y = np.fft.rfft(y[tail].reshape(whole, period).mean(axis=0))
    k = np.arange(X.size)
    keep = (k >= 1) & (k <= period // 2) & (np.abs(X) >= 1e-6 * np.max(np.abs(X[1:])))
    return k[keep], Y[keep] / X[keep]
