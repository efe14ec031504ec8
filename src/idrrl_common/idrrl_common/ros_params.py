"""One mapping between config dataclasses and ROS parameters, for every node.

A node's parameters are :class:`ParamSpec` objects: built from the fields of a config dataclass
(:func:`specs_from_dataclass`: each field's type and default, and the ``metadata['help']`` and
``metadata['range']`` that :func:`idrrl_common.validation.doc` writes) or written out by the
node. :func:`declare_all` declares them on the node, each read-only with its
:func:`descriptor`, reads the values back in their Python form, and refuses the parameter names
the node does not declare (:func:`idrrl_common.params.check_parameter_names`).

Values. A ROS parameter holds a bool, an int, a float, a str or an array of one of them: never
None and never a tuple (:func:`to_ros_value`, :func:`from_ros_value`):

* an optional field (``float | None``) is a double, NaN standing for None (its description
  says so); an optional field of another type has no ROS form and is refused;
* a tuple field (``tuple[float, ...]``) is an array, read back as a tuple (a ``list[...]``
  one as a list);
* a parameter given no value at all (``-p name:=[]`` or ``name: []`` in a parameters file,
  which rcl makes NOT_SET: an empty list has no type) is invalid.

The pure parts import no ROS; :func:`descriptor`, :func:`declare`, :func:`declare_all` and
:func:`invalid_parameter` import ``rcl_interfaces`` / ``rclpy`` when called.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Iterable
from dataclasses import KW_ONLY, dataclass
from typing import TYPE_CHECKING, Any

from idrrl_common.errors import ConfigError
from idrrl_common.params import check_parameter_names

if TYPE_CHECKING:
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.node import Node

SCALAR_TYPES: tuple[type, ...] = (bool, int, float, str)
"""The Python types of a ROS parameter's value, or of its array's items."""

_TYPE_NAMES = {bool: 'bool', int: 'integer', float: 'double', str: 'string'}
_ARRAY_TYPES = (tuple, list)

NONE_NOTE = ' (NaN stands for None.)'
"""Appended to the description of an optional field (:func:`specs_from_dataclass`)."""

DECIMAL_POINT_HINT = ' (write floating-point values with a decimal point, e.g. 1.0)'
"""Appended by :func:`invalid_parameter` when a double was given another type (``-p x:=1``)."""


def _array_parts(ptype: Any) -> tuple[type, type] | None:
    """``(tuple, float)`` for ``tuple[float, ...]``, ``(list, str)`` for ``list[str]``; None for
    a scalar type."""
    origin = typing.get_origin(ptype)
    if origin not in _ARRAY_TYPES:
        return None
    args = [a for a in typing.get_args(ptype) if a is not Ellipsis]
    if len(args) != 1 or args[0] not in SCALAR_TYPES:
        msg = f'{ptype} has no ROS parameter form: expected e.g. tuple[float, ...] or list[str]'
        raise TypeError(msg)
    return origin, args[0]


def item_type(ptype: Any) -> type:
    """The scalar type of a parameter: ``ptype`` itself, or its items' type for an array."""
    parts = _array_parts(ptype)
    if parts is not None:
        return parts[1]
    if ptype not in SCALAR_TYPES:
        msg = (f'{ptype!r} has no ROS parameter form: expected one of bool, int, float, str, or '
               'a tuple[...] / list[...] of one of them')
        raise TypeError(msg)
    return typing.cast('type', ptype)


def ros_type_name(ptype: Any) -> str:
    """The ROS name of the parameter type: ``bool``, ``integer``, ``double``, ``string``, or
    that name and ``[]`` for an array (``double[]``)."""
    name = _TYPE_NAMES[item_type(ptype)]
    return f'{name}[]' if _array_parts(ptype) is not None else name


