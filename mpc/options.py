"""Controller options as frozen dataclasses: one field per option, one line of help each, checked once.

A controller declares its options as a subclass of :class:`Options`::

    @dataclass(frozen=True)
    class ConvexOptions(Options):
        sqp_iters: int = option(1, "QPs per step: 1 is a real-time iteration, more iterate to convergence", minimum=1)
        backend: str = option("osqp", "'osqp', or a qpsolvers solver name")

and builds them with ``ConvexOptions.build(owner, mapping)``, which refuses unknown
names, converts text (``--opt sqp_iters=3`` arrives as ``"3"`` or ``3``) to the field's
type, checks ``minimum``/``maximum``/``choices`` and raises :class:`~mpc.errors.OptionError`
naming the option: ``"osqp: sqp_iters: must be >= 1, got 0"``.

**Groups.**  Options that serve one concern (candidate plans, chance constraints, the terminal
value, the QP solver's settings, the step budget, ...) are declared together in a class of their
own, whose ``GROUP`` names the concern; a controller's options class inherits the groups it has
(a dataclass's fields are the union of its bases'), so every option keeps one flat name
(``--opt risk=0.01``, ``osqp[candidates=true]``) and one meaning wherever it appears, and
``mpc-track solvers --options NAME`` lists them by group (:meth:`Options.help`).

**Checks across fields** go in :meth:`Options.validate` (each group's calls ``super().validate()``),
which runs whenever options are built: a value out of its combination raises ``OptionError``, and so
does an option set away from its default where it has no effect (``skirt`` without candidate plans,
``margin_floor`` with the chance constraints off: :meth:`Options.inert`).

**Renamed options** stay readable for one release: ``ALIASES`` maps an old name to the new one, and
building with the old name warns (``DeprecationWarning``).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, TypeVar

from .errors import OptionError

_O = TypeVar("_O", bound="Options")
_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")


def option(
    default: Any,
    doc: str,
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    choices: tuple[Any, ...] | None = None,
    exclusive: bool | str = False,
) -> Any:
    """A dataclass field with its one line of help and its bounds (``exclusive``: strict bounds, both with
    True, one with ``"minimum"`` or ``"maximum"``)."""
    meta = {"doc": doc, "minimum": minimum, "maximum": maximum, "choices": choices, "exclusive": exclusive}
    return dataclasses.field(default=default, metadata=meta)


@dataclass(frozen=True)
class Options:
    """Base of every controller's options (see the module docstring)."""

    #: the concern the fields this class declares serve (``mpc-track solvers --options`` groups by it)
    GROUP: ClassVar[str] = "general"
    #: old option names still read, for one release: ``{old: new}``
    ALIASES: ClassVar[dict[str, str]] = {}

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # bounds and choices, however the options were made
            value = getattr(self, f.name)
            if value is not None:
                _within(f.name, f, value)
        self.validate()

    def validate(self) -> None:  # noqa: B027 - a hook: a group with cross-field checks overrides it
        """Checks across fields (raise :class:`~mpc.errors.OptionError`); a group's override calls
        ``super().validate()``."""

    def inert(self, names: str | tuple[str, ...], unless: bool, why: str, fix: str) -> None:
        """Refuse each option of ``names`` set away from its default where it does nothing (``unless`` False):
        ``"skirt: has no effect without candidate plans; drop it or set candidates=true"``."""
        if unless:
            return
        for name in (names,) if isinstance(names, str) else names:
            if getattr(self, name) != _default(type(self), name):
                raise OptionError(f"{name}: has no effect {why}; drop it or {fix}")

    @classmethod
    def build(cls: type[_O], owner: str, values: Mapping[str, Any] | None = None) -> _O:
        """The options ``values`` (names as the fields'; ``-`` read as ``_``) over the defaults."""
        values = {str(k).replace("-", "_"): v for k, v in (values or {}).items()}
        aliases = cls.all_aliases()
        for old in [k for k in values if k in aliases]:
            new = aliases[old]
            if new in values:
                raise OptionError(f"{owner}: {old} and {new} name the same option; give {new} only")
            warnings.warn(f"{owner}: option {old} is now {new}", DeprecationWarning, stacklevel=2)
            values[new] = values.pop(old)
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(values) - set(names))
        if unknown:
            raise OptionError(f"{owner}: unknown option(s) {', '.join(unknown)}; known: {', '.join(names) or 'none'}")
        hints = typing.get_type_hints(cls)
        converted = {}
        for f in dataclasses.fields(cls):
            if f.name in values:
                converted[f.name] = _check(owner, f, hints[f.name], values[f.name])
        try:
            return cls(**converted)
        except OptionError as exc:
            msg = str(exc)
            raise OptionError(msg if msg.startswith(f"{owner}:") else f"{owner}: {msg}") from None

    @classmethod
    def all_aliases(cls) -> dict[str, str]:
        """Every old name this class (with its groups) still reads."""
        out: dict[str, str] = {}
        for base in reversed(cls.__mro__):
            out.update(getattr(base, "ALIASES", {}) if "ALIASES" in vars(base) else {})
        return out

    @classmethod
    def help(cls) -> list[tuple[str, Any, str]]:
        """``(name, default, one line of help)`` for every option."""
        return [(f.name, f.default, f.metadata.get("doc", "")) for f in dataclasses.fields(cls)]

    @classmethod
    def groups(cls) -> dict[str, list[tuple[str, Any, str]]]:
        """:meth:`help`'s rows by group, in the order the groups first appear."""
        out: dict[str, list[tuple[str, Any, str]]] = {cls.GROUP: []}  # the class's own group first
        for row in cls.help():
            out.setdefault(cls.group_of(row[0]), []).append(row)
        return {group: rows for group, rows in out.items() if rows}

    @classmethod
    def group_of(cls, name: str) -> str:
        """The ``GROUP`` of the class that first declares field ``name`` (its most basic declarer)."""
        for base in reversed(cls.__mro__):
            if name in vars(base).get("__annotations__", {}):
                return str(vars(base).get("GROUP", getattr(base, "GROUP", "general")))
        return cls.GROUP

    def replace(self: _O, **changes: Any) -> _O:
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


