"""One error type and one reader for every config, mission and scenario file.

Every file the project reads (controller ``configs/*.yaml``, daemon ``configs/daemon/``, missions,
scenarios, the mock's ``configs/mock/``, trajectory specs inside missions and scenarios) goes
through :class:`Reader`, and every rejection is a :class:`ConfigError` that names the file, the
key path (``legs[1].trajectory.radius_m``), the value found and what is allowed::

    configs/daemon/sitl.yaml: loop.rate_hz = 400: allowed range [20, 250]

Settings are declared once, as a spec (:class:`Num`, :class:`Choice`, ...) on their dataclass
field (:func:`setting`; :func:`spec_of` reads it back for a consumer, :meth:`Reader.fields` a
whole section). :func:`load_yaml` refuses a key given twice (``companion.yaml_keys``).

Wording: the text after ``key = value:`` keeps each file family's phrasing (tests pin it):
:data:`ALLOWED` (controller and daemon files), :data:`FILE` (missions, scenarios, trajectories: a
missing key is ``required``), :data:`MOCK` (``sitl_mock``: ``must be a number in [lo, hi]``).
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping

_TEXT = object()


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong type, or outside its allowed range.

    ``ConfigError(key, value, allowed, source)``: ``"{source}: {key} = {value!r}: allowed {allowed}"``;
    ``rule=`` instead of ``allowed``: the text after the colon as given;
    ``text=``: the whole message after ``source:`` (several values); ``ConfigError("message")``: free text (a CLI flag).
    Attributes: ``key``, ``value``, ``rule`` (the text after ``key = value:``), ``source``.
    """

    def __init__(self, key: str, value: Any = _TEXT, allowed: str | None = None, source: str | None = None, *,
                 rule: str | None = None, text: str | None = None):
        if value is _TEXT and allowed is None and rule is None and text is None:
            key, value, text = "", None, key
        self.key, self.value, self.source, self.text = key, value, source, text
        self.rule = rule if rule is not None else f"allowed {allowed}" if allowed is not None else ""
        super().__init__(self.message())

    @property
    def allowed(self) -> str:
        """The rule without its leading ``allowed`` (what the old controller error carried)."""
        return self.rule.removeprefix("allowed ")

    def message(self) -> str:
        body = self.text if self.text is not None else f"{self.key} = {self.value!r}: {self.rule}"
        return f"{self.source}: {body}" if self.source else body

    def at(self, source: str | None) -> "ConfigError":
        """This error naming ``source`` (unchanged when it already names a file)."""
        if not source or self.source:
            return self
        return ConfigError(self.key, self.value, source=source, rule=self.rule, text=self.text)


# ----------------------------------------------------------------------------- wording
@dataclass(frozen=True)
class Wording:
    """How one file family phrases its rules (see the module docstring)."""

    missing: str = "allowed a value (the key is required)"
    must_be: bool = False  # "must be a number in [lo, hi]" instead of "allowed range [lo, hi]"

    @property
    def verb(self) -> str:
        return "must be" if self.must_be else "allowed"

    def range(self, range_text: str, integer: bool) -> str:
        """Out of range: ``allowed range [lo, hi]`` / ``must be a number in [lo, hi]``."""
        if self.must_be:
            return f"must be {'an integer' if integer else 'a number'} in {range_text}"
        return f"allowed {'an integer in' if integer else 'range'} {range_text}"

    def number(self, range_text: str, integer: bool, explicit: str | None) -> str:
        """Not a (finite) number or not an integer."""
        if self.must_be or integer:
            return self.range(range_text, integer)
        where = f" ({explicit})" if explicit else "" if range_text == "(-inf, inf)" else f" in {range_text}"
        return "allowed a finite number" + where

    def unknown(self, path: str, value: Any, known: Iterable[str]) -> ConfigError:
        known = sorted(str(k) for k in known)
        if self.must_be:
            return ConfigError(path, value, text=f"unknown key {path!r} (known: {known})")
        return ConfigError(path, value, rule=f"allowed a known key ({', '.join(known)}); unknown key {path!r}")

    def mapping(self, path: str, value: Any) -> ConfigError:
        if self.must_be:
            return ConfigError(path, value, text=f"{path or 'the file'} must be a mapping, got {type(value).__name__}")
        return ConfigError(path or "<top>", value, rule="allowed a mapping")


ALLOWED = Wording()
FILE = Wording(missing="required")
MOCK = Wording(missing="required", must_be=True)


# ----------------------------------------------------------------------------- specs
def _bound(x: float | None, lo: bool) -> str:
    return ("-inf" if lo else "inf") if x is None else str(x)