@dataclass(frozen=True)
class ParamSpec:
    """One ROS parameter of a node: its name, type and default, and what its descriptor says.

    Raises:
        TypeError: ``ptype`` has no ROS form, or ``optional`` is set for a type other than float.
    """

    name: str
    """The parameter's name, dotted for a nested config field (``q.tiles.n_tilings``)."""
    ptype: Any
    """bool, int, float or str, or an array of one of them: ``tuple[float, ...]`` (read back as a
    tuple) or ``list[str]`` (read back as a list)."""
    default: Any
    """The default in Python form (None for an optional field, a tuple for a tuple field)."""
    _: KW_ONLY
    description: str = ''
    read_only: bool = True
    range: tuple[float, float] | None = None
    """``(low, high)``, inclusive, stated in the descriptor (and so enforced by rclpy) for an
    int or float parameter; ignored for any other type."""
    optional: bool = False
    """None is a value (float only): NaN in ROS."""
    constraints: str = ''
    """The descriptor's ``additional_constraints``, a text for humans (not checked here)."""

    def __post_init__(self) -> None:
        item_type(self.ptype)  # refuses a type ROS cannot hold
        if self.optional and self.ptype is not float:
            msg = (f'parameter {self.name}: only a float may be optional (NaN stands for None), '
                   f'not {self.ptype}')
            raise TypeError(msg)


def _base_type(ftype: Any) -> tuple[Any, bool]:
    """``(type, optional)`` of a field type such as ``float | None``."""
    if typing.get_origin(ftype) in (typing.Union, types.UnionType):
        args = typing.get_args(ftype)
        rest = [a for a in args if a is not type(None)]
        if len(rest) != 1:
            msg = f'{ftype} has no ROS parameter form: a union of several types'
            raise TypeError(msg)
        return rest[0], type(None) in args
    return ftype, False


def specs_from_dataclass(cls: type, *, prefix: str = '', help_key: str = 'help'
                         ) -> tuple[ParamSpec, ...]:
    """One read-only :class:`ParamSpec` per leaf field of the config dataclass ``cls``.

    A field whose type is a dataclass contributes its own fields under ``name.`` (dotted names:
    ``q.tiles.n_tilings``). Each spec's default is the field's value in ``cls()`` (which must
    build with the defaults alone; a nested field's, in its parent's default), its description
    ``metadata[help_key]`` (empty without one; :data:`NONE_NOTE` appended for an optional
    field) and its range ``metadata['range']`` when both bounds are given.

    Args:
        cls: A dataclass whose fields all have defaults.
        prefix: Put before every name (``'feedback.'``).
        help_key: The metadata key holding a field's description.

    Returns:
        The specs in field order, nested fields in place.

    Raises:
        TypeError: A field's type has no ROS form (:class:`ParamSpec`).
    """
    return _specs(cls, cls(), prefix, help_key)


def _specs(cls: type, defaults: object, prefix: str, help_key: str) -> tuple[ParamSpec, ...]:
    hints = typing.get_type_hints(cls)
    out: list[ParamSpec] = []
    for f in dataclasses.fields(typing.cast('Any', cls)):
        ftype, optional = _base_type(hints[f.name])
        value = getattr(defaults, f.name)
        name = prefix + f.name
        if isinstance(ftype, type) and dataclasses.is_dataclass(ftype):
            out.extend(_specs(ftype, value, name + '.', help_key))
            continue
        description = str(f.metadata.get(help_key, ''))
        low, high = f.metadata.get('range', (None, None))
        out.append(ParamSpec(name, ftype, value,
                             description=(description + NONE_NOTE) if optional else description,
                             range=None if low is None or high is None else (low, high),
                             optional=optional))
    return tuple(out)


def to_ros_value(value: Any, ptype: Any) -> Any:
    """``value`` as a ROS parameter holds it: None as NaN (a float only), a tuple as a list.

    Raises:
        TypeError: ``value`` is None and ``ptype`` is not float.
    """
    if value is None:
        if ptype is not float:
            msg = f'None has no ROS form as {ptype}: only an optional float (NaN)'
            raise TypeError(msg)
        return math.nan
    if isinstance(value, tuple):
        return list(value)
    return value


