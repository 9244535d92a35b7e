"""ROS parameters of a node from the table of :mod:`cbf_safety.experiment.parameters`.

Declared with descriptors and ranges, checked on every set (at start and at run time, where
safety limits may only be tightened), and applied through a callback.
"""

from __future__ import annotations

import array
import sys
from typing import Any, Callable

import numpy as np
import yaml
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

from cbf_safety.core.errors import CbfSafetyError, ConfigError, one_line
from cbf_safety.experiment.parameters import ParameterSpec, specs_for, tightened


def plain_value(value: Any) -> Any:
    """Return a parameter value as plain Python (lists for ROS arrays)."""
    if isinstance(value, (array.array, np.ndarray, tuple)):
        return [v.item() if isinstance(v, np.generic) else v for v in value]
    return value


def parameter_descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    """Build the ROS descriptor of one parameter of the table.

    Scalars get a ``FloatingPointRange`` or ``IntegerRange`` (which rclpy enforces, also for
    overrides at start); arrays carry their per-element bounds in ``additional_constraints``
    (ROS ranges apply to scalars only). A strict lower bound is noted there too: ROS ranges
    are inclusive, so the node's on-set check refuses the bound itself.
    """
    descriptor = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    kind = type(spec.default)
    bounded = spec.low is not None or spec.high is not None
    low = spec.low if spec.low is not None else -sys.float_info.max
    high = spec.high if spec.high is not None else sys.float_info.max
    if bounded and kind is float:
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(low), to_value=float(high), step=0.0)]
    elif bounded and kind is int:
        descriptor.integer_range = [IntegerRange(
            from_value=int(max(low, -2 ** 63)), to_value=int(min(high, 2 ** 63 - 1)), step=1)]
    notes = []
    if bounded:
        lower = '>' if spec.low_exclusive else '>='
        what = 'each value' if kind is list else 'value'
        if spec.low is not None:
            notes.append(f'{what} {lower} {spec.low:g}')
        if spec.high is not None:
            notes.append(f'{what} <= {spec.high:g}')
    if kind is float or kind is list and spec.default and isinstance(spec.default[0], float):
        notes.append('finite')
    if spec.choices:
        notes.append(f'one of {", ".join(spec.choices)}')
    if spec.read_only:
        notes.append('read-only (set at start)')
    descriptor.additional_constraints = ', '.join(notes)
    return descriptor


def command_line_values(arguments: list[str], node_name: str) -> dict[str, Any]:
    """Return the ``-p [node:]name:=value`` rules of ``arguments`` that apply to a node.

    Values are parsed as YAML, as rcl parses them. Only rules inside ``--ros-args`` (up to
    ``--``) count; a rule without a node prefix applies to every node.
    """
    values: dict[str, Any] = {}
    inside, expect_rule = False, False
    for token in arguments:
        if expect_rule:
            expect_rule = False
            target, _, text = token.partition(':=')
            node, _, name = target.rpartition(':')
            if name and (not node or node.lstrip('/') == node_name):
                try:
                    values[name] = yaml.safe_load(text)
                except yaml.YAMLError:
                    values[name] = text
        elif token == '--ros-args':
            inside = True
        elif token == '--':
            inside = False
        elif inside and token in ('-p', '--param'):
            expect_rule = True
    return values


COMMAND_LINE: list[str] = sys.argv
"""The arguments the node process was started with (set by :func:`spin_node`)."""

Validator = Callable[[dict[str, Any], set[str]], 'str | None']
Applier = Callable[[dict[str, Any], set[str]], None]


class NodeParameters:
    """A node's parameters from :mod:`cbf_safety.experiment.parameters`, checked and applied.

    Every parameter of ``specs_for(table)`` is declared with a descriptor built by
    :func:`parameter_descriptor`. Each change (at start from overrides and parameter files,
    and at run time through the parameter services) is checked in the on-set callback with
    ``spec.check``; a run-time change is then checked by :attr:`validator`
    ``(values, changed) -> reason or None`` (for checks that need several values or the
    core's own validation). A refusal returns its reason and keeps the old value. Accepted
    run-time changes reach the function given to :meth:`on_change` in the post-set callback.
    Checks across values at start are the node's: it builds its core configuration from
    :attr:`values`, which raises :class:`ConfigError`.

    A ``-p`` value on the command line is checked too before anything is declared: rcl
    silently drops one whose type differs from the parameter file's value for the same
    name (``-p a_max:=fast`` would run with the file's a_max), so such a value is refused
    here instead of ignored.

    Raises:
        ConfigError: At construction, when a start value is refused (one line, naming it).
    """

    def __init__(self, node: Node, table: str, arguments: list[str] | None = None) -> None:
        self._specs = {spec.name: spec for spec in specs_for(table)}
        self.validator: Validator | None = None
        self._apply: Applier | None = None
        self._refusal: str | None = None
        self.values: dict[str, Any] = {}
        given = command_line_values(COMMAND_LINE if arguments is None else arguments,
                                    node.get_name())
        for name, value in given.items():
            spec = self._specs.get(name)
            reason = spec.check(value) if spec is not None else None
            if reason:
                raise ConfigError(f'parameter refused: {reason} (-p {name}:=...)')
        node.add_on_set_parameters_callback(self._on_set)
        try:
            declared = node.declare_parameters('', [
                (spec.name, spec.default, parameter_descriptor(spec))
                for spec in self._specs.values()])
        except ParameterException as err:
            reason = self._refusal or ' '.join(str(err).split())
            raise ConfigError(f'parameter refused: {reason}') from None
        self.values = {p.name: plain_value(p.value) for p in declared}
        self.start = dict(self.values)
        """The start values (``tighten_only`` limits may not rise above them)."""
        node.add_post_set_parameters_callback(self._on_post_set)

    def __getitem__(self, name: str) -> Any:
        return self.values[name]

    def on_change(self, apply: Applier) -> None:
        """Register the function that applies accepted run-time changes."""
        self._apply = apply

    def _on_set(self, parameters: list[Parameter]) -> SetParametersResult:
        candidate = dict(self.values)
        changed = set()
        for parameter in parameters:
            spec = self._specs.get(parameter.name)
            if spec is None:
                continue
            value = plain_value(parameter.value)
            reason = spec.check(value)
            if not reason and self.values:  # at run time: safety limits only go down
                reason = tightened(spec, self.start[spec.name], value)
            if reason:
                self._refusal = reason
                return SetParametersResult(successful=False, reason=reason)
            candidate[parameter.name] = value
            changed.add(parameter.name)
        if self.values and changed and self.validator is not None:
            reason = self.validator(candidate, changed)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _on_post_set(self, parameters: list[Parameter]) -> None:
        changed = {p.name for p in parameters if p.name in self._specs}
        for parameter in parameters:
            if parameter.name in changed:
                self.values[parameter.name] = plain_value(parameter.value)
        if changed and self._apply is not None:
            self._apply(dict(self.values), changed)


def validated(build: Callable[[dict[str, Any]], Any]) -> Validator:
    """Turn a builder that raises ConfigError/ValueError into an on-set validator."""
    def validate(values: dict[str, Any], _changed: set[str]) -> str | None:
        try:
            build(values)
        except (CbfSafetyError, ValueError) as err:
            return one_line(err)
        return None
    return validate
