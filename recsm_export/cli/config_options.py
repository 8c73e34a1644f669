"""A typer command whose options are a config dataclass's fields: each option is written once, as the field.

A field's metadata (`runtime.runner_options.option(default, help, *flags, **settings)`) gives its help and any
other typer.Option setting (metavar, min, ...); `flags` names the option's spellings where they are not the field's
name (`("--png/--no-png",)`, or `("--overwrite",)` for a flag without a `--no-` form), `argument=True` makes the
field a positional argument (required when it has no default), `panel` the --help panel it is listed in (a nested
group's panel stands for its fields that name none), `"cli": False` keeps it off the command line (the config's
default stands). `live` (a running process takes a change) and `choices` (the values `__post_init__` takes) are for
recsm-ros2's parameters (ros2/options.py), no command line's concern.

A field whose type is itself a dataclass is a group: its fields are options too, and the group is made from them. A
group `X | None` is None unless its field marked `enables=True` is given (`--out-bag PATH` makes a BagOutput of
--out-bag, --out-bag-format, ...). Types map as typer expects: `X | None` becomes Optional[X], a `tuple[X, ...]`
field a repeatable option whose values arrive as a tuple (or, with `comma_list=True`, one comma-separated option),
a fixed `tuple[int, int]` one option taking two values, and a `list[X]` field (or `list[X] | None`) one option
taking a comma-separated list (`--k 1,2,3`), a bad item typer's usage error.

A dataclass's `__post_init__` that refuses a value raises `OptionError(field, message)`: typer's usage error (exit 2)
naming that field's flag. Any other ValueError or RunError while the config is made goes to `refused` (recsm-run's
one-line error, exit 1).
"""

from __future__ import annotations

import dataclasses
import inspect
import types
import typing
from pathlib import PurePath
from typing import Callable, Optional, TypeVar

import typer

from recsm_export.errors import RunError
from recsm_export.runtime.runner_options import OptionError

Config = TypeVar("Config")


def option_type(annotation):
    """(the type typer is given, whether values arrive as a list to turn into a tuple)."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        (inner,) = [a for a in args if a is not type(None)]
        if typing.get_origin(inner) is tuple and len(typing.get_args(inner)) == 2 and typing.get_args(inner)[1] is Ellipsis:
            return Optional[list[typing.get_args(inner)[0]]], True
        return Optional[inner], False
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        return Optional[list[args[0]]], True
    return annotation, False


def _without_none(annotation):
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        (annotation,) = [a for a in args if a is not type(None)]
    return annotation


def comma_list_type(annotation, f: dataclasses.Field):
    """The item type of a `list[X]` or `list[X] | None` field (or a tuple one marked comma_list), else None."""
    annotation = _without_none(annotation)
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is list and len(args) == 1:
        return args[0]
    if f.metadata.get("comma_list") and origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        return args[0]
    return None


def group_type(annotation):
    """The dataclass a group field holds (`X` or `X | None`), else None."""
    inner = _without_none(annotation)
    return inner if dataclasses.is_dataclass(inner) and isinstance(inner, type) else None


def _comma_parser(item_type, flag: str, as_tuple: bool):
    def parse(text):
        if text is None:
            return None
        try:
            items = [item_type(item.strip()) for item in text.split(",") if item.strip()]
        except ValueError:
            raise typer.BadParameter(f"takes a comma-separated list of {item_type.__name__}s, got {text!r}", param_hint=flag)
        return tuple(items) or None if as_tuple else items
    return parse


def _default_of(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return ...


METAVARS = {bool: "", int: "N", float: "X", str: "TEXT"}  # short: the help column keeps the width of an 80-column terminal


def _metavar(annotation) -> str | None:
    if annotation in METAVARS:
        return METAVARS[annotation]
    if isinstance(annotation, type) and issubclass(annotation, PurePath):
        return "PATH"
    return None


def flag_of(f: dataclasses.Field) -> str:
    """The option's first spelling (what a usage error names)."""
    flags = f.metadata.get("flags", ())
    return flags[0].split("/")[0] if flags else f"--{f.name.replace('_', '-')}"


