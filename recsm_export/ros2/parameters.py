"""NodeOptions as ROS parameters: each field declared under its own name (the command line's BUNDLE as the default
of `bundle`, any `--ros-args -p` or parameter file above it), and one callback that takes or refuses every change.

A value is refused with the reason NodeOptions gives (a number out of range, a choice not among the choices); a
setting that is read when the node starts is refused on a running node with "restart the node"; a change that is
taken is picked up by the node's loop before its next frame (`pending`).
"""

from __future__ import annotations

import dataclasses
import threading

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException, ParameterException

from .options import NodeOptions


class ParameterError(ValueError):
    """A parameter the node cannot start with; the message names it and says why."""


class NodeParameters:
    def __init__(self, node, defaults: NodeOptions):
        self.node, self.options = node, defaults
        self.started = False
        self._lock = threading.Lock()
        self._pending: NodeOptions | None = None
        node.add_on_set_parameters_callback(self._on_set)
        for field in dataclasses.fields(NodeOptions):
            value = getattr(defaults, field.name)
            # floats take integers too (-p slop:=0): typed dynamically, checked by the callback
            descriptor = ParameterDescriptor(description=field.metadata["help"], dynamic_typing=isinstance(value, float),
                                             read_only=False)
            try:
                node.declare_parameter(field.name, value, descriptor)
            except InvalidParameterValueException as error:
                raise ParameterError(f"parameter {field.name}: {_reason(error)}") from None
            except (InvalidParameterTypeException, ParameterException) as error:
                raise ParameterError(f"parameter {field.name}: takes a {type(value).__name__} "
                                     f"({type(error).__name__}: {error})") from None
        self.started = True

    def _on_set(self, parameters) -> SetParametersResult:
        with self._lock:
            current = self._pending or self.options
            changes = {}
            for parameter in parameters:
                name, value = parameter.name, parameter.value
                if name not in current.values():
                    continue  # the node's own (use_sim_time, ...)
                expected = type(getattr(current, name))
                if expected is float and isinstance(value, int) and not isinstance(value, bool):
                    value = float(value)
                if not isinstance(value, expected) or (expected is not bool and isinstance(value, bool)):
                    return SetParametersResult(successful=False, reason=f"{name} takes a {expected.__name__}, got {value!r}")
                if self.started and not NodeOptions.live(name) and value != getattr(current, name):
                    return SetParametersResult(successful=False, reason=f"{name} is read when the node starts: restart the node "
                                                                        "to change it")
                changes[name] = value
            try:
                candidate = dataclasses.replace(current, **changes)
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


def _reason(error: Exception) -> str:
    text = error.args[0] if error.args and isinstance(error.args[0], str) else str(error)
    return text.split("Reason: ", 1)[-1]
