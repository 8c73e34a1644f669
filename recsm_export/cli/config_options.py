"""A typer command whose options are a config dataclass's fields: each option is written once, as the field.

A field's metadata gives its help and any other typer.Option setting (metavar, ...); `flags` names the option's
spellings where they are not the field's name (`("--png/--no-png",)`, or `("--overwrite",)` for a flag without a
`--no-` form), and `argument=True` makes the field a positional argument (required when it has no default).
Types map as typer expects: `X | None` becomes Optional[X], a `tuple[X, ...]` field a repeatable option whose
values arrive as a tuple, a fixed `tuple[int, int]` one option taking two values, and a `list[X]` field (or
`list[X] | None`) one option taking a comma-separated list (`--k 1,2,3`), a bad item typer's usage error. A field
whose metadata says `"cli": False` is not an option (the config's default stands).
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


def comma_list_type(annotation):
    """The item type of a `list[X]` or `list[X] | None` field, else None."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        (annotation,) = [a for a in args if a is not type(None)]
        origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    return args[0] if origin is list and len(args) == 1 else None


def _comma_parser(item_type, flag: str):
    def parse(text):
        if text is None:
            return None
        try:
            return [item_type(item.strip()) for item in text.split(",") if item.strip()]
        except ValueError:
            raise typer.BadParameter(f"takes a comma-separated list of {item_type.__name__}s, got {text!r}", param_hint=flag)
    return parse


def _default_of(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return ...


def config_command(app: typer.Typer, config: type[Config], run: Callable[[Config], None]) -> None:
    """Register on `app` a command taking one option per field of `config`, calling `run(config(**values))`."""
    hints = typing.get_type_hints(config)
    parameters, repeatable, comma_lists = [], set(), {}
    fields = [f for f in dataclasses.fields(config) if f.metadata.get("cli", True)]
    defaults = {f.name: _default_of(f) for f in fields}
    for f in fields:
        settings = dict(f.metadata)
        flags, argument = settings.pop("flags", ()), settings.pop("argument", False)
        settings.pop("cli", None)
        typer_type, is_repeatable = option_type(hints[f.name])
        default = defaults[f.name]
        item_type = comma_list_type(hints[f.name])
        if item_type is not None:  # one option, a comma-separated list
            flag = flags[0].split("/")[0] if flags else f"--{f.name.replace('_', '-')}"
            comma_lists[f.name] = _comma_parser(item_type, flag)
            typer_type = Optional[str]
            default = None if default is None else ",".join(map(str, default))
        if is_repeatable:
            repeatable.add(f.name)
            default = None  # typer's repeatable options default to nothing given
        declared = typer.Argument(default, **settings) if argument else typer.Option(default, *flags, **settings)
        parameters.append(inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, annotation=typer_type, default=declared))

    def command(**values) -> None:
        for name in repeatable:  # not given: the field's default
            values[name] = tuple(values[name]) if values[name] else defaults[name]
        for name, parse in comma_lists.items():
            values[name] = parse(values[name])
        for name, value in values.items():
            if isinstance(value, list) and name not in comma_lists:
                values[name] = tuple(value)
        run(config(**values))

    command.__signature__ = inspect.Signature(parameters)
    command.__annotations__ = {p.name: p.annotation for p in parameters}
    app.command()(command)
