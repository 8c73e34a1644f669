"""NodeOptions as ROS parameters: each setting (options.py: a field of NodeOptions, RunnerOptions or OutputOptions)
declared under its field's name with its field's default and help (the descriptor's description, its range the
descriptor's additional constraints), the command line's BUNDLE as the default of `bundle`, any `--ros-args -p` or
parameter file above it; and one callback that takes or refuses every change.

A field whose default is None is declared with no value (ROS's "not set"), typed dynamically: ROS refuses to read
a statically typed parameter without a value (`ros2 param get` and `dump` would fail on it), so the type is this
callback's to check, as it is for a float, which takes an integer too (`-p slop:=0`); a running node refuses to unset
one (ROS would undeclare it). A comma-separated string is a tuple field's value (`providers:=openvino,cpu`).

A value is refused with the reason NodeOptions gives (a number out of range, a choice not among the choices); a
setting that is read when the node starts is refused on a running node with "restart the node"; a change that is
taken is picked up by the node's loop before its next frame (`pending`).
"""

from __future__ import annotations

import threading

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException, ParameterException

from .options import BY_NAME, KIND_NAMES, SETTINGS, NodeOptions, Setting


class ParameterError(ValueError):
    """A parameter the node cannot start with; the message names it and says why."""


def ros_value(setting: Setting, value):
    """A field's value as its parameter holds it (None: not set)."""
    if setting.comma_list and value is not None:
        return ",".join(value)
    return value


def field_value(setting: Setting, value):
    """A parameter's value as its field takes it, or a TypeError saying what the parameter takes."""
    if value is None:
        if setting.optional:
            return None
        raise TypeError(f"{setting.name} takes {KIND_NAMES[setting.type]}, got no value")
    if setting.type is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, setting.type) or (setting.type is not bool and isinstance(value, bool)):
        raise TypeError(f"{setting.name} takes {KIND_NAMES[setting.type]}, got {value!r}")
    if setting.comma_list:
        return tuple(item.strip() for item in value.split(",") if item.strip()) or None
    return value


class NodeParameters:
    def __init__(self, node, defaults: NodeOptions):
        self.node, self.options = node, defaults
        self.started = False
        self._lock = threading.Lock()
        self._pending: NodeOptions | None = None
        node.add_on_set_parameters_callback(self._on_set)
        for setting in SETTINGS:
            value = ros_value(setting, defaults.value(setting.name))
            # floats take integers too (-p slop:=0), and an unset value is read back: typed dynamically, checked here
            dynamic = setting.type is float or setting.optional
            descriptor = ParameterDescriptor(description=setting.help, additional_constraints=setting.constraints,
                                             dynamic_typing=dynamic, read_only=False)
            try:
                node.declare_parameter(setting.name, value, descriptor)
            except InvalidParameterValueException as error:
                raise ParameterError(f"parameter {setting.name}: {_reason(error, setting.name)}") from None
            except (InvalidParameterTypeException, ParameterException) as error:
                raise ParameterError(f"parameter {setting.name}: takes {KIND_NAMES[setting.type]} "
                                     f"({_reason(error, setting.name)})") from None
        self.started = True

    def _on_set(self, parameters) -> SetParametersResult:
        with self._lock:
            current = self._pending or self.options
            changes = {}
            for parameter in parameters:
                setting = BY_NAME.get(parameter.name)
                if setting is None:
                    continue  # the node's own (use_sim_time, ...)
                if self.started and parameter.value is None:
                    return SetParametersResult(successful=False, reason=f"{setting.name} cannot be unset on a running node: "
                                                                        "restart the node without it")
                try:
                    value = field_value(setting, parameter.value)
                except TypeError as error:
                    return SetParametersResult(successful=False, reason=str(error))
                if self.started and not setting.live and value != current.value(setting.name):
                    return SetParametersResult(successful=False, reason=f"{setting.name} is read when the node starts: "
                                                                        "restart the node to change it")
                changes[setting.name] = value
            try:
                candidate = current.replace(**changes)
            except ValueError as error:
                return SetParametersResult(successful=False, reason=str(error))
            if self.started:
                self._pending = candidate
            else:
                self.options = candidate
            return SetParametersResult(successful=True)

    def pending(self) -> NodeOptions | None:
        """The options a `ros2 param set` changed since the last call (None: no change)."""
        with self._lock:
            changed, self._pending = self._pending, None
            if changed is not None:
                self.options = changed
            return changed


def _reason(error: Exception, name: str) -> str:
    """rclpy's message without its wrapping: 'Invalid parameter value (...) for parameter. Reason: WHY: NAME'."""
    text = error.args[0] if error.args and isinstance(error.args[0], str) else str(error)
    text = text.removesuffix(f": {name}")
    return text.split("Reason: ", 1)[-1]
