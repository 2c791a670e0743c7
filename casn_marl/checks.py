"""Declarative validation: checks declared on dataclass fields, one function that runs them.

A field carries its check in its metadata:

```python
@dataclass
class Optim:
    lr: float = field(default=3e-4, metadata=check(Float(low=0, open_low=True)))
    epochs: int = field(default=2, metadata=check(Positive()))

    def check_rules(self, where: str) -> None:  # optional: rules between fields
        ...
```

:func:`validate` checks every field of an instance in declaration order (storing what a
check normalises, e.g. an int as a float), descends into fields that hold dataclasses
(prefixing their names: ``optim.lr``), then calls the instance's ``check_rules(where)``
(which raises its own errors, each beginning with ``where``). Every error names the dotted field: ``optim.lr: expected > 0, got -1``; the caller adds
the file (``trainers/ppo.toml: optim.lr: ...``).

A check is a callable ``(name, value) -> value`` that raises ``ValueError`` naming
``name``; the classes here word their errors as the trainer files and the world's
configuration always have.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields

import numpy as np

__all__ = [
    "ConfigError",
    "check",
    "validate",
    "is_int",
    "is_real",
    "Int",
    "Positive",
    "Float",
    "Real",
    "Count",
    "Bool",
    "OneOf",
    "Optional",
    "Apply",
    "Device",
    "check_device",
]

#: The metadata key a field's check is stored under.
CHECK = "casn_marl.check"


class ConfigError(ValueError):
    """A bad configuration value; the message names the file and the field."""


#: Each dataclass's ``(field name, check or None)``, in declaration order.
_RULES: dict[type, list] = {}


def check(rule: Callable) -> dict:
    """Field metadata declaring ``rule`` (``field(default=..., metadata=check(Int()))``)."""
    return {CHECK: rule}


def validate(obj, where: str = "", error: type[Exception] = ValueError) -> None:
    """Run the checks declared on ``obj``'s fields, then on its dataclass fields', then
    ``obj.check_rules(where)`` if it has one.

    Args:
        obj: a dataclass instance; checked values are stored back (normalised).
        where: prefix of every field name (``"env."`` for a nested table).
        error: the exception raised, with ``where`` + the check's message.
    """
    names = _RULES.get(type(obj))
    if names is None:
        names = _RULES[type(obj)] = [(f.name, f.metadata.get(CHECK)) for f in fields(obj)]
    for name, rule in names:
        if rule is not None:
            try:
                setattr(obj, name, rule(name, getattr(obj, name)))
            except ValueError as exc:
                raise error(f"{where}{exc}") from None
    for name, _ in names:
        value = getattr(obj, name)
        if hasattr(type(value), "__dataclass_fields__") and not isinstance(value, type):
            validate(value, f"{where}{name}.", error)
    rules = getattr(obj, "check_rules", None)
    if rules is not None:
        rules(where)  # raises ``error`` itself, naming ``where`` + the field


# -- predicates -----------------------------------------------------------------------------
def is_int(value, numpy: bool = False) -> bool:
    """An integer, not a bool (with ``numpy``, numpy integers too)."""
    if numpy:
        return isinstance(value, numbers.Integral) and not isinstance(value, bool | np.bool_)
    return isinstance(value, int) and not isinstance(value, bool)


def is_real(value, numpy: bool = False) -> bool:
    """A finite real number, not a bool (with ``numpy``, numpy numbers too)."""
    if numpy:
        kind = isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)
    else:
        kind = isinstance(value, int | float) and not isinstance(value, bool)
    try:
        return kind and math.isfinite(value)
    except OverflowError:  # an int past any float (10**400): no finite float holds it
        return False


# -- the checks (the trainer files' wording) ---------------------------------------------------
@dataclass(frozen=True)
class Int:
    """An integer in ``[low, high]`` (either bound optional)."""

    low: int | None = None
    high: int | None = None

    def __call__(self, name: str, value):
        if not is_int(value):
            raise ValueError(f"{name}: expected an integer, got {value!r}")
        if (self.low is not None and value < self.low) or (
            self.high is not None and value > self.high
        ):
            raise ValueError(f"{name}: expected {self.low} <= {name} <= {self.high}, got {value!r}")
        return value


@dataclass(frozen=True)
class Positive:
    """An integer >= 1 (and ``<= high`` if given)."""

    high: int | None = None

    def __call__(self, name: str, value):
        if not is_int(value) or value < 1:
            raise ValueError(f"{name}: expected a positive integer, got {value!r}")
        if self.high is not None and value > self.high:
            raise ValueError(f"{name}: expected a positive integer <= {self.high}, got {value!r}")
        return value


@dataclass(frozen=True)
class Float:
    """A finite number ``>= low`` (``> low`` with ``open_low``) and ``<= high``, stored as
    a float."""

    low: float | None = None
    high: float | None = None
    open_low: bool = False

    def __call__(self, name: str, value):
        if not is_real(value):
            raise ValueError(f"{name}: expected a finite number, got {value!r}")
        low = self.low
        if low is not None and (value < low or (self.open_low and value == low)):
            raise ValueError(
                f"{name}: expected {'>' if self.open_low else '>='} {low}, got {value!r}"
            )
        if self.high is not None and value > self.high:
            raise ValueError(f"{name}: expected <= {self.high}, got {value!r}")
        return float(value)


@dataclass(frozen=True)
class Bool:
    """``True`` or ``False``; ``python=True`` words it as Python does, accepts numpy bools
    and stores a Python bool (the world's configuration)."""

    python: bool = False

    def __call__(self, name: str, value):
        if self.python:
            if not isinstance(value, bool | np.bool_):
                raise ValueError(f"{name}: expected True or False, got {value!r}")
            return bool(value)
        if not isinstance(value, bool):
            raise ValueError(f"{name}: expected true or false, got {value!r}")
        return value


@dataclass(frozen=True)
class OneOf:
    """One of ``choices`` (the error shows them as given: a list or a tuple)."""

    choices: Sequence

    def __call__(self, name: str, value):
        if not isinstance(value, str) or value not in self.choices:
            raise ValueError(f"{name}: unknown {value!r}; choose one of {self.choices}")
        return str(value)


# -- the checks (the world's configuration's wording) ------------------------------------------
@dataclass(frozen=True)
class Real:
    """A finite number (Python or numpy) ``>= low`` (``> low`` when ``strict``) and
    ``<= high``; Python numbers are kept as given, numpy ones become floats."""

    low: float | None = None
    strict: bool = False
    high: float | None = None

    def __call__(self, name: str, value):
        low, strict = self.low, self.strict
        if low is None:
            what = "a finite number"
        elif low == 0:
            what = "a positive finite number" if strict else "a non-negative finite number"
        else:
            what = f"a finite number {'>' if strict else '>='} {low:g}"
        if not is_real(value, numpy=True):
            raise ValueError(f"{name}: expected {what}, got {value!r}")
        if low is not None and (value <= low if strict else value < low):
            raise ValueError(f"{name}: expected {what}, got {value!r}")
        value = value if isinstance(value, int | float) else float(value)
        if self.high is not None and value > self.high:
            raise ValueError(
                f"{name}: expected {low:g} {'<' if strict else '<='} {name} <= {self.high:g}, "
                f"got {value!r}"
            )
        return value


@dataclass(frozen=True)
class Count:
    """An integer >= ``low`` (0 or 1) and ``<= high`` (if given), stored as a Python int;
    ``numpy`` accepts numpy integers too."""

    low: int = 0
    numpy: bool = False
    high: int | None = None

    def __call__(self, name: str, value):
        if not is_int(value, numpy=self.numpy) or value < self.low:
            what = "a non-negative int" if self.low == 0 else "a positive int"
            raise ValueError(f"{name}: expected {what}, got {value!r}")
        if self.high is not None and value > self.high:
            raise ValueError(f"{name}: expected at most {self.high}, got {value!r}")
        return int(value)


def check_device(name: str, value):
    """``value`` as a ``torch.device`` this process can allocate on, or a ValueError naming
    ``name`` (not a device, the meta device, a CUDA device torch does not see)."""
    import torch

    try:
        device = torch.device(value)
    except (RuntimeError, TypeError, ValueError):
        raise ValueError(
            f"{name}: {value!r} is not a torch device (cpu, cuda, cuda:1...)"
        ) from None
    if device.type == "meta":
        raise ValueError(f"{name}: the meta device holds no values; use cpu or cuda")
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise ValueError(f"{name}: {value!r} asked for, but torch sees no CUDA device")
        if (device.index or 0) >= count:
            raise ValueError(f"{name}: {value!r} asked for, but torch sees {count} CUDA device(s)")
    if device.type != "cpu":
        try:
            torch.empty(0, device=device)
        except Exception as exc:  # noqa: BLE001 - each backend fails its own way
            raise ValueError(f"{name}: {value!r} is not available here ({exc})") from None
    return device


@dataclass(frozen=True)
class Device:
    """A torch device name this process can allocate on (:func:`check_device`), kept as
    the string given."""

    def __call__(self, name: str, value):
        if not isinstance(value, str):
            raise ValueError(f"{name}: expected a device name such as 'cpu', got {value!r}")
        check_device(name, value)
        return value


# -- combinators ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Optional:
    """None, or what ``rule`` accepts."""

    rule: Callable

    def __call__(self, name: str, value):
        return None if value is None else self.rule(name, value)


@dataclass(frozen=True)
class Apply:
    """A hand-written check: ``fn(name, value) -> value`` raising ``ValueError``."""

    fn: Callable

    def __call__(self, name: str, value):
        return self.fn(name, value)
