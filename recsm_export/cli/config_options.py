"""A typer command whose options are a config dataclass's fields: each option is written once, as the field.

A field's metadata gives its help and any other typer.Option setting (metavar, ...); `flags` names the option's
spellings where they are not the field's name (`("--png/--no-png",)`, or `("--overwrite",)` for a flag without a
`--no-` form), and `argument=True` makes the field a positional argument (required when it has no default).
Types map as typer expects: `X | None` becomes Optional[X], a `tuple[X, ...]` field a repeatable option whose
values arrive as a tuple, a fixed `tuple[int, int]` one option taking two values.
"""

from __future__ import annotations

import dataclasses
import inspect
import types
import typing
from typing import Callable, Optional, TypeVar

import typer

Config = TypeVar("Config")


def option_type(annotation):
    """(the type typer is given, whether values arrive as a list to turn into a tuple)."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        (inner,) = [a for a in args if a is not type(None)]
        return Optional[inner], False
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        return Optional[list[args[0]]], True
    return annotation, False


def config_command(app: typer.Typer, config: type[Config], run: Callable[[Config], None]) -> None:
    """Register on `app` a command taking one option per field of `config`, calling `run(config(**values))`."""
    hints = typing.get_type_hints(config)
    parameters, repeatable = [], set()
    defaults = {f.name: f.default for f in dataclasses.fields(config) if f.default is not dataclasses.MISSING}
    for f in dataclasses.fields(config):
        settings = dict(f.metadata)
        flags, argument = settings.pop("flags", ()), settings.pop("argument", False)
        typer_type, is_repeatable = option_type(hints[f.name])
        default = ... if f.default is dataclasses.MISSING else f.default
        if is_repeatable:
            repeatable.add(f.name)
            default = None  # typer's repeatable options default to nothing given
        declared = typer.Argument(default, **settings) if argument else typer.Option(default, *flags, **settings)
        parameters.append(inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, annotation=typer_type, default=declared))

    def command(**values) -> None:
        for name in repeatable:  # not given: the field's default
            values[name] = tuple(values[name]) if values[name] else defaults[name]
        for name, value in values.items():
            if isinstance(value, list):
                values[name] = tuple(value)
        run(config(**values))

    command.__signature__ = inspect.Signature(parameters)
    command.__annotations__ = {p.name: p.annotation for p in parameters}
    app.command()(command)
