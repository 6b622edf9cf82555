"""
Parameter specifications without ROS: the one home of every controller parameter.

A controller module declares its parameters once, as a tuple of ``Spec`` (``PARAMS`` of its
class, under its ``SECTION``; docs/architecture.md §9). Two things are derived from it:

* the core settings (core.config.ControlSettings): one dataclass field per spec, checked
  by ``Spec.problem`` when the settings are built (simulation, tools, the nodes alike);
* the nodes' ROS declarations (srrc_ros.nodes.parameters.CONTROL_PARAMS): one ``Param``
  per spec, named ``control.<name>`` or ``control.<section>.<name>``, with the same range,
  choices and 'auto', which the strict file check (``check_parameter_files``) applies.
"""

from dataclasses import dataclass, field, make_dataclass
import difflib
import math

from srrc_ros.core.design import is_auto
from srrc_ros.core.rig import ConfigError


def is_number(value) -> bool:
    """True for an int or float that is not a bool."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def hint(name, candidates) -> str:
    """`` (did you mean `x`?)`` with the closest of ``candidates`` (empty if none)."""
    closest = difflib.get_close_matches(str(name), list(candidates), n=1, cutoff=0.0)
    return f' (did you mean `{closest[0]}`?)' if closest else ''


def list_problem(default, value) -> 'str | None':
    """Why ``value`` does not fit an array parameter with ``default``, or None."""
    if not isinstance(value, list):
        return f'must be a list, got {value!r}'
    numeric = not default or not isinstance(default[0], str)
    if numeric and not all(is_number(v) for v in value):
        return f'must be a list of numbers, got {value!r}'
    if not numeric and not all(isinstance(v, str) for v in value):
        return f'must be a list of strings, got {value!r}'
    if len({type(v) for v in value}) > 1:
        return f'mixes integers and floats (ROS arrays have one type: write 0.0, not 0), ' \
               f'got {value!r}'
    return None


@dataclass(frozen=True)
class Spec:
    """
    One parameter: name, default, description and its valid values.

    ``low``/``high`` bound a number; ``auto`` parameters take a number or 'auto' (the design
    procedure decides; stored as NaN); ``choices`` lists the valid strings of a string.
    """

    name: str
    default: object
    description: str
    low: float = None
    high: float = None
    auto: bool = False
    choices: tuple = None

    def problem(self, value) -> 'str | None':
        """Why ``value`` does not fit this parameter (a phrase), or None when it does."""
        default = self.default
        if self.auto:
            if value == 'auto' or is_number(value):
                return None
            return f"must be a number or 'auto', got {value!r}"
        if isinstance(default, list):
            return list_problem(default, value)
        if isinstance(default, bool):
            return None if isinstance(value, bool) else f'must be true or false, got {value!r}'
        if isinstance(default, (int, float)):
            integer = isinstance(default, int)
            if not (isinstance(value, int) if integer else is_number(value)) or isinstance(
                    value, bool):
                return f"must be {'an integer' if integer else 'a number'}, got {value!r}"
            if self.low is not None and not self.low <= value <= self.high:
                return f'must be in [{self.low:g}, {self.high:g}], got {value!r}'
            return None
        if isinstance(default, str):
            if not isinstance(value, str):
                return f'must be a string, got {value!r}'
            if self.choices is not None and value not in self.choices:
                return (f'must be one of {list(self.choices)}, got {value!r}'
                        f'{hint(value, self.choices)}')
        return None

    def core_value(self, value, where) -> object:
        """``value`` checked (ConfigError naming ``where``), 'auto'/None as NaN, ints as float."""
        if self.auto and is_auto(value):
            return math.nan
        problem = self.problem(value)
        if problem:
            raise ConfigError(f'{where} {problem}')
        if isinstance(self.default, float) and is_number(value):
            return float(value)
        return value

    @property
    def core_default(self) -> object:
        """The default as the core settings hold it ('auto' as NaN)."""
        return math.nan if self.auto and is_auto(self.default) else self.default


def check_fields(settings, specs, prefix) -> None:
    """Check and normalise the fields of a frozen settings dataclass in place."""
    for spec in specs:
        value = spec.core_value(getattr(settings, spec.name), f'{prefix}{spec.name}')
        object.__setattr__(settings, spec.name, value)


def section_class(class_name, section, specs, doc) -> type:
    """
    A frozen dataclass with one checked field per spec: the settings of ``control.<section>``.

    ``from_dict`` rejects unknown keys naming the section and the closest valid key.
    """
    prefix = f'control.{section}.'

    def post_init(self):
        check_fields(self, specs, prefix)

    def from_dict(cls, values):
        if not isinstance(values, dict):
            raise ConfigError(f'control.{section} must be a mapping, got {values!r}')
        reject_unknown_keys(prefix, values, [s.name for s in specs])
        return cls(**values)

    return make_dataclass(
        class_name, [(s.name, object, field(default=s.core_default)) for s in specs],
        frozen=True, namespace={'__post_init__': post_init, '__doc__': doc,
                                'from_dict': classmethod(from_dict), 'SPECS': tuple(specs)})


def reject_unknown_keys(prefix, values, known) -> None:
    """ConfigError (one line) for the first key of ``values`` not in ``known``."""
    for key in values:
        if key not in known:
            raise ConfigError(f'unknown parameter `{prefix}{key}`'
                              f'{hint(key, known)}; known: {sorted(known)}')
