"""Controller options as frozen dataclasses: one field per option, one line of help each, checked once.

A controller declares its options as a subclass of :class:`Options`::

    @dataclass(frozen=True)
    class ConvexOptions(Options):
        sqp_iters: int = option(1, "QPs per step: 1 is a real-time iteration, more iterate to convergence", minimum=1)
        backend: str = option("osqp", "'osqp', or a qpsolvers solver name")

and builds them with ``ConvexOptions.build(owner, mapping)``, which refuses unknown
names, converts text (``--opt sqp_iters=3`` arrives as ``"3"`` or ``3``) to the field's
type, checks ``minimum``/``maximum``/``choices`` and raises :class:`~mpc.errors.OptionError`
naming the option: ``"osqp: sqp_iters: must be >= 1, got 0"``.  Checks that involve
several fields go in the subclass's ``__post_init__`` (raise ``OptionError`` there).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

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
    exclusive: bool = False,
) -> Any:
    """A dataclass field with its one line of help and its bounds (``exclusive``: strict bounds)."""
    meta = {"doc": doc, "minimum": minimum, "maximum": maximum, "choices": choices, "exclusive": exclusive}
    return dataclasses.field(default=default, metadata=meta)


@dataclass(frozen=True)
class Options:
    """Base of every controller's options (see the module docstring)."""

    @classmethod
    def build(cls: type[_O], owner: str, values: Mapping[str, Any] | None = None) -> _O:
        """The options ``values`` (names as the fields'; ``-`` read as ``_``) over the defaults."""
        values = {str(k).replace("-", "_"): v for k, v in (values or {}).items()}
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
    def help(cls) -> list[tuple[str, Any, str]]:
        """``(name, default, one line of help)`` for every option."""
        return [(f.name, f.default, f.metadata.get("doc", "")) for f in dataclasses.fields(cls)]

    def replace(self: _O, **changes: Any) -> _O:
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


def _check(owner: str, f: dataclasses.Field, hint: Any, value: Any) -> Any:
    """``value`` converted to the field's type and checked against its bounds."""
    where = f"{owner}: {f.name}"
    if value is None and _allows_none(hint):
        return None
    v = _convert(where, _strip_none(hint), value)
    meta = f.metadata
    choices = meta.get("choices")
    if choices is not None and v not in choices:
        raise OptionError(f"{where}: must be one of {', '.join(map(str, choices))}, got {value!r}")
    lo, hi, strict = meta.get("minimum"), meta.get("maximum"), meta.get("exclusive", False)
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        if lo is not None and (v <= lo if strict else v < lo):
            raise OptionError(f"{where}: must be {'>' if strict else '>='} {lo:g}, got {v:g}")
        if hi is not None and (v >= hi if strict else v > hi):
            raise OptionError(f"{where}: must be {'<' if strict else '<='} {hi:g}, got {v:g}")
    return v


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
