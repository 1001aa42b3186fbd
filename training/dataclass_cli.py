"""Turn a frozen dataclass of tunables into argparse options whose help is the field docstring.

A field's docstring is the string literal right below it (the attribute-docstring
convention that Sphinx and IDEs read)::

    @dataclass(frozen=True)
    class Config:
        lr: float = 1e-3
        \"\"\"Adam learning rate.\"\"\"

``add_dataclass_arguments(parser, Config)`` adds ``--lr`` (help "Adam learning rate.
(default: 0.001)"); ``dataclass_from_args(Config, args)`` builds the instance back.
Supported field types: int, float, str, bool (``--x/--no-x``) and tuple[int, ...].
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import re
import textwrap
import typing
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")


def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings of a class, by field name (empty when there is none)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    node = tree.body[0]
    if not isinstance(node, ast.ClassDef):
        raise TypeError(f"{cls!r}: its source is not a class definition")
    body = node.body
    docs: dict[str, str] = {}
    for node, nxt in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _option(name: str) -> str:
    return "--" + name.replace("_", "-")


def add_dataclass_arguments(parser: argparse._ActionsContainer, cls: type[DataclassInstance]) -> None:
    """Add one option per field of dataclass ``cls`` to a parser or an argument group; defaults
    are the field defaults."""
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            default: Any = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            raise TypeError(f"{cls.__name__}.{f.name} has no default: it cannot be an option")
        help_ = f"{docs.get(f.name, '')} (default: {default})".strip()
        tp = hints[f.name]
        if tp is bool:
            parser.add_argument(_option(f.name), dest=f.name, action=argparse.BooleanOptionalAction,
                                default=default, help=help_)
        elif typing.get_origin(tp) is tuple:
            parser.add_argument(_option(f.name), dest=f.name, type=int, nargs="+", default=default,
                                metavar="N", help=help_)
        elif tp in (int, float, str):
            parser.add_argument(_option(f.name), dest=f.name, type=tp, default=default,
                                metavar=f.name.upper(), help=help_)
        else:  # pragma: no cover - a new field type needs support here
            raise TypeError(f"unsupported field type {tp!r} for {cls.__name__}.{f.name}")


def dataclass_from_args(cls: type[T], args: argparse.Namespace) -> T:
    """Build ``cls`` from the parsed options that ``add_dataclass_arguments`` added; a value the
    dataclass refuses raises ``ValueError`` naming the option (``--shield``), not the field."""
    kw: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        v = getattr(args, f.name)
        kw[f.name] = tuple(v) if isinstance(v, list) else v
    try:
        return cls(**kw)
    except ValueError as exc:  # the dataclass names its fields (``DQNConfig.shield``): the user typed options
        names = {f.name for f in dataclasses.fields(cls)}
        raise ValueError(re.sub(rf"\b{cls.__name__}\.(\w+)",
                                lambda m: _option(m[1]) if m[1] in names else m[0], str(exc))) from exc
