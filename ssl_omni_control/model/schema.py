"""
The configuration schema: typed, validated parameters in sections, and the one loader.

Every node and every command-line tool reads its configuration through a :class:`Schema`, so
a parameter has one name, one unit, one default and one rule everywhere. Each layer owns its
sections: the model the robot's (``robot``, ``motor``, ``wheel``,
:mod:`ssl_omni_control.model.params`), the controller ``controller``
(:mod:`ssl_omni_control.control.schema`), the plant ``plant``
(:mod:`ssl_omni_sim.plant.schema`); a node or a tool validates the sections it uses and
nothing else. The file format is a ROS 2 params file::

    /**:
      ros__parameters:
        robot:
          mass: 2.5
          ...

Nested keys flatten to dotted names (``robot.mass``), exactly as ROS 2 does. Errors are
:class:`ConfigError`: one line that names the parameter, the rule and the value.
"""

from dataclasses import dataclass
import difflib
import math
from typing import Any, Callable, Dict, Iterable, Mapping, Optional, Tuple

import yaml

DOUBLE = 'double'
DOUBLE_ARRAY = 'double_array'
STRING = 'string'
BOOL = 'bool'
INTEGER = 'integer'


class ConfigError(ValueError):
    """An invalid configuration: names the parameter and the rule it breaks."""

    def __init__(self, parameter: str, rule: str, value: Any = None, *, source: str = ''):
        self.parameter = parameter
        self.rule = rule
        self.value = value
        self.source = source
        super().__init__(str(self))

    def __str__(self) -> str:
        where = f'{self.source}: ' if self.source else ''
        got = '' if self.value is None else f' (got {_short(self.value)})'
        return f"{where}parameter '{self.parameter}' {self.rule}{got}"

    def with_source(self, source: str) -> 'ConfigError':
        """Return the same error, prefixed with the file it came from."""
        return ConfigError(self.parameter, self.rule, self.value, source=source)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + '...'


@dataclass(frozen=True)
class Rule:
    """A check on one number, with the words that describe it and the range tools show."""

    test: Callable[[float], bool]
    text: str
    #: The closed range a ROS tool displays for it (the rule itself may be open at an end,
    #: as > 0: the validator enforces it exactly); None when it has no simple range.
    display_range: Optional[Tuple[float, float]] = None


