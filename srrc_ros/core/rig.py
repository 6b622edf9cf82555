"""Rig parameters of the two-inertia torsional system (docs/architecture.md §3), SI units."""

from dataclasses import asdict, dataclass, fields, replace
import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

NS_PER_S = 1_000_000_000


class ConfigError(ValueError):
    """An invalid configuration value; the message names the field and the rule."""


def check_finite(name, value) -> float:
    """Return ``value`` as float, or raise ConfigError naming ``name`` if it is not finite."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f'{name} must be a number, got {value!r}') from None
    if not math.isfinite(number):
        raise ConfigError(f'{name} must be finite, got {value!r}')
    return number


def check_positive(name, value) -> float:
    """Return ``value`` as float, or raise ConfigError unless it is finite and > 0."""
    number = check_finite(name, value)
    if number <= 0.0:
        raise ConfigError(f'{name} must be > 0, got {value!r}')
    return number


def check_non_negative(name, value, allow_inf=False) -> float:
    """Return ``value`` as float, or raise ConfigError unless it is >= 0 (and finite)."""
    if allow_inf and isinstance(value, (int, float)) and value == math.inf:
        return math.inf
    number = check_finite(name, value)
    if number < 0.0:
        raise ConfigError(f'{name} must be >= 0, got {value!r}')
    return number


def reject_unknown(kind, given, known) -> None:
    """Raise ConfigError if ``given`` has keys not in ``known``."""
    unknown = sorted(set(given) - set(known))
    if unknown:
        raise ConfigError(f'unknown {kind} parameter(s) {unknown}; known: {sorted(known)}')


@dataclass(frozen=True)
class RigParams:
    """
    Physical parameters of the motor - shaft - load rig, referred to the load side.

    Symbols follow the paper (Hori, Sawada, Chun) and docs/architecture.md §3:

    * ``J_M0`` motor inertia [kg m^2], ``J_L`` load inertia [kg m^2]
    * ``K_s`` shaft stiffness [N m/rad], ``C_s`` shaft damping [N m s/rad]
    * ``B_M``, ``B_L`` viscous friction [N m s/rad]
    * ``F_M``, ``F_L`` Coulomb friction [N m]
    * ``backlash`` half-gap of the shaft dead zone [rad]
    * ``T_M_max``, ``T_L_max`` drive torque limits [N m] (``inf`` = none)
    * ``T_s`` control period [s]
    * ``encoder_cpr`` encoder counts per revolution (0 = ideal, unquantized)
    * ``speed_noise`` standard deviation of white Gaussian noise on the measured speeds
      [rad/s] (0 = none), drawn from a generator seeded with ``noise_seed`` (simulation)
    * ``substeps`` plant integration sub-steps per control period

    Sign convention: positive torque accelerates positive speed; the shaft torque
    ``T_s = K_s dz(theta_M - theta_L) + C_s (omega_M - omega_L)`` acts on the load.
    """

    J_M0: float
    J_L: float
    K_s: float
    C_s: float = 0.0
    B_M: float = 0.0
    B_L: float = 0.0
    F_M: float = 0.0
    F_L: float = 0.0
    backlash: float = 0.0
    T_M_max: float = math.inf
    T_L_max: float = math.inf
    T_s: float = 1e-3
    encoder_cpr: int = 0
    speed_noise: float = 0.0
    noise_seed: int = 0
    substeps: int = 10

    def __post_init__(self):
        set_value = object.__setattr__
        for name in ('J_M0', 'J_L', 'K_s', 'T_s'):
            set_value(self, name, check_positive(name, getattr(self, name)))
        for name in ('C_s', 'B_M', 'B_L', 'F_M', 'F_L', 'backlash', 'speed_noise'):
            set_value(self, name, check_non_negative(name, getattr(self, name)))
        for name in ('T_M_max', 'T_L_max'):
            value = check_non_negative(name, getattr(self, name), allow_inf=True)
            if value == 0.0:
                raise ConfigError(f'{name} must be > 0 (use inf for no limit), got 0.0')
            set_value(self, name, value)
        for name, low in (('encoder_cpr', 0), ('noise_seed', 0), ('substeps', 1)):
            value = getattr(self, name)
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise ConfigError(f'{name} must be an integer >= {low}, got {value!r}')
            set_value(self, name, value)
        period_ns = self.T_s * NS_PER_S
        if abs(period_ns - round(period_ns)) > 1e-6 * period_ns:
            raise ConfigError(f'T_s must be a whole number of nanoseconds, got {self.T_s!r}')

    @property
    def period_ns(self) -> int:
        """Control period in integer nanoseconds (the stamp spacing of samples)."""
        return int(round(self.T_s * NS_PER_S))

    @classmethod
    def from_dict(cls, values) -> 'RigParams':
        """Build from a mapping (e.g. the ``rig`` section of a parameter file)."""
        reject_unknown('rig', values, [f.name for f in fields(cls)])
        return cls(**values)

    def to_dict(self) -> dict:
        """Return the parameters as a plain dict."""
        return asdict(self)

    def scaled(self, **factors) -> 'RigParams':
        """Return a copy with the named fields multiplied by the given factors."""
        reject_unknown('plant_error', factors, [f.name for f in fields(self)])
        return replace(self, **{k: getattr(self, k) * check_positive(f'plant_error.{k}', v)
                                for k, v in factors.items()})


def sample_time(stamp_ns) -> 'float | np.ndarray':
    """Time in seconds of a sample stamped ``stamp_ns`` (one conversion used everywhere)."""
    return stamp_ns / NS_PER_S