def from_ros_value(value: Any, ptype: Any, *, optional: bool = False) -> Any:
    """A ROS parameter's value in Python form: NaN as None for an ``optional`` float, an array
    as ``ptype``'s tuple or list; anything else as it is."""
    if optional and isinstance(value, float) and math.isnan(value):
        return None
    parts = _array_parts(ptype)
    if parts is not None:
        return parts[0](value)
    return value


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """The ROS descriptor of ``spec``: name, type, description, read-only, additional
    constraints, and its range (an IntegerRange of step 1, a FloatingPointRange of step 0)."""
    from rcl_interfaces.msg import (
        FloatingPointRange,
        IntegerRange,
        ParameterDescriptor,
        ParameterType,
    )

    scalar = item_type(spec.ptype)
    array = _array_parts(spec.ptype) is not None
    type_word = {bool: 'BOOL', int: 'INTEGER', float: 'DOUBLE', str: 'STRING'}[scalar]
    desc = ParameterDescriptor(
        name=spec.name,
        type=getattr(ParameterType, f'PARAMETER_{type_word}' + ('_ARRAY' if array else '')),
        description=spec.description, read_only=spec.read_only,
        additional_constraints=spec.constraints)
    if spec.range is not None and not array:
        low, high = spec.range
        if scalar is int:
            desc.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
        elif scalar is float:
            desc.floating_point_range = [
                FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
    return desc


def declare(node: Node, spec: ParamSpec) -> Any:
    """Declare ``spec`` on ``node`` (its default, its :func:`descriptor`) and return the value,
    the default or the one the node was given, in Python form (:func:`from_ros_value`).

    Raises:
        rclpy.exceptions.ParameterException: rclpy refused the value given (wrong type, out of
            range: ``InvalidParameterTypeException``, ``InvalidParameterValueException``), or
            it was given none (NOT_SET: ``ParameterUninitializedException``).
    """
    from rclpy.exceptions import ParameterUninitializedException
    from rclpy.parameter import Parameter

    param = node.declare_parameter(spec.name, to_ros_value(spec.default, spec.ptype),
                                   descriptor(spec))
    if param.type_ == Parameter.Type.NOT_SET:
        raise ParameterUninitializedException(spec.name)
    return from_ros_value(param.value, spec.ptype, optional=spec.optional)


def invalid_parameter(spec: ParamSpec, err: Exception, *,
                      hint_out_of_range: bool = False) -> ConfigError:
    """``ConfigError('invalid parameter NAME: ERR')`` for a value rclpy refused, and
    :data:`DECIMAL_POINT_HINT` if a double (or double array) was given another type.

    Args:
        spec: The parameter.
        err: rclpy's exception.
        hint_out_of_range: Append the hint also when a double's value was refused
            (``InvalidParameterValueException``: out of its range).

    Returns:
        The error to raise.
    """
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

    hinted: tuple[type[Exception], ...] = (
        (InvalidParameterTypeException, InvalidParameterValueException) if hint_out_of_range
        else (InvalidParameterTypeException,))
    hint = (DECIMAL_POINT_HINT if item_type(spec.ptype) is float and isinstance(err, hinted)
            else '')
    return ConfigError(f'invalid parameter {spec.name}: {err}{hint}')


def declare_all(node: Node, specs: Iterable[ParamSpec], *,
                error: Callable[[ParamSpec, Exception], Exception] = invalid_parameter
                ) -> dict[str, Any]:
    """Declare every spec on ``node`` in order (:func:`declare`), then refuse the names it was
    given but does not declare (:func:`idrrl_common.params.check_parameter_names`).

    Args:
        node: The rclpy node, before it reads any parameter.
        specs: Its parameters.
        error: Makes the exception raised for a value rclpy refused, from the spec and rclpy's
            exception (default: :func:`invalid_parameter`).

    Returns:
        Name -> value in Python form, in the order of ``specs``.

    Raises:
        Exception: ``error``'s, for the first parameter whose value rclpy refused.
        ConfigError: A parameter name the node does not declare.
    """
    from rclpy.exceptions import ParameterException

    values: dict[str, Any] = {}
    for spec in specs:
        try:
            values[spec.name] = declare(node, spec)
        except ParameterException as err:
            raise error(spec, err) from err
    check_parameter_names(node)
    return values