@dataclass(frozen=True)
class Num:
    """A finite number in ``[lo, hi]`` (``lo_open`` / ``hi_open``: strict; ``None``: unbounded).
    ``integer``: an int. ``allowed``: the rule's text when the range alone does not say it
    (``1 < r2 < r1 < 2``). ``nullable``: null allowed (-> None). ``unit``, ``doc``: what it is (help)."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False
    allowed: str | None = None
    unit: str = ""
    doc: str = ""
    nullable: bool = False

    def range_text(self) -> str:
        left = "(" if self.lo_open or self.lo is None else "["
        right = ")" if self.hi_open or self.hi is None else "]"
        return f"{left}{_bound(self.lo, True)}, {_bound(self.hi, False)}{right}"

    def contains(self, x: float) -> bool:
        lo_ok = self.lo is None or (x > self.lo if self.lo_open else x >= self.lo)
        hi_ok = self.hi is None or (x < self.hi if self.hi_open else x <= self.hi)
        return lo_ok and hi_ok

    def check(self, key: str, value: Any, wording: Wording = ALLOWED) -> float | int:
        """``value`` as a float (an int when ``integer``), or a ConfigError naming ``key``."""
        if value is None and self.nullable:
            return None
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        if self.integer and number and isinstance(value, float) and value.is_integer() and wording.must_be:
            value = int(value)  # the mock's configs accept 14660.0 as a port
        null = " or null" if self.nullable else ""
        if not number or not math.isfinite(value) or (self.integer and not isinstance(value, int)):
            raise ConfigError(key, value, rule=wording.number(self.range_text(), self.integer, self.allowed) + null)
        if not self.contains(value):
            rule = f"allowed {self.allowed}" if self.allowed and not wording.must_be else \
                wording.range(self.range_text(), self.integer)
            raise ConfigError(key, value, rule=rule + null)
        return int(value) if self.integer else float(value)

    def between(self, lo: float | None = None, hi: float | None = None, **kw) -> "Num":
        """This spec with other bounds (one that depends on another value: ``inner_hz <= rate_hz``)."""
        return dataclasses.replace(self, lo=self.lo if lo is None else lo, hi=self.hi if hi is None else hi, **kw)


POSITIVE = Num(0.0, None, lo_open=True, allowed="> 0")


@dataclass(frozen=True)
class Choice:
    """One of ``choices``."""

    choices: tuple[str, ...]
    doc: str = ""

    def check(self, key: str, value: Any, wording: Wording = ALLOWED) -> str:
        if value not in self.choices:
            raise ConfigError(key, value, rule="allowed values: one of " + ", ".join(self.choices))
        return value


@dataclass(frozen=True)
class Flag:
    """``true`` or ``false``; ``loose``: also 0 / 1 (the mock's old files), never ``bool("no")``."""

    loose: bool = False
    doc: str = ""

    def check(self, key: str, value: Any, wording: Wording = ALLOWED) -> bool:
        if self.loose and isinstance(value, int) and value in (0, 1):
            return bool(value)  # the mock's old files wrote 0 / 1; any other value ("no", 2) is refused
        if not isinstance(value, bool):
            raise ConfigError(key, value, rule=f"{wording.verb} true or false")
        return value


@dataclass(frozen=True)
class Text:
    """A string; ``nonempty``: not ``""``; ``nullable``: null allowed (-> None); ``check_fn(value)``
    raises ValueError("...: what is allowed") for a format (a URL)."""

    nonempty: bool = True
    nullable: bool = False
    loose: bool = False  # any value, read with str() (the mock's old files)
    check_fn: Callable[[str], Any] | None = None
    doc: str = ""

    def check(self, key: str, value: Any, wording: Wording = ALLOWED) -> str | None:
        if value is None and self.nullable:
            return None
        if self.loose:
            return str(value if value is not None else "")
        if not isinstance(value, str) or (self.nonempty and not value):
            what = "a non-empty string" if self.nonempty else "a string"
            raise ConfigError(key, value, rule=f"{wording.verb} {what}" + (" or null" if self.nullable else ""))
        if self.check_fn is not None:
            try:
                self.check_fn(value)
            except ValueError as exc:
                why = str(exc).split(": ", 1)[-1]  # without the checker's own "key 'value': " prefix
                raise ConfigError(key, value, rule="allowed " + why[9:] if why.startswith("expected ") else why) from None
        return value


@dataclass(frozen=True)
class Vec:
    """``n`` numbers, each checked by ``item`` (a bare number is broadcast when ``broadcast``)."""

    item: Num = Num()
    n: int = 3
    broadcast: bool = False
    doc: str = ""

    def check(self, key: str, value: Any, wording: Wording = ALLOWED) -> tuple:
        if self.broadcast and isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value] * self.n
        if not isinstance(value, (list, tuple)) or len(value) != self.n:
            words = {3: "three"}.get(self.n, str(self.n))
            bounded = self.item.lo is not None or self.item.hi is not None
            rule = (f"{wording.verb} a number or a list of {self.n} numbers" if self.broadcast else
                    f"{wording.verb} a list of {words} numbers" + (f" in {self.item.range_text()}" if bounded else ""))
            raise ConfigError(key, value, rule=rule)
        return tuple(self.item.check(f"{key}[{i}]", x, wording) for i, x in enumerate(value))


