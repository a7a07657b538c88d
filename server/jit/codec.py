"""The compiled code's flat forms, derived from one declaration (SPEC §11).

A controller's parameters are declared once, as the fields of its pydantic config
(with their bounds).  Everything else follows from that declaration:

- `params_type(Config)`: the NamedTuple compiled code reads, one field per config
  field (a Literal becomes the index of its value, a nested model its own tuple);
  `params_of(cfg)` fills it.
- `layout(T)`: where each number of a (nested) NamedTuple sits in its flat float64
  form, `offset(T, "a.b")` one of them; `flat(t)` writes that form in Python.
- `unflat(a, i, T)` and `flat_into(t, a, i)`: the same two ways in compiled code
  (numba intrinsics built from `layout`), so no index is ever numbered by hand.

Leaves are float, int (float64 → int64 by truncation, as int() does) and bool
(non-zero is true); a fixed-length tuple of them is a leaf group.
"""

from __future__ import annotations

import functools
import math
import types
import typing
from collections.abc import Iterator
from typing import Any, Literal, NamedTuple, get_args, get_origin

import numpy as np
from pydantic import BaseModel, ConfigDict

from server.jit import on_numba

Leaf = type  # float, int or bool


def _is_namedtuple(t: Any) -> bool:
    return isinstance(t, type) and issubclass(t, tuple) and hasattr(t, "_fields")


@functools.cache
def _fields(t: type) -> tuple[tuple[str, Any], ...]:
    """A NamedTuple's (name, type) pairs, in order, its string annotations resolved."""
    hints = typing.get_type_hints(t)
    return tuple((name, hints[name]) for name in t._fields)


def _walk(t: Any, path: str) -> Iterator[tuple[str, Leaf]]:
    if _is_namedtuple(t):
        for name, sub in _fields(t):
            yield from _walk(sub, f"{path}.{name}" if path else name)
    elif get_origin(t) is tuple:
        args = get_args(t)
        if len(args) == 2 and args[1] is Ellipsis:
            raise TypeError(f"{path}: a flat form needs a tuple of fixed length, not {t}")
        for i, sub in enumerate(args):
            yield from _walk(sub, f"{path}[{i}]")
    elif t in (float, int, bool):
        yield path, t
    else:
        raise TypeError(f"{path}: {t} has no flat form (float, int, bool or tuples of them)")


@functools.cache
def layout(t: type) -> tuple[tuple[str, Leaf], ...]:
    """(path, leaf type) of every number of T, in the order of its flat form."""
    return tuple(_walk(t, ""))


def size(t: type) -> int:
    return len(layout(t))


@functools.cache
def offset(t: type, path: str) -> int:
    """Where field `path` ("prev", "sc_u.sigma") of T starts in its flat form."""
    for i, (p, _) in enumerate(layout(t)):
        if p == path or p.startswith((path + ".", path + "[")):
            return i
    raise KeyError(f"{t.__name__} has no field {path!r}")


def flat(t: tuple) -> np.ndarray:
    """A (nested) tuple of numbers as float64, its fields in order."""
    out: list[float] = []

    def walk(x: Any) -> None:
        if isinstance(x, tuple):
            for v in x:
                walk(v)
        else:
            out.append(float(x))

    walk(t)
    return np.array(out)


def unflat_py(a: np.ndarray, t: type, i: int = 0) -> Any:
    """unflat in Python: T from a[i:i + size(T)]."""
    return _build(t, iter(a[i : i + size(t)].tolist()))


def _build(tp: Any, values: Iterator[float]) -> Any:
    # (a module function: a nested one that calls itself is a reference cycle per call,
    # which the I/O-box emulator, running with the cyclic collector off, never freed)
    if _is_namedtuple(tp):
        return tp(*[_build(sub, values) for _, sub in _fields(tp)])
    if get_origin(tp) is tuple:
        return tuple([_build(sub, values) for sub in get_args(tp)])
    v = next(values)
    return bool(v != 0.0) if tp is bool else int(v) if tp is int else v


# -- from a pydantic declaration --------------------------------------------------------


