"""
Reference and disturbance profiles: functions of run time t [s] (t = 0 at the first sample).

A profile is described by a flat mapping (the ``reference`` or ``disturbance`` parameter
section), e.g. ``{'type': 'step', 'start': 5.0, 'amplitude': 1.0}``. Values are in the unit
of the signal (rad/s for speed references, N m for torques). Every profile is
``offset`` before ``start``; the shapes after ``start`` (tau = t - start):

==========  ==================================================================
type        value for tau >= 0
==========  ==================================================================
none        offset (no excitation)
step        offset + amplitude
ramp        offset + amplitude * min(tau / duration, 1)
sine        offset + amplitude * sin(2 pi frequency tau)
chirp       offset + amplitude * sin(phase), frequency rising linearly from
            frequency to frequency_end over duration
msequence   offset +/- amplitude, maximum-length sequence of ``bits`` bits, each held
            ``bit_period`` s (scipy.signal.max_len_seq), repeating
piecewise   ``values[i]`` held from ``times[i]`` on (absolute times; offset before)
==========  ==================================================================

``duration`` > 0 also ends sine, chirp and msequence excitation (back to offset).
"""

from dataclasses import dataclass, field, fields
import math

import numpy as np

from srrc_ros.core.rig import (
    check_finite,
    check_non_negative,
    check_positive,
    ConfigError,
    reject_unknown,
    sample_time,
)

PROFILE_TYPES = ('none', 'step', 'ramp', 'sine', 'chirp', 'msequence', 'piecewise')