def sym(bound: float, **kw) -> Num:
    """A number in ``[-bound, bound]``."""
    return Num(-bound, bound, **kw)


# ----------------------------------------------------------------------------- declarations
REQUIRED: Any = dataclasses.MISSING


def setting(spec, default: Any = REQUIRED, *, key: str | None = None) -> Any:
    """A dataclass field declaring one setting: its ``default`` (``REQUIRED``: none), its ``spec``
    and, when it differs from the field's name, its ``key`` in the file (``"udp.port"``)."""
    if isinstance(default, (list, dict, set)):
        raise TypeError("a setting's default must be immutable (a tuple, not a list)")
    return dataclasses.field(default=default, metadata={"spec": spec, "key": key})


def spec_of(cls: type, name: str):
    """The spec declared for field ``name`` of dataclass ``cls`` (by :func:`setting`)."""
    for f in dataclasses.fields(cls):
        if f.name == name and "spec" in f.metadata:
            return f.metadata["spec"]
    raise KeyError(f"{cls.__name__}.{name} is not a declared setting")


def default_of(cls: type, name: str) -> Any:
    """The default of field ``name`` of dataclass ``cls`` (``REQUIRED`` when it has none)."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                return f.default
            if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
                return f.default_factory()  # type: ignore[misc]
            return REQUIRED
    raise KeyError(f"{cls.__name__} has no field {name}")


def settings_of(cls: type) -> list[dataclasses.Field]:
    """The fields of ``cls`` declared with :func:`setting`."""
    return [f for f in dataclasses.fields(cls) if "spec" in f.metadata]


# ----------------------------------------------------------------------------- reader
class Reader:
    """Reads one mapping of a file, remembering the key path for error messages.

    Every read marks its key used; :meth:`done` refuses the keys nobody read (a typo must not
    silently disable a failsafe). ``None`` data reads as an empty mapping (an empty section).
    """

    def __init__(self, data: Any, source: str | None = None, where: str = "", wording: Wording = ALLOWED):
        data = {} if data is None else data
        if not isinstance(data, Mapping):
            raise wording.mapping(where, data).at(source)
        self.data, self.source, self.where, self.wording = data, source, where, wording
        self.used: set[str] = set()
        self._subs: dict[str, Reader] = {}

    # -- paths and errors
    def path(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else str(key)

    def fail(self, key: str, value: Any, rule: str) -> ConfigError:
        """An error at ``key`` of this mapping (``rule``: the text after ``key = value:``)."""
        return ConfigError(self.path(key), value, source=self.source, rule=rule)

    # -- reads
    def has(self, key: str) -> bool:
        return self.data.get(key) is not None

    def raw(self, key: str, default: Any = REQUIRED) -> Any:
        """The value as it is; a missing key without a default is an error."""
        self.used.add(key)
        if key in self.data:
            return self.data[key]
        if default is REQUIRED:
            raise self.fail(key, None, self.wording.missing)
        return default

    def get(self, key: str, spec, default: Any = REQUIRED) -> Any:
        """``key`` checked by ``spec`` (:class:`Num`, :class:`Choice`, ...). Missing: ``default``
        (``REQUIRED``: an error; ``None``: an optional setting, unset or ``null`` -> None)."""
        value = self.raw(key, default)
        if value is None and default is None:
            return None
        if value is None and default is REQUIRED:
            raise self.fail(key, None, self.wording.missing)
        return self.check(key, spec, value)

    def check(self, key: str, spec, value: Any) -> Any:
        """``value`` checked by ``spec``, an error naming ``key`` of this mapping (``key`` may carry
        an index: ``hover_thrust_range[0]``)."""
        try:
            return spec.check(self.path(key), value, self.wording)
        except ConfigError as exc:
            raise exc.at(self.source) from None

    def opt(self, key: str, spec) -> Any:
        """``key`` checked by ``spec``, or None when missing or null."""
        self.used.add(key)
        return None if self.data.get(key) is None else self.get(key, spec)

    def sub(self, key: str) -> "Reader":
        """The mapping at ``key`` (missing or null: empty); the same Reader each time, checked by
        this one's :meth:`done`."""
        if key not in self._subs:
            self._subs[key] = Reader(self.raw(key, None), self.source, self.path(key), self.wording)
        return self._subs[key]

    def items(self, key: str) -> list["Reader"]:
        """The list of mappings at ``key`` (missing or null: empty)."""
        v = self.raw(key, None)
        if v is None:
            return []
        if not isinstance(v, list):
            raise self.fail(key, v, f"{self.wording.verb} a list")
        return [Reader(item, self.source, f"{self.path(key)}[{i}]", self.wording) for i, item in enumerate(v)]

    def fields(self, cls: type, **given: Any) -> dict[str, Any]:
        """Read every setting of dataclass ``cls`` (declared with :func:`setting`), its key in this
        mapping its ``key`` or its name; a dotted ``key`` reads a sub-mapping (``udp.port``).
        ``given``: values decided elsewhere (not read). Returns ``{field: value}``."""
        out: dict[str, Any] = {}
        for f in settings_of(cls):
            if f.name in given:
                continue
            *head, leaf = (f.metadata["key"] or f.name).split(".")
            r = self
            for part in head:
                r = r.sub(part)
            default = f.default if f.default is not dataclasses.MISSING else REQUIRED
            out[f.name] = r.get(leaf, f.metadata["spec"], default)
        out.update(given)
        return out

    def read(self, cls: type, **given: Any) -> Any:
        """``cls(**self.fields(cls, **given))``; then :meth:`done`."""
        obj = cls(**self.fields(cls, **given))
        self.done()
        return obj

    def unknown(self) -> list[str]:
        """The keys nobody read, sorted."""
        return sorted(str(k) for k in set(self.data) - self.used)

    def done(self) -> None:
        """Refuse a key nobody read (a typo), naming it and the known ones; here and in every
        sub-mapping read through :meth:`sub`."""
        extra = self.unknown()
        if extra:
            raise self.wording.unknown(self.path(extra[0]), self.data[extra[0]], self.used).at(self.source)
        for sub in self._subs.values():
            sub.done()


