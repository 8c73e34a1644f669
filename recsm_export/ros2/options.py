"""The live node's settings, each written once: one ROS parameter of recsm-ros2 per setting, snake_case, under the
name of the dataclass field that declares it, with that field's default, help (the parameter's description) and
range.

- The runner's options are recsm-run's own: the group `runner` is a `RunnerOptions` (runtime/runner_options.py), each
  of its fields one parameter (`providers`, `k`, `precision`, `keyframe_every`, `threads`, `fit`, `left_right`); a
  field whose default is None ("the bundle's fastest", "the largest K", "only when needed") is a parameter declared
  with its type and no value (ROS's "not set"), set by `-p k:=3`. `providers` is comma-separated, as recsm-run's.
- `min_confidence` is the outputs' (`OutputOptions.min_confidence`, stream/output_options.py).
- The rest are the node's alone, declared below.

Fields marked `live` take effect on the next frame when set on a running node (`ros2 param set`); the others are read
when the node starts. A bad value is refused where a NodeOptions (or its RunnerOptions) is made, with the reason that
check gives, so the parameter callback (parameters.py) refuses it with that reason.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass, fields

from recsm_export.runtime.runner_options import RunnerOptions, option
from recsm_export.stream.output_options import OutputOptions

QOS_PROFILES = ("sensor_data", "reliable")
TRANSPORTS = ("raw", "compressed")
KIND_NAMES = {bool: "a bool", int: "an integer", float: "a number", str: "a string"}
_COMMAND_LINE_ONLY = ("flags", "panel", "argument", "enables")  # typer's spellings: no part of a ROS parameter


def borrowed(config: type, name: str, **settings):
    """The field `name` of another options dataclass, its default and help as declared there (plus `settings`)."""
    (declared,) = [f for f in fields(config) if f.name == name]
    metadata = {k: v for k, v in declared.metadata.items() if k not in _COMMAND_LINE_ONLY}
    return dataclasses.field(default=declared.default, metadata={**metadata, **settings})


@dataclass(frozen=True)
class NodeOptions:
    bundle: str | None = option(None, "the bundle directory written by recsm-export (recsm-ros2 BUNDLE gives it)")
    runner: RunnerOptions = option(None, "how the bundle runs: recsm-run's runner options, one parameter each",
                                   factory=RunnerOptions)
    min_confidence: float = borrowed(OutputOptions, "min_confidence", live=True)
    slop: float = option(0.0, "seconds between the left and right stamps of a pair (0: exact stamps)", live=True, min=0.0)
    queue_size: int = option(5, "messages kept per side while waiting for their partner", min=1)
    qos: str = option("sensor_data", "the subscriptions' QoS profile: sensor_data (best effort, the cameras' usual) or "
                      "reliable", choices=QOS_PROFILES)
    image_transport: str = option("raw", "raw (sensor_msgs/Image on left/image_rect) or compressed (CompressedImage on "
                                  "left/image_rect/compressed)", choices=TRANSPORTS)
    points: bool = option(True, "publish points2 (needs the camera info)")
    max_stamp_gap: float = option(1.0, "seconds between two stepped pairs' stamps beyond which the stream counts as a new "
                                  "one (state reset); 0: never", live=True, min=0.0)
    status_every: int = option(100, "a status line every N frames stepped (0: none)", live=True, min=0)

    def __post_init__(self) -> None:
        for setting in SETTINGS:
            if setting.group is None:
                problem = setting.problem(getattr(self, setting.name))
                if problem:
                    raise ValueError(problem)

    def value(self, name: str):
        """The value of the parameter `name` (the field's, in the dataclass's own terms: None, a tuple)."""
        setting = BY_NAME[name]
        return getattr(getattr(self, setting.group) if setting.group else self, name)

    def values(self) -> dict:
        return {setting.name: self.value(setting.name) for setting in SETTINGS}

    def replace(self, **changes) -> "NodeOptions":
        """These options with parameters changed (by parameter name), checked as a new NodeOptions is: ValueError."""
        own = {name: value for name, value in changes.items() if BY_NAME[name].group is None}
        groups: dict[str, dict] = {}
        for name, value in changes.items():
            if BY_NAME[name].group is not None:
                groups.setdefault(BY_NAME[name].group, {})[name] = value
        for group, values in groups.items():
            own[group] = dataclasses.replace(getattr(self, group), **values)
        return dataclasses.replace(self, **own)

    @staticmethod
    def live(name: str) -> bool:
        return BY_NAME[name].live

    @staticmethod
    def help(name: str) -> str:
        return BY_NAME[name].help


@dataclass(frozen=True)
class Setting:
    """One ROS parameter, as its field declares it."""

    name: str
    group: str | None  # the NodeOptions field holding it (`runner`), None: NodeOptions' own
    type: type  # of the ROS parameter: bool, int, float or str
    default: object  # the field's (None: declared with its type and no value)
    help: str
    live: bool
    optional: bool  # None is one of its values (the parameter not set)
    comma_list: bool  # a tuple field, the parameter a comma-separated string
    low: float | None
    high: float | None
    choices: tuple[str, ...]

    @property
    def constraints(self) -> str:
        """The range as the parameter's descriptor says it (`ros2 param describe`); a setting that may be not set is
        typed dynamically (ROS refuses to read a typed parameter without a value), so this names its type too."""
        if self.choices:
            found = "one of " + ", ".join(self.choices)
        elif self.low is not None and self.high is not None:
            found = f"{self.low:g}..{self.high:g}"
        elif self.low is not None:
            found = f">= {self.low:g}"
        else:
            found = ""
        if self.optional:
            kind = KIND_NAMES[self.type]
            found = ", ".join(part for part in (kind + (" (comma-separated)" if self.comma_list else ""), found, "or not set")
                              if part)
        return found

    def problem(self, value) -> str:
        """Why `value` is no value of this setting ('' when it is one), by its declared range and choices. The runner's
        own are RunnerOptions' to say; these are the node's fields'."""
        if value is None and self.optional:
            return ""
        if self.type in (int, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                return f"{self.name} must be a{' finite' if self.type is float else 'n integer'} number, got {value!r}"
            if self.low is not None and self.high is not None and not self.low <= value <= self.high:
                return f"{self.name} must be a number in {self.low:g}..{self.high:g}, got {value!r}"
            if self.low is not None and value < self.low:
                return f"{self.name} must be >= {self.low:g}, got {value!r}"
        if self.choices and value not in self.choices:
            return f"{self.name} must be one of {', '.join(self.choices)}, got {value!r}"
        return ""


def _without_none(annotation) -> tuple[object, bool]:
    args = typing.get_args(annotation)
    if type(None) in args:
        (inner,) = [a for a in args if a is not type(None)]
        return inner, True
    return annotation, False


def _settings(config: type, group: str | None = None) -> list[Setting]:
    hints = typing.get_type_hints(config)
    found = []
    for f in fields(config):
        if not f.metadata.get("cli", True) or not f.init:  # an application's setting, no command's (nor a node's)
            continue
        annotation, optional = _without_none(hints[f.name])
        if dataclasses.is_dataclass(annotation):
            found += _settings(annotation, f.name)
            continue
        comma_list = typing.get_origin(annotation) is tuple
        kind = typing.get_args(annotation)[0] if comma_list else annotation
        if kind not in (bool, int, float, str):
            raise TypeError(f"{config.__name__}.{f.name}: no ROS parameter type for {annotation}")
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        found.append(Setting(f.name, group, kind, default, f.metadata["help"], bool(f.metadata.get("live")), optional,
                             comma_list, f.metadata.get("min"), f.metadata.get("max"), tuple(f.metadata.get("choices", ()))))
    return found


SETTINGS: tuple[Setting, ...] = tuple(_settings(NodeOptions))
BY_NAME = {setting.name: setting for setting in SETTINGS}
assert len(BY_NAME) == len(SETTINGS), "two settings under one parameter name"
