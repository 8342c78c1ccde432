"""Options as typed configuration: what every render takes, and one dataclass per method.

A method states its own options once, as a frozen dataclass deriving from
:class:`MethodOptions` (``GLMethod.Options``; nerfstudio's configs are the model)::

    @dataclass(frozen=True)
    class MeshWarpOptions(MethodOptions):
        mesh_grid: Annotated[int, Range(1, 64)] = 4
        \"\"\"surface grid cells per texel edge\"\"\"

Each field has a type (``int``, ``float``, ``bool``, ``str``, a ``Literal`` of choices, or
one of those ``| None``), a default, a doc string on the line under it, and optionally
``Annotated[..., Range(lo, hi)]``; a ``check()`` method adds rules that tie fields
together.  From that one statement come the ``caustics render`` flags (field
``mesh_grid`` is ``--mesh-grid``), the sweep axes (``mesh_grid = [2, 4]``), the checks
(once, when the options are built: :func:`build_options`; bad values are
:class:`~caustics.errors.InputError`) and the parameters recorded in a map's header
(:func:`dataclasses.asdict`).

:class:`RenderOptions` is the same for what every render takes, whatever the method
(R, the beam weight, the memory budget, the energy fraction of ``--radius auto``); its
defaults (:data:`DEFAULTS`) are the ones the CLI, :func:`caustics.render.render` and
sweeps use.
"""
from __future__ import annotations

import ast
import dataclasses
import inspect
import math
import textwrap
import types
import typing
from dataclasses import dataclass
from functools import lru_cache
from typing import Annotated, Literal

import numpy as np

from ..errors import InputError


@dataclass(frozen=True)
class Range:
    """Bounds of a numeric option, inclusive (``None``: unbounded on that side)."""
    lo: float | None = None
    hi: float | None = None


@dataclass(frozen=True)
class OptionField:
    """One option: its name, type, default and doc line, as :func:`option_fields` reads them."""
    name: str
    kinds: tuple            # the accepted types: int, float, bool, str, a tuple of Literal choices, or None
    default: object
    doc: str
    range: Range | None = None

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")

    @property
    def choices(self) -> tuple:
        return tuple(c for k in self.kinds if isinstance(k, tuple) for c in k)

    def describe(self) -> str:
        """The accepted values in words (for help and error messages)."""
        words = []
        for k in self.kinds:
            if isinstance(k, tuple):
                words.append(" | ".join(str(c) for c in k))
            elif k is None:
                words.append("none")
            else:
                words.append({int: "an integer", float: "a number", bool: "true | false", str: "text"}[k])
        return " or ".join(words)


def _kinds(tp) -> tuple[tuple, Range | None]:
    """The accepted kinds of a resolved annotation, and its Range if Annotated with one."""
    rng = None
    if typing.get_origin(tp) is Annotated:
        rng = next((a for a in tp.__metadata__ if isinstance(a, Range)), None)
        tp = tp.__origin__
    origin = typing.get_origin(tp)
    if origin is Literal:
        return (tuple(typing.get_args(tp)),), rng
    if origin in (typing.Union, types.UnionType):
        kinds = []
        for arg in typing.get_args(tp):
            k, r = _kinds(arg)
            kinds += k
            rng = rng or r
        return tuple(kinds), rng
    if tp is type(None):
        return (None,), rng
    if tp in (int, float, bool, str):
        return (tp,), rng
    raise TypeError(f"option type {tp!r} is not supported (int, float, bool, str, Literal, X | None)")


def _field_docs(cls) -> dict[str, str]:
    """The doc string under each field of a dataclass, read from its source (as nerfstudio's tyro does)."""
    docs = {}
    for klass in reversed(cls.__mro__):
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError, SyntaxError):
            continue
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
        for a, b in zip(body, body[1:]):
            if (isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name) and isinstance(b, ast.Expr)
                    and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str)):
                docs[a.target.id] = " ".join(b.value.value.split())
    return docs


@lru_cache(maxsize=None)
def option_fields(cls) -> tuple[OptionField, ...]:
    """Every field of an options dataclass with its accepted kinds, default, doc line and range."""
    hints = typing.get_type_hints(cls, include_extras=True)
    docs = _field_docs(cls)
    out = []
    for f in dataclasses.fields(cls):
        kinds, rng = _kinds(hints[f.name])
        out.append(OptionField(f.name, kinds, f.default, docs.get(f.name, ""), rng))
    return tuple(out)


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def check_value(field: OptionField, value, label: str):
    """``value`` if it is one ``field`` accepts (ints stand for floats), else InputError naming ``label``."""
    for k in field.kinds:
        if k is None and value is None:
            return None
        if isinstance(k, tuple) and isinstance(value, str) and value in k:
            return value
        if k is bool and isinstance(value, (bool, np.bool_)):
            return bool(value)
        if k is str and isinstance(value, str):
            return value
        if k is int and _is_int(value):
            return _in_range(field, int(value), label)
        if k is float and (_is_int(value) or isinstance(value, (float, np.floating))):
            return _in_range(field, float(value), label)
    raise InputError(f"{label}: expected {field.describe()}, got {value!r}")


