"""rclpy helpers every node uses: parameters, QoS, diagnostics, start-up and spin.

This module (and the ``*_node.py`` modules) are the only places rclpy is
imported; the callback logic lives in :mod:`.logic` and runs without ROS.

* Parameters: :func:`declare_groups` declares every leaf of the nodes' settings
  dataclasses with a ``ParameterDescriptor`` (description, range, constraints,
  read-only where a value cannot change while running), builds the settings from
  what the node was started with (a bad value stops the node with a one-line
  error naming the parameter) and installs an on-set-parameters callback that
  validates dynamic changes the same way and hands the new settings to the node.
* QoS (CONTRACTS.md): camera streams (images, camera_info, detections) use the
  sensor-data profile (best effort, depth 5, volatile); ``/uav/*`` and
  ``/diagnostics`` are reliable (depth 10); ``/tf_static`` is reliable and
  transient-local like tf2's static broadcaster.
* :func:`run_node` initialises rclpy, builds the node, spins it in a
  multi-threaded executor and turns :class:`~uav_camera_array.errors.UserError`
  into one fatal log line and exit code 2.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..config import ConfigError
from ..errors import UserError
from .params import Declaration, SettingsGroup, check_disjoint
from .qos import QOS, topic_qos

_FLOAT_MAX = sys.float_info.max
_INT_MAX = 2**63 - 1


def qos_profile(kind: str) -> QoSProfile:
    """The QoS of a stream kind of :data:`.qos.QOS` (``sensor``, ``reliable``, ``latched``)."""
    spec = QOS[kind]
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=spec.depth,
        reliability=(
            ReliabilityPolicy.BEST_EFFORT
            if spec.reliability == "best_effort"
            else ReliabilityPolicy.RELIABLE
        ),
        durability=(
            DurabilityPolicy.TRANSIENT_LOCAL
            if spec.durability == "transient_local"
            else DurabilityPolicy.VOLATILE
        ),
    )


def qos_for(topic: str) -> QoSProfile:
    """The QoS of a topic of the graph (:func:`.qos.topic_qos`)."""
    return qos_profile(topic_qos(topic))


def descriptor(decl: Declaration) -> ParameterDescriptor:
    """The ``ParameterDescriptor`` of one declaration (types are checked by the settings
    classes, which also accept ``1`` for ``1.0``, so the ROS type is dynamic)."""
    d = ParameterDescriptor(
        description=decl.description,
        additional_constraints=decl.constraints,
        read_only=decl.read_only,
        dynamic_typing=True,
    )
    if decl.min is not None or decl.max is not None:
        if decl.kind == "integer":
            lo = int(decl.min) if decl.min is not None else -_INT_MAX
            hi = int(decl.max) if decl.max is not None else _INT_MAX
            d.integer_range = [IntegerRange(from_value=lo, to_value=hi, step=0)]
        elif decl.kind == "double":
            lo = float(decl.min) if decl.min is not None else -_FLOAT_MAX
            hi = float(decl.max) if decl.max is not None else _FLOAT_MAX
            d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
    return d


class ParameterBinding:
    """Declares settings groups on a node and keeps them in step with parameter changes.

    ``on_change(group_index_to_settings)`` is called with the groups that changed
    (a dict ``{group: new settings}``) after a successful dynamic change; it may
    raise :class:`UserError` to reject the change.
    """

    def __init__(self, node: Node, groups: Sequence[SettingsGroup]) -> None:
        self.node = node
        self.groups = list(groups)
        self.on_change: Callable[[dict[SettingsGroup, Any]], None] | None = None
        self._declaring = True
        check_disjoint(self.groups)
        node.add_on_set_parameters_callback(self._on_set)
        values: dict[str, Any] = {}
        for group in self.groups:
            for decl in group.declarations:
                param = node.declare_parameter(decl.name, decl.default, descriptor(decl))
                values[decl.name] = decl.default if param.value is None else param.value
        self._declaring = False
        for group in self.groups:
            group.load(values)  # raises ConfigError naming the node and parameter

    def _on_set(self, params: list[Any]) -> SetParametersResult:
        if self._declaring:
            return SetParametersResult(successful=True)
        changes = {p.name: p.value for p in params}
        changed: dict[SettingsGroup, Any] = {}
        snapshot = [(g, dict(g.values), g.settings) for g in self.groups]
        try:
            for group in self.groups:
                if any(group.owns(n) for n in changes):
                    changed[group] = group.change(changes)
            if changed and self.on_change is not None:
                self.on_change(changed)
        except UserError as exc:
            for group, values, settings in snapshot:
                group.values, group.settings = values, settings
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)


def run_node(
    factory: Callable[[], Node], args: Sequence[str] | None = None, threads: int = 2
) -> int:
    """Initialise rclpy, build the node with ``factory`` and spin it until shutdown.

    Returns the process exit code: 0 after a normal shutdown (Ctrl-C included),
    2 when the node could not start because of bad input (a :class:`UserError`,
    logged as one line naming the parameter or file).
    """
    rclpy.init(args=list(args) if args is not None else None)
    node = None
    try:
        try:
            node = factory()
        except (UserError, ConfigError) as exc:
            get_logger("uav_camera_array").fatal(str(exc))
            return 2
        executor = MultiThreadedExecutor(num_threads=threads)
        executor.add_node(node)
        try:
            executor.spin()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        return 0
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
        rclpy.try_shutdown()


def ros_now(node: Node) -> Callable[[], float]:
    """The node's clock (ROS time, honouring use_sim_time) as float seconds."""
    clock = node.get_clock()
    return lambda: clock.now().nanoseconds * 1e-9
