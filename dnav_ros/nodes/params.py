"""Dataclass configs as ROS parameters: one source of defaults, descriptions from field metadata.

ROS-free except for the node passed in, so a config dataclass can be declared by any node.
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

from dnav_ros.config import from_dict

T = TypeVar("T")


def declare_config(node: Any, cls: type[T]) -> T:
    """Declare every field of ``cls`` as a read-only parameter of ``node`` and build ``cls``.

    Values come from the node's overrides (``--params-file``, ``-p``) or the dataclass defaults;
    tuples become float arrays (ROS parameters are typed: a YAML ``3`` is not a double, so
    float fields take ints too). The dataclass then validates the whole set.
    """
    from rcl_interfaces.msg import ParameterDescriptor

    defaults = cls()
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        default = getattr(defaults, f.name)
        if isinstance(default, tuple):
            default = [float(v) for v in default]
        descriptor = ParameterDescriptor(
            description=f.metadata.get("doc", ""),
            read_only=True,
            dynamic_typing=isinstance(default, float),
        )
        value = node.declare_parameter(f.name, default, descriptor).value
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        values[f.name] = value
    return from_dict(cls, values, where=node.get_name())