POSITIVE = Rule(lambda x: x > 0.0, 'must be > 0', (0.0, math.inf))
NON_NEGATIVE = Rule(lambda x: x >= 0.0, 'must be >= 0', (0.0, math.inf))
EFFICIENCY = Rule(lambda x: 0.0 < x <= 1.0, 'must be in (0, 1]', (0.0, 1.0))
ANY = Rule(lambda x: True, 'must be a finite number')


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, type, default (None: required), unit, rule and description."""

    name: str
    kind: str
    default: Any
    unit: str
    description: str
    rule: Rule = ANY
    choices: Tuple[str, ...] = ()
    length: Optional[int] = None

    @property
    def required(self) -> bool:
        """Whether the parameter has no default and must be given."""
        return self.default is None


def spec(name, kind, default, unit, description, rule=ANY, **kwargs) -> ParamSpec:
    """Return a :class:`ParamSpec` (positional in the order the schemas read best)."""
    return ParamSpec(name, kind, default, unit, description, rule, **kwargs)


#: ``build(values, built)`` of a section: ``values`` holds the section's parameters (dotted
#: names, checked and with defaults filled in), ``built`` the sections built before it.
SectionBuilder = Callable[[Mapping[str, Any], Mapping[str, Any]], Any]


@dataclass(frozen=True)
class Section:
    """
    One top-level section of the configuration: its parameters and how to build its value.

    ``name`` is the first component of every parameter name (``'robot'``); ``build`` turns
    the checked values into the section's frozen dataclass and raises :class:`ConfigError`
    for a rule that spans parameters; ``needs`` names the sections it reads from ``built``.
    """

    name: str
    specs: Tuple[ParamSpec, ...]
    build: SectionBuilder
    needs: Tuple[str, ...] = ()


class OmniParams:
    """
    A validated configuration: one frozen section value per section of its schema.

    Sections are attributes (``params.robot.mass``, ``params.controller.rate_hz``); asking
    for a section the schema did not have raises AttributeError naming the sections there
    are. Immutable; :meth:`replace` returns a copy with some sections replaced.
    """

    __slots__ = ('_sections',)

    def __init__(self, sections: Mapping[str, Any]):
        object.__setattr__(self, '_sections', dict(sections))

    def __getattr__(self, name: str) -> Any:
        sections = object.__getattribute__(self, '_sections')
        try:
            return sections[name]
        except KeyError:
            raise AttributeError(f"this configuration has no '{name}' section (it has "
                                 f"{', '.join(sections) or 'none'})") from None

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError('OmniParams is immutable: use replace()')

    def __eq__(self, other: Any) -> bool:
        return isinstance(other, OmniParams) and self._sections == other._sections

    def __hash__(self) -> int:
        return hash(tuple(self._sections.items()))

    def __repr__(self) -> str:
        return 'OmniParams(' + ', '.join(f'{name}={value!r}'
                                         for name, value in self._sections.items()) + ')'

    def __reduce__(self):
        return OmniParams, (self._sections,)

    @property
    def sections(self) -> Tuple[str, ...]:
        """Return the names of the sections, in schema order."""
        return tuple(self._sections)

    def replace(self, **sections: Any) -> 'OmniParams':
        """Return a copy with the given sections replaced (not re-validated)."""
        unknown = set(sections) - set(self._sections)
        if unknown:
            raise AttributeError(f"this configuration has no {', '.join(sorted(unknown))} "
                                 'section')
        return OmniParams({**self._sections, **sections})


class Schema:
    """
    The sections a node or a tool uses, validated together.

    ``Schema(*sections, runtime=names)``: sections in build order (a section after those it
    ``needs``); ``runtime`` names the parameters that may change while a node runs (the
    others are fixed at start-up: the layout, rates, the model's structure). :meth:`build`
    validates a flat mapping, :meth:`load` a params file (the one loader).
    """

    def __init__(self, *sections: Section, runtime: Iterable[str] = ()):
        names = [section.name for section in sections]
        if len(set(names)) != len(names):
            raise ValueError(f'a section is given twice: {names}')
        for index, section in enumerate(sections):
            missing = set(section.needs) - set(names[:index])
            if missing:
                raise ValueError(f"section '{section.name}' needs {sorted(missing)} before it")
        self.sections: Tuple[Section, ...] = tuple(sections)
        self.specs: Tuple[ParamSpec, ...] = tuple(spec for section in sections
                                                  for spec in section.specs)
        self.by_name: Dict[str, ParamSpec] = {spec.name: spec for spec in self.specs}
        self.runtime: Tuple[str, ...] = tuple(runtime)
        unknown = [name for name in self.runtime if name not in self.by_name]
        if unknown:
            raise ValueError(f'runtime parameters not in the schema: {unknown}')

    @property
    def section_names(self) -> Tuple[str, ...]:
        """Return the names of the sections this schema owns."""
        return tuple(section.name for section in self.sections)

    def extended(self, *sections: Section, runtime: Iterable[str] = ()) -> 'Schema':
        """Return a schema with ``sections`` (and ``runtime`` names) after these."""
        return Schema(*self.sections, *sections, runtime=self.runtime + tuple(runtime))

    def check_names(self, flat: Mapping[str, Any]) -> None:
        """Reject a name inside an owned section that the schema does not know (a typo)."""
        prefixes = tuple(name + '.' for name in self.section_names)
        for name in flat:
            if name.startswith(prefixes) and name not in self.by_name:
                close = difflib.get_close_matches(name, list(self.by_name), n=1)
                hint = f"; did you mean '{close[0]}'?" if close else ''
                raise ConfigError(name, 'is not a known parameter' + hint)

    def resolve(self, flat: Mapping[str, Any]) -> Dict[str, Any]:
        """
        Return every parameter of the schema, type-checked, with defaults filled in.

        A default passes the same checks as a given value: a node, which declares every
        default, and a tool, which reads only what the file gives, validate the same values.
        """
        values = {}
        for spec in self.specs:
            if spec.name in flat and flat[spec.name] is not None:
                values[spec.name] = _coerce(spec, flat[spec.name])
            elif spec.required:
                raise ConfigError(spec.name, 'is required')
            else:
                values[spec.name] = _coerce(spec, spec.default)
        return values

    def build(self, flat: Mapping[str, Any]) -> OmniParams:
        """
        Validate a flat ``{'robot.mass': 2.5, ...}`` mapping into :class:`OmniParams`.

        Names outside the schema's sections are ignored (another node's sections).

        Raises
        ------
        ConfigError
            For the first parameter that is missing, mistyped, unknown or out of range, or
            that breaks a rule of its section.

        """
        self.check_names(flat)
        values = self.resolve(flat)
        built: Dict[str, Any] = {}
        for section in self.sections:
            prefix = section.name + '.'
            own = {name: value for name, value in values.items() if name.startswith(prefix)}
            built[section.name] = section.build(own, built)
        return OmniParams(built)

    def load(self, path: str, overrides: Optional[Mapping[str, Any]] = None, *,
             node_name: str = '') -> Tuple[Dict[str, Any], OmniParams]:
        """
        Read a params file, apply ``overrides``, validate; return (flat, params).

        ``flat`` is every dotted name the file gives (all sections, as a node would receive
        them); with ``node_name``, that node's block is merged over ``/**`` as
        ``--params-file`` does.

        Raises
        ------
        ConfigError
            For the file or the first invalid parameter, prefixed with the file's name.

        """
        flat = read_params_file(path, node_name)
        flat.update(overrides or {})
        try:
            return flat, self.build(flat)
        except ConfigError as error:
            raise error.with_source(path) from None


def section_values(values: Mapping[str, Any], prefix: str) -> Dict[str, Any]:
    """Return the values under ``prefix`` (one level), keyed by their last name."""
    return {name[len(prefix):]: value for name, value in values.items()
            if name.startswith(prefix) and '.' not in name[len(prefix):]}


def _coerce(spec: ParamSpec, value: Any) -> Any:
    """Check the type of one value; integers are accepted where a double is meant."""
    if spec.kind == DOUBLE:
        return _as_double(spec, value)
    if spec.kind == DOUBLE_ARRAY:
        if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
            raise ConfigError(spec.name, 'must be a list of numbers', value)
        numbers = [_as_double(spec, item) for item in value]
        if spec.length is not None and len(numbers) != spec.length:
            raise ConfigError(spec.name, f'must have {spec.length} elements', value)
        return numbers
    if spec.kind == STRING:
        if not isinstance(value, str):
            raise ConfigError(spec.name, 'must be a string', value)
        if spec.choices and value not in spec.choices:
            raise ConfigError(spec.name, 'must be one of ' + ', '.join(spec.choices), value)
        return value
    if spec.kind == BOOL:
        if not isinstance(value, bool):
            raise ConfigError(spec.name, 'must be true or false', value)
        return value
    if spec.kind == INTEGER:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(spec.name, 'must be an integer', value)
        if not spec.rule.test(value):
            raise ConfigError(spec.name, spec.rule.text, value)
        return value
    raise AssertionError(f'unknown kind {spec.kind}')


def _as_double(spec: ParamSpec, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(spec.name, 'must be a number', value)
    number = float(value)
    if not math.isfinite(number):
        raise ConfigError(spec.name, 'must be finite', value)
    if not spec.rule.test(number):
        raise ConfigError(spec.name, spec.rule.text + ' for every element'
                          if spec.kind == DOUBLE_ARRAY else spec.rule.text, value)
    return number


def flatten(tree: Mapping[str, Any], prefix: str = '') -> Dict[str, Any]:
    """Flatten nested mappings to dotted names, as ROS 2 does with a params file."""
    flat = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


def read_params_file(path: str, node_name: str = '') -> Dict[str, Any]:
    """
    Read a ROS 2 params file into a flat mapping of dotted names.

    The ``/**`` block applies to every node; a block named ``node_name`` (with or without a
    leading slash) is merged over it, as ``--params-file`` does for that node.

    Raises
    ------
    ConfigError
        If the file is missing, does not parse, or has no ``ros__parameters`` block.

    """
    try:
        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream)
    except FileNotFoundError:
        raise ConfigError('--config', 'must name an existing file', path) from None
    except OSError as error:
        raise ConfigError('--config', f'must be readable ({error.strerror})', path) from None
    except yaml.YAMLError as error:
        mark = getattr(error, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark is not None else ''
        raise ConfigError('--config', f'must be valid YAML ({error.__class__.__name__}{where})',
                          path) from None
    if not isinstance(document, Mapping):
        raise ConfigError('--config', "must hold a '/**: ros__parameters:' block", path)
    flat: Dict[str, Any] = {}
    wanted = ['/**'] + ([node_name, '/' + node_name] if node_name else [])
    found = False
    for block_name in wanted:
        block = document.get(block_name)
        if block is None:
            continue
        if not isinstance(block, Mapping) or not isinstance(block.get('ros__parameters'),
                                                            Mapping):
            raise ConfigError(block_name, "must hold a 'ros__parameters:' mapping", path)
        flat.update(flatten(block['ros__parameters']))
        found = True
    if not found:
        raise ConfigError('--config', "must hold a '/**: ros__parameters:' block", path)
    return flat
