"""The machinery of the study's settings (`flexarm_drake.study.settings`): a table is a
frozen `SettingsTable` dataclass whose fields' annotations are their types (``float``,
``int``, ``bool``, ``str``, ``Literal`` words, ``tuple[X, ...]`` for a list, a union, a
nested table) and whose `Limits` hold range, unit and list length. An instance is
checked however it is made, with errors that name ``table.key``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, ClassVar, Literal, TypeVar


@dataclasses.dataclass(frozen=True)
class Limits:
    """What a key accepts besides its type: the range of its numbers (``low_open`` /
    ``high_open`` exclude the ends), their unit, and the length of a list (exactly
    ``length`` entries when given, else at least ``min_length``)."""

    low: float | None = None
    high: float | None = None
    _: dataclasses.KW_ONLY
    low_open: bool = False
    high_open: bool = False
    unit: str = ""
    length: int | None = None
    min_length: int = 0


_UNIONS = (typing.Union, types.UnionType)


def _format(number: float, integer: bool) -> str:
    return str(int(number)) if integer else f"{number:g}"


def describe(kind: Any, limits: Limits) -> str:
    """The values of type ``kind`` within ``limits``, in words."""
    origin = typing.get_origin(kind)
    if origin in _UNIONS:
        return ", or ".join(describe(option, limits) for option in typing.get_args(kind))
    if origin is tuple:
        count = limits.length or f"at least {limits.min_length}"
        return f"a list of {count} entries, each {describe(typing.get_args(kind)[0], limits)}"
    if origin is Literal:
        return "one of " + ", ".join(f'"{word}"' for word in typing.get_args(kind))
    if kind is bool:
        return "true or false"
    if kind is str:
        return "a string"
    integer = kind is int
    text = "an integer" if integer else "a number"
    unit = f" {limits.unit}" if limits.unit else ""
    low, high = limits.low, limits.high
    if low is not None and high is not None:
        left, right = "(" if limits.low_open else "[", ")" if limits.high_open else "]"
        text += f" in {left}{_format(low, integer)}, {_format(high, integer)}{right}{unit}"
    elif low is not None:
        text += f" {'>' if limits.low_open else '>='} {_format(low, integer)}{unit}"
    return text


def check(kind: Any, limits: Limits, name: str, value: Any) -> Any:
    """``value`` as a JSON value if it is of type ``kind`` within ``limits`` (an integer
    for a float becomes a float, a tuple a list); else ValueError naming ``name``."""
    origin = typing.get_origin(kind)
    wrong = ValueError(f"{name} must be {describe(kind, limits)}; got {value!r}")
    if origin in _UNIONS:
        for option in typing.get_args(kind):
            with contextlib.suppress(ValueError):
                return check(option, limits, name, value)
        raise wrong
    if origin is tuple:
        count = len(value) if isinstance(value, (list, tuple)) else -1
        if count < limits.min_length or limits.length not in (None, count):
            raise wrong
        item = typing.get_args(kind)[0]
        return [check(item, limits, f"{name}[{i}]", entry) for i, entry in enumerate(value)]
    if origin is Literal:
        if not isinstance(value, str) or value not in typing.get_args(kind):
            raise wrong
        return value
    if kind in (bool, str):
        if not isinstance(value, kind):
            raise wrong
        return value
    if isinstance(value, bool) or not isinstance(value, int if kind is int else (int, float)):
        raise wrong
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite; got {value!r}")
    low, high = limits.low, limits.high
    if low is not None and (value <= low if limits.low_open else value < low):
        raise wrong
    if high is not None and (value >= high if limits.high_open else value > high):
        raise wrong
    return kind(value)


def setting(default: Any, limits: Limits = Limits()) -> Any:
    """A dataclass field: its ``default`` (a tuple for a list) and its `Limits`
    (``metadata["limits"]``). What a key means is said in ``default_study.toml``."""
    return dataclasses.field(default=default, metadata={"limits": limits})


@dataclasses.dataclass(frozen=True)
class Setting:
    """What one key accepts: its type (the field's annotation) and its `Limits`."""

    kind: object
    limits: Limits

    def describe(self) -> str:
        return describe(self.kind, self.limits)

    def check(self, name: str, value: Any) -> Any:
        return check(self.kind, self.limits, name, value)


def _is_table(kind: Any) -> bool:
    return isinstance(kind, type) and issubclass(kind, SettingsTable)


_Table = TypeVar("_Table", bound="SettingsTable")


class SettingsTable:
    """What every table's dataclass offers; the subclasses declare the fields."""

    TABLE: ClassVar[str] = ""  # the ``table`` of ``table.key`` ("task4")
    # Keys of older configurations: {key: where it went}, the error's advice.
    RETIRED: ClassVar[dict[str, str]] = {}
    # Declared for the type checker: every subclass is a dataclass.
    __dataclass_fields__: ClassVar[dict[str, dataclasses.Field[Any]]]

    # A classmethod: mypy refuses a class as the argument of a cached function (a bug).
    @classmethod
    @functools.cache
    def _kinds(cls) -> dict[str, Any]:
        hints = typing.get_type_hints(cls)
        return {field.name: hints[field.name] for field in dataclasses.fields(cls)}

    def __post_init__(self) -> None:
        self._validate(self.TABLE)

    def _validate(self, table: str) -> None:
        for field in dataclasses.fields(self):
            name, kind, value = field.name, self._kinds()[field.name], getattr(self, field.name)
            if _is_table(kind):
                value = kind.from_mapping(value, table=f"{table}.{name}")
            else:
                value = check(kind, field.metadata["limits"], f"{table}.{name}", value)
                value = tuple(value) if isinstance(value, list) else value
            object.__setattr__(self, name, value)
        self.check(table)

    def check(self, table: str) -> None:
        """The table's rules across its keys (ValueError naming ``table.key``); none here."""

    @classmethod
    def schema(cls) -> dict[str, Setting]:
        """{key: Setting} of the table's own keys (designs aside), in the file's order."""
        return {
            field.name: Setting(cls._kinds()[field.name], field.metadata["limits"])
            for field in dataclasses.fields(cls)
            if not _is_table(cls._kinds()[field.name])
        }

    @classmethod
    def designs(cls) -> tuple[str, ...]:
        """The shared designs the table holds its copy of ("tvlqr", "mpc")."""
        return tuple(name for name, kind in cls._kinds().items() if _is_table(kind))

    @classmethod
    def from_mapping(
        cls: type[_Table], values: object = None, *, table: str | None = None
    ) -> _Table:
        """The table's settings: the defaults overridden by ``values``.

        Parameters
        ----------
        values : mapping, instance of the class or None
            Overrides of any subset of the keys (a design's by a nested mapping,
            ``{"mpc": {"R": 1e-3}}``); an instance is returned as it is; None: defaults.
        table : str, optional
            The name errors give the table (default: ``TABLE``).

        Raises
        ------
        ValueError
            If ``values`` is not a mapping, names a key the table lacks (or an older
            key, with where it went) or holds a value its key refuses.
        """
        table = table or cls.TABLE
        if isinstance(values, cls):
            return values
        values = {} if values is None else values
        if not isinstance(values, Mapping):
            raise ValueError(f"{table} settings must be a mapping; got {type(values).__name__}")
        fields = {field.name: field for field in dataclasses.fields(cls)}
        for key in values:
            if key in cls.RETIRED and table == cls.TABLE:
                raise ValueError(f"{table}.{key} is no longer a key; {cls.RETIRED[key]}")
            if key not in fields:
                raise ValueError(f"unknown key {table}.{key}; [{table}] has {sorted(fields)}")
        settings = cls.__new__(cls)
        for name, field in fields.items():
            object.__setattr__(settings, name, values.get(name, field.default))
        settings._validate(table)
        return settings

    def as_dict(self) -> dict:
        """{key: value} in the file's order as JSON values (lists; a design a nested dict)."""
        values = {}
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, SettingsTable):
                value = value.as_dict()
            values[field.name] = list(value) if isinstance(value, tuple) else value
        return values


# What a task or `from_mapping` takes as settings: an instance, overrides or None.
SettingsLike = SettingsTable | Mapping[str, Any] | None