class _Group:
    """One dataclass's options on the command line: its own fields, and its groups' (nested) fields."""

    def __init__(self, config: type, prefix: str = "", panel: str | None = None):
        self.config, self.prefix = config, prefix
        self.hints = typing.get_type_hints(config)
        self.fields = [f for f in dataclasses.fields(config) if f.metadata.get("cli", True) and f.init]
        self.groups: dict[str, tuple[_Group, bool]] = {}  # field -> (group, optional)
        self.parameters, self.parsers, self.repeatable, self.defaults = [], {}, set(), {}
        for f in self.fields:
            nested = group_type(self.hints[f.name])
            if nested is not None:
                group = _Group(nested, f"{prefix}{f.name}__", f.metadata.get("panel", panel))
                self.groups[f.name] = (group, _without_none(self.hints[f.name]) is not self.hints[f.name])
                self.parameters += group.parameters
                continue
            self._declare(f, panel)

    def _declare(self, f: dataclasses.Field, panel: str | None) -> None:
        settings = {k: v for k, v in f.metadata.items() if k not in ("flags", "argument", "cli", "panel", "enables", "comma_list",
                                                                        "one_stream", "live", "choices")}
        flags, argument = f.metadata.get("flags", ()), f.metadata.get("argument", False)
        typer_type, is_repeatable = option_type(self.hints[f.name])
        if not argument:
            flags = flags or (flag_of(f),)
            settings["rich_help_panel"] = f.metadata.get("panel", panel)
            settings.setdefault("metavar", _metavar(_without_none(typer_type)))
        default = None if f.metadata.get("enables") else _default_of(f)
        self.defaults[f.name] = default
        item_type = comma_list_type(self.hints[f.name], f)
        name = self.prefix + f.name
        if item_type is not None:  # one option, a comma-separated list
            self.parsers[f.name] = _comma_parser(item_type, flag_of(f), is_repeatable)
            typer_type, is_repeatable = Optional[str], False
            default = None if default is None else ",".join(map(str, default))
        if is_repeatable:
            self.repeatable.add(f.name)
            default = None  # typer's repeatable options default to nothing given
        declared = typer.Argument(default, **settings) if argument else typer.Option(default, *flags, **settings)
        self.parameters.append(inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, annotation=typer_type, default=declared))

    def build(self, values: dict):
        """The config from the command line's values (its groups first); OptionError as the flag's usage error."""
        arguments = {}
        for f in self.fields:
            if f.name in self.groups:
                group, optional = self.groups[f.name]
                arguments[f.name] = None if optional and not group.enabled(values) else group.build(values)
                continue
            value = values[self.prefix + f.name]
            if f.name in self.repeatable:  # not given: the field's default
                value = tuple(value) if value else self.defaults[f.name]
            elif f.name in self.parsers:
                value = self.parsers[f.name](value)
            elif isinstance(value, list):
                value = tuple(value)
            arguments[f.name] = value
        try:
            return self.config(**arguments)
        except OptionError as error:
            field = next((f for f in self.fields if f.name == error.field), None)
            raise typer.BadParameter(str(error), param_hint=flag_of(field) if field else None) from error

    def enabled(self, values: dict) -> bool:
        return any(values[self.prefix + f.name] is not None for f in self.fields if f.metadata.get("enables"))


def config_command(app: typer.Typer, config: type[Config], run: Callable[[Config], None],
                   refused: Callable[[Exception], None] | None = None, panels: tuple[str, ...] = ()) -> None:
    """Register on `app` a command taking one option per field of `config` (its groups' fields included), calling
    `run(config(...))`. `refused(error)`: what a ValueError or RunError while making the config does (else it rises).
    `panels`: the order of the --help panels (the others after them)."""
    group = _Group(config)
    order = {name: index for index, name in enumerate(panels)}
    parameters = sorted(group.parameters, key=lambda p: -1 if isinstance(p.default, typer.models.ArgumentInfo) else
                        order.get(p.default.rich_help_panel, len(order)))

    def command(**values) -> None:
        try:
            made = group.build(values)
        except typer.BadParameter:
            raise
        except (ValueError, RunError) as error:
            if refused is None:
                raise
            refused(error)
            return
        run(made)

    command.__signature__ = inspect.Signature(parameters)
    command.__annotations__ = {p.name: p.annotation for p in parameters}
    app.command()(command)


def given_flags(config, mark: str) -> list[str]:
    """The flags of the options marked `mark` (in their metadata) that `config` gives a value (a truthy one), its
    groups' included; a marked group counts as its enabling option."""
    flags = []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            if f.metadata.get(mark):
                flags += [flag_of(g) for g in dataclasses.fields(value) if g.metadata.get("enables") and getattr(value, g.name)
                          is not None][:1]
            flags += given_flags(value, mark)
        elif f.metadata.get(mark) and value:
            flags.append(flag_of(f))
    return flags