def _default(cls: type, name: str) -> Any:
    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    return f.default


def _check(owner: str, f: dataclasses.Field, hint: Any, value: Any) -> Any:
    """``value`` converted to the field's type and checked against its bounds."""
    where = f"{owner}: {f.name}"
    if value is None and _allows_none(hint):
        return None
    v = _convert(where, _strip_none(hint), value)
    _within(where, f, v, value)
    return v


def _within(where: str, f: dataclasses.Field, v: Any, value: Any = None) -> None:
    """Refuse ``v`` outside field ``f``'s choices or bounds (``value``: as the user wrote it, for the message)."""
    value = v if value is None else value
    meta = f.metadata
    choices = meta.get("choices")
    if choices is not None and v not in choices:
        raise OptionError(f"{where}: must be one of {', '.join(map(str, choices))}, got {value!r}")
    lo, hi, strict = meta.get("minimum"), meta.get("maximum"), meta.get("exclusive", False)
    lo_strict, hi_strict = strict in (True, "minimum"), strict in (True, "maximum")
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        if lo is not None and (v <= lo if lo_strict else v < lo):
            raise OptionError(f"{where}: must be {'>' if lo_strict else '>='} {lo:g}, got {v:g}")
        if hi is not None and (v >= hi if hi_strict else v > hi):
            raise OptionError(f"{where}: must be {'<' if hi_strict else '<='} {hi:g}, got {v:g}")


def _allows_none(hint: Any) -> bool:
    return hint is type(None) or (_is_union(hint) and type(None) in typing.get_args(hint))


def _is_union(hint: Any) -> bool:
    return typing.get_origin(hint) in (typing.Union, types.UnionType)


def _strip_none(hint: Any) -> Any:
    if _is_union(hint):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return args[0] if len(args) == 1 else Any
    return hint


def _convert(where: str, hint: Any, value: Any) -> Any:
    if typing.get_origin(hint) is Literal:
        allowed = typing.get_args(hint)
        if value not in allowed:
            raise OptionError(f"{where}: must be one of {', '.join(map(str, allowed))}, got {value!r}")
        return value
    if hint is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.strip().lower() in _TRUE + _FALSE:
            return value.strip().lower() in _TRUE
        if isinstance(value, int) and value in (0, 1):
            return bool(value)
        raise OptionError(f"{where}: must be true or false, got {value!r}")
    if hint is int:
        number = _number(where, value, "an integer")
        if not float(number).is_integer():
            raise OptionError(f"{where}: must be an integer, got {value!r}")
        return int(number)
    if hint is float:
        number = float(_number(where, value, "a number"))
        if math.isnan(number):
            raise OptionError(f"{where}: must be a number, got nan")
        return number
    if hint is str:
        if not isinstance(value, str):
            raise OptionError(f"{where}: must be text, got {value!r}")
        return value
    return value


def _number(where: str, value: Any, what: str) -> float | int:
    if isinstance(value, bool):
        raise OptionError(f"{where}: must be {what}, got {value!r}")
    if isinstance(value, (int, float)):
        return value
    if hasattr(value, "item") and not isinstance(value, str):  # numpy scalars
        return _number(where, value.item(), what)
    if isinstance(value, str):
        try:
            return int(value)
        except ValueError:
            try:
                return float(value)
            except ValueError:
                pass
    raise OptionError(f"{where}: must be {what}, got {value!r}")