def _in_range(field: OptionField, v, label: str):
    if isinstance(v, float) and not math.isfinite(v):
        raise InputError(f"{label}: must be finite, got {v}")
    r = field.range
    if r is not None and not ((r.lo is None or v >= r.lo) and (r.hi is None or v <= r.hi)):
        bounds = (f"in [{r.lo:g}, {r.hi:g}]" if r.lo is not None and r.hi is not None
                  else f">= {r.lo:g}" if r.lo is not None else f"<= {r.hi:g}")
        raise InputError(f"{label}: must be {bounds} ({field.doc}), got {v}")
    return v


def parse_text(field: OptionField, text: str, label: str):
    """A value of ``field`` from command-line text ('none' for None, true/false for booleans)."""
    t = text.strip()
    if None in field.kinds and t.lower() == "none":
        return None          # before any str kind, which would take 'none' as text
    for k in field.kinds:
        if isinstance(k, tuple) and t in k:
            return t
        if k is bool and t.lower() in ("true", "false"):
            return t.lower() == "true"
        for number in (int, float):
            if k is number:
                try:
                    v = number(t)
                except ValueError:
                    continue
                return check_value(field, v, label)   # its range (InputError is a ValueError: not in the try)
        if k is str:
            return t
    raise InputError(f"{label}: expected {field.describe()}, got '{text}'")


@dataclass(frozen=True)
class MethodOptions:
    """Base of every method's options: built, the values are checked (types, ranges, :meth:`check`)."""

    def __post_init__(self):
        for f in option_fields(type(self)):
            object.__setattr__(self, f.name, check_value(f, getattr(self, f.name), f.name))
        self.check()

    def check(self) -> None:
        """Rules that tie fields together (InputError); none by default."""


@dataclass(frozen=True)
class NoOptions(MethodOptions):
    """A method with no options of its own."""


def build_options(cls, values: dict, label=lambda name: name, text: bool = False):
    """``cls(**values)`` with every value checked first under its ``label(name)`` (``text``: parse
    command-line strings); a name that is not a field of ``cls`` is InputError."""
    fields = {f.name: f for f in option_fields(cls)}
    checked = {}
    for name, v in values.items():
        if name not in fields:
            raise InputError(f"{label(name)}: not an option of this method (its options: "
                             f"{', '.join(fields) or 'none'})")
        f = fields[name]
        checked[name] = parse_text(f, v, label(name)) if text else check_value(f, v, label(name))
    return cls(**checked)


def add_option_flags(parser, cls, title: str) -> list[str]:
    """``--field-name`` flags of ``cls``'s fields in an argument group ``title``: text values, parsed by
    :func:`build_options` once the method is known; absent flags leave nothing in the namespace."""
    import argparse
    group = parser.add_argument_group(title)
    names = []
    for f in option_fields(cls):
        default = "none" if f.default is None else f.default
        choices = f" ({' | '.join(f.choices)})" if f.choices else ""
        try:
            group.add_argument(f.flag, dest=f"option_{f.name}", default=argparse.SUPPRESS, metavar=f.name.upper(),
                               help=f"{f.doc}{choices} (default {default})")
        except argparse.ArgumentError:
            pass   # two methods share the flag: declared once, parsed by the method chosen
        names.append(f.name)
    return names


# ----------------------------------------------------------------------------- what every render takes
@dataclass(frozen=True)
class RenderOptions:
    """What every render takes, whatever its method: ``caustics render``'s common flags, a sweep's
    method axes and :func:`caustics.render.render`'s keywords, with their defaults."""
    method: str = "two-pass"
    """the real-time method: a registered name or package.module:Class"""
    radius: Annotated[int, Range(0, None)] | Literal["auto"] = 7
    """search radius R in pixels (N = 2R+1), or 'auto': the smallest R that captures energy_fraction of the light"""
    weight: Literal["physical", "unit"] = "physical"
    """beam weight: physical = T * (-l.N), unit = the talk's equal beams"""
    memory_budget: int = 4 * 2**30
    """largest memory a method (and --radius auto) may allocate, bytes"""
    energy_fraction: float = 0.99
    """with radius auto: fraction of the energy the chosen R must capture, in (0, 1]"""


DEFAULTS = RenderOptions()


def format_bytes(nbytes: int) -> str:
    """A byte count as the command line writes it: '4GiB', '512MiB', or plain bytes."""
    for unit, f in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if nbytes % f == 0:
            return f"{nbytes // f}{unit}"
    return str(nbytes)


def field_doc(cls, name: str) -> str:
    return next(f.doc for f in option_fields(cls) if f.name == name)