def _leaf_of(annotation: Any) -> Any:
    """The compiled form of a config field's type (`X | None`: X, None as NaN: "derived
    from the model", filled in before compiled code reads it)."""
    origin = get_origin(annotation)
    if origin is typing.Annotated:
        return _leaf_of(get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        (inner,) = [a for a in get_args(annotation) if a is not type(None)]
        return _leaf_of(inner)
    if origin is Literal:
        return int  # the index of the value among the Literal's
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return params_type(annotation)
    if origin is tuple:
        return tuple[tuple(_leaf_of(a) for a in get_args(annotation))]  # type: ignore[misc]
    if annotation in (float, int, bool):
        return annotation
    raise TypeError(f"no compiled form for a config field of type {annotation}")


@functools.cache
def params_type(model: type[BaseModel]) -> type:
    """The NamedTuple of a config's fields as compiled code reads them: named after the
    config (SCConfig -> SCParams) and in its module, so numba's cache can pickle it."""
    name = model.__name__.removesuffix("Config") + "Params"
    fields = [(f, _leaf_of(info.annotation)) for f, info in model.model_fields.items()]
    nt = NamedTuple(name, fields)  # type: ignore[misc]
    nt.__module__ = model.__module__
    nt.__qualname__ = name
    nt.__doc__ = f"{model.__name__}, as compiled code reads it (server/jit/codec.py)."
    return nt


def params_of(cfg: BaseModel) -> tuple:
    """A config's values in its params_type (Literals by index)."""
    model = type(cfg)
    values = []
    for f, info in model.model_fields.items():
        v = getattr(cfg, f)
        if v is None:
            values.append(math.nan)
        elif isinstance(v, BaseModel):
            values.append(params_of(v))
        elif get_origin(literal := _unannotated(info.annotation)) is Literal:
            values.append(get_args(literal).index(v))  # the index compiled code knows it by
        elif isinstance(v, tuple):
            values.append(tuple(float(x) for x in v))
        else:
            values.append(v if isinstance(v, bool | int) else float(v))
    return params_type(model)(*values)


def _unannotated(annotation: Any) -> Any:
    return get_args(annotation)[0] if get_origin(annotation) is typing.Annotated else annotation


# -- in compiled code ---------------------------------------------------------------------


def unflat(a: np.ndarray, i: int, t: type) -> Any:
    """T from the flat float64 array `a` at i (compiled code only; unflat_py in Python)."""
    raise TypeError("unflat is for compiled code; use unflat_py")


def flat_into(t: tuple, a: np.ndarray, i: int) -> None:
    """t's flat form written into `a` at i (compiled code only)."""
    raise TypeError("flat_into is for compiled code")


@on_numba
def _intrinsics(numba: Any) -> None:
    from numba.core import cgutils, types
    from numba.extending import intrinsic, overload
    from numba.np.arrayobj import make_array

    def nb_type(tp: Any) -> Any:
        if _is_namedtuple(tp):
            return types.BaseTuple.from_types([nb_type(s) for _, s in _fields(tp)], tp)
        if get_origin(tp) is tuple:
            return types.BaseTuple.from_types([nb_type(s) for s in get_args(tp)])
        return {float: types.float64, int: types.intp, bool: types.boolean}[tp]

    def pointer(context, builder, aryty, ary, i, k):  # a[i + k]
        arr = make_array(aryty)(context, builder, ary)
        idx = builder.add(i, context.get_constant(types.intp, k))
        return cgutils.get_item_pointer(context, builder, aryty, arr, [idx])

    @intrinsic
    def _unflat(typingctx, a, i, cls):
        if not (isinstance(a, types.Array) and a.dtype == types.float64 and a.ndim == 1):
            return None
        tp = cls.instance_class
        out = nb_type(tp)

        def codegen(context, builder, sig, args):
            ary, start = args[0], context.cast(builder, args[1], sig.args[1], types.intp)
            leaves = iter(range(size(tp)))

            def build(t: Any, nbt: Any) -> Any:
                if isinstance(nbt, types.BaseTuple):
                    subs = [s for _, s in _fields(t)] if _is_namedtuple(t) else get_args(t)
                    vals = [build(s, n) for s, n in zip(subs, nbt.types, strict=True)]
                    return context.make_tuple(builder, nbt, vals)
                v = builder.load(pointer(context, builder, sig.args[0], ary, start, next(leaves)))
                if t is bool:
                    return builder.fcmp_unordered("!=", v, v.type(0.0))
                if t is int:
                    return builder.fptosi(v, context.get_value_type(types.intp))
                return v

            return build(tp, out)

        return out(a, i, cls), codegen

    @intrinsic
    def _flat_into(typingctx, t, a, i):
        if not (isinstance(a, types.Array) and a.dtype == types.float64 and a.ndim == 1):
            return None

        def codegen(context, builder, sig, args):
            value, ary = args[0], args[1]
            start = context.cast(builder, args[2], sig.args[2], types.intp)
            k = 0

            def store(v: Any, nbt: Any) -> None:
                nonlocal k
                if isinstance(nbt, types.BaseTuple):
                    for j, sub in enumerate(nbt.types):
                        store(builder.extract_value(v, j), sub)
                    return
                f = context.cast(builder, v, nbt, types.float64)
                builder.store(f, pointer(context, builder, sig.args[1], ary, start, k))
                k += 1

            store(value, sig.args[0])
            return context.get_dummy_value()

        return types.void(t, a, i), codegen

    @overload(unflat)
    def _ov_unflat(a, i, t):
        return lambda a, i, t: _unflat(a, i, t)

    @overload(flat_into)
    def _ov_flat_into(t, a, i):
        return lambda t, a, i: _flat_into(t, a, i)


class Declared(BaseModel):
    """A controller's configuration whose fields are its compiled parameters: declared
    once, here, with their bounds; `params()` is what compiled code reads."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    def params(self) -> Any:
        return params_of(self)
