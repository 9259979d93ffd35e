"""Frozen records that the control step builds every cycle, constructed without per-field overhead.

A frozen dataclass's generated ``__init__`` writes each field with ``object.__setattr__`` (its own
``__setattr__`` refuses): about 0.2 us a field, some 7 us for the step's 36-field diagnostics.
:func:`fast_frozen` gives such a class an ``__init__`` with the same signature, defaults and
default factories that fills the instance's dictionary in one update. The class stays what it was:
a frozen dataclass with the same fields, equality, hash, repr, ``dataclasses.replace`` and pickling,
and its instances refuse assignment and deletion as before.
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

T = TypeVar("T")


class _Factory:
    """Stands for "no argument given" where a field has a default factory."""

    def __repr__(self) -> str:
        return "<factory>"


_FACTORY = _Factory()


def fast_frozen(cls: type[T]) -> type[T]:
    """``cls`` (a frozen dataclass without slots, keyword-only fields or ``__post_init__``) with an
    ``__init__`` that sets every field at once (see the module). Raises TypeError for any other
    class, so that a record that gains validation cannot silently skip it."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen:
        raise TypeError(f"{cls.__name__} is not a frozen dataclass")
    if "__slots__" in cls.__dict__ or hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__} has slots or a __post_init__: keep the dataclass's own __init__")
    fields = dataclasses.fields(cls)  # type: ignore[arg-type]
    if any(f.kw_only or not f.init for f in fields):
        raise TypeError(f"{cls.__name__} has keyword-only or non-init fields")
    names: dict[str, Any] = {"_FACTORY": _FACTORY}
    args, factories = [], []
    for f in fields:
        if f.default is not dataclasses.MISSING:
            names[f"_d_{f.name}"] = f.default
            args.append(f"{f.name}=_d_{f.name}")
        elif f.default_factory is not dataclasses.MISSING:
            names[f"_f_{f.name}"] = f.default_factory
            args.append(f"{f.name}=_FACTORY")
            factories.append(f"    if {f.name} is _FACTORY:\n        {f.name} = _f_{f.name}()\n")
        else:
            args.append(f.name)
    values = ", ".join(f"{f.name!r}: {f.name}" for f in fields)
    source = (
        f"def __init__(self, {', '.join(args)}):\n"
        + "".join(factories)
        + f"    self.__dict__.update({{{values}}})\n"
    )
    exec(source, names)  # the way dataclasses itself writes __init__
    init = names["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__module__ = cls.__module__
    init.__doc__ = cls.__init__.__doc__
    cls.__init__ = init  # type: ignore[method-assign]
    return cls