@dataclass(frozen=True)
class Profile:
    """A validated profile description; call it with times [s] to get values."""

    type: str = 'none'
    start: float = 0.0
    amplitude: float = 0.0
    offset: float = 0.0
    frequency: float = 1.0
    frequency_end: float = 10.0
    duration: float = 0.0
    bits: int = 10
    bit_period: float = 1e-3
    times: tuple = field(default_factory=tuple)
    values: tuple = field(default_factory=tuple)
    name: str = 'profile'

    def __post_init__(self):
        set_value = object.__setattr__
        prefix = self.name
        if self.type not in PROFILE_TYPES:
            raise ConfigError(f'{prefix}.type must be one of {PROFILE_TYPES}, got {self.type!r}')
        for key in ('start', 'amplitude', 'offset'):
            set_value(self, key, check_finite(f'{prefix}.{key}', getattr(self, key)))
        set_value(self, 'duration', check_non_negative(f'{prefix}.duration', self.duration))
        for key in ('frequency', 'frequency_end', 'bit_period'):
            set_value(self, key, check_positive(f'{prefix}.{key}', getattr(self, key)))
        bits = self.bits
        if isinstance(bits, float) and bits.is_integer():
            bits = int(bits)
        if not isinstance(bits, int) or not 2 <= bits <= 24:
            raise ConfigError(f'{prefix}.bits must be an integer in [2, 24], got {self.bits!r}')
        set_value(self, 'bits', bits)
        times = tuple(check_finite(f'{prefix}.times', v) for v in self.times)
        values = tuple(check_finite(f'{prefix}.values', v) for v in self.values)
        if self.type == 'piecewise':
            if not times or len(times) != len(values):
                raise ConfigError(f'{prefix}.times and {prefix}.values must be non-empty and of '
                                  f'equal length, got {len(times)} and {len(values)}')
            if any(b <= a for a, b in zip(times, times[1:])):
                raise ConfigError(f'{prefix}.times must be strictly increasing, got {times}')
        if self.type in ('ramp', 'chirp') and self.duration == 0.0:
            raise ConfigError(f'{prefix}.duration must be > 0 for a {self.type}, got 0.0')
        set_value(self, 'times', times)
        set_value(self, 'values', values)
        if self.type == 'msequence':
            from scipy.signal import max_len_seq  # imported here: scipy.signal loads slowly
            sequence = max_len_seq(bits)[0].astype(float) * 2.0 - 1.0
            set_value(self, '_sequence', sequence)

    @classmethod
    def from_dict(cls, values, name='profile') -> 'Profile':
        """Build from a flat mapping; unknown keys are rejected with the section ``name``."""
        known = [f.name for f in fields(cls) if f.name != 'name']
        reject_unknown(name, values, known)
        values = dict(values)
        for key in ('times', 'values'):
            if key in values:
                values[key] = tuple(values[key])
        return cls(name=name, **values)

    def to_dict(self) -> dict:
        """Return the profile description (as it would appear in a parameter file)."""
        return {f.name: (list(getattr(self, f.name)) if f.name in ('times', 'values')
                         else getattr(self, f.name))
                for f in fields(self) if f.name != 'name'}

    def __call__(self, t):
        """Profile value at time(s) ``t`` [s]; returns a float for a scalar ``t``."""
        t_array = np.asarray(t, dtype=float)
        value = self.offset + self.shape(t_array)
        return float(value) if value.ndim == 0 else value

    def shape(self, t) -> 'np.ndarray':
        """Excitation added to ``offset`` at times ``t`` (array)."""
        tau = t - self.start
        active = tau >= 0.0
        if self.duration > 0.0 and self.type in ('sine', 'chirp', 'msequence'):
            active = active & (tau < self.duration)
        tau = np.where(active, tau, 0.0)
        if self.type == 'none':
            excitation = np.zeros_like(tau)
        elif self.type == 'step':
            excitation = np.full_like(tau, self.amplitude)
        elif self.type == 'ramp':
            excitation = self.amplitude * np.minimum(tau / self.duration, 1.0)
        elif self.type == 'sine':
            excitation = self.amplitude * np.sin(2.0 * math.pi * self.frequency * tau)
        elif self.type == 'chirp':
            sweep_rate = (self.frequency_end - self.frequency) / self.duration
            phase = 2.0 * math.pi * (self.frequency * tau + 0.5 * sweep_rate * tau * tau)
            excitation = self.amplitude * np.sin(phase)
        elif self.type == 'msequence':
            index = np.floor(tau / self.bit_period + 1e-9).astype(np.int64)
            excitation = self.amplitude * self._sequence[index % self._sequence.size]
        else:  # piecewise: absolute times, zero-order hold
            index = np.searchsorted(np.asarray(self.times), t, side='right') - 1
            held = np.asarray(self.values)[np.maximum(index, 0)] - self.offset
            return np.where(index >= 0, held, 0.0)
        return np.where(active, excitation, 0.0)


class ProfileCache:
    """
    A Profile evaluated on blocks of sample times, for one value per sample in a node.

    ``value(offset_ns)`` is the profile at the sample instant nearest ``offset_ns`` after the
    first sample. Values are read from a block of ``block`` samples evaluated at once over the
    same times as ``core.simulation.simulate`` uses, so a lockstep node (stamps on the grid)
    gets the numbers of the offline simulation at a fraction of the per-call cost. Real-time
    stamps are wall-clock and fall between grid points: rounding them to the nearest sample
    moves the profile by at most T_s/2, less than the loop's one sample of delay.
    """

    def __init__(self, profile, period_ns, block=1024) -> None:
        self.profile = profile
        self.period_ns = period_ns
        self.block = block
        self.first = None
        self.values = ()

    def value(self, offset_ns) -> float:
        """Profile value at the sample nearest ``offset_ns`` after the first sample."""
        index = (offset_ns + self.period_ns // 2) // self.period_ns
        if index < 0:
            return self.profile(sample_time(index * self.period_ns))
        position = index - (self.first if self.first is not None else index + 1)
        if not 0 <= position < len(self.values):
            self.first, position = index, 0
            ks = np.arange(index, index + self.block, dtype=np.int64)
            self.values = np.asarray(self.profile(sample_time(ks * self.period_ns)),
                                     dtype=float).tolist()
        return self.values[position]