# ----------------------------------------------------------------------------- files
def load_yaml(path: str | pathlib.Path) -> Any:
    """Parse a YAML file; an unreadable file or a syntax error is a ConfigError naming the file
    (and the line)."""
    import yaml  # noqa: PLC0415 (only the loaders need it)
    from companion.yaml_keys import DuplicateKey, UniqueKeyLoader  # noqa: PLC0415

    path = pathlib.Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError("<file>", str(path), source=str(path),
                          text=f"cannot read the file: allowed a readable file ({exc.strerror})") from None
    try:
        return yaml.load(text, Loader=UniqueKeyLoader)  # noqa: S506 (a SafeLoader subclass)
    except DuplicateKey as exc:
        raise ConfigError(exc.key, exc.where, source=str(path), text=f"{exc}: allowed each key once") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark else "somewhere"
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError("<yaml>", where, source=str(path), text=f"not valid YAML ({where}: {problem})") from None


def find_file(path: str | pathlib.Path, directory: pathlib.Path, what: str) -> pathlib.Path:
    """``path``, or ``directory/<name>.yaml`` for a bare name; a missing file is a ConfigError."""
    p = pathlib.Path(path)
    if not p.exists() and not p.suffix:
        p = directory / f"{p.name}.yaml"
    if not p.exists():
        raise ConfigError(f"{what} file {str(path)!r} not found")
    return p


def read_file(path: str | pathlib.Path, parse: Callable[[Any, str], Any]) -> Any:
    """``parse(data, source)`` of a YAML file; every ConfigError names the file."""
    source = str(path)
    try:
        return parse(load_yaml(path), source)
    except ConfigError as exc:
        raise exc.at(source) from None


def set_dotted(raw: Any, overrides: Mapping[str, Any] | None) -> Any:
    """``raw`` (a mapping) with dotted keys replaced (``{"link.url": ...}``), the CLI's
    ``--set KEY=VALUE``; the intermediate mappings are copied, never mutated."""
    if not overrides:
        return raw
    raw = dict(raw or {})
    for dotted, value in overrides.items():
        node = raw
        parts = dotted.split(".")
        for p in parts[:-1]:
            child = node.get(p)
            child = dict(child) if isinstance(child, Mapping) else {}
            node[p] = child
            node = child
        node[parts[-1]] = value
    return raw
