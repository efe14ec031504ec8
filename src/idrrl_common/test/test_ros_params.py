"""The shared dataclass <-> ROS parameter mapping (idrrl_common.ros_params)."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest
import rclpy
from rcl_interfaces.msg import ParameterType
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter

from idrrl_common.errors import ConfigError
from idrrl_common.ros_params import (
    DECIMAL_POINT_HINT,
    NONE_NOTE,
    ParamSpec,
    declare,
    declare_all,
    descriptor,
    from_ros_value,
    invalid_parameter,
    item_type,
    ros_type_name,
    specs_from_dataclass,
    to_ros_value,
)
from idrrl_common.validation import doc


@dataclass(frozen=True)
class Tiles:
    n_tilings: int = doc('Number of tilings.', default=16, low=1, high=64)
    widths: tuple[float, ...] = doc('Tile widths.', default=(0.5, 0.25))


@dataclass(frozen=True)
class Sample:
    mode: str = doc('Mode.', default='fast')
    enabled: bool = doc('On or off.', default=True)
    alpha: float = doc('Learning rate.', default=0.1, low=0.0, high=1.0)
    seed: int = doc('Seed (no upper bound: no range).', default=0, low=0)
    r_max: float | None = doc('Largest reward, None: none.', default=None)
    tiles: Tiles = doc('Tile coding.', default_factory=lambda: Tiles(n_tilings=8))
    note: str = field(default='', metadata={'text': 'Under another key.'})


SPECS = {spec.name: spec for spec in specs_from_dataclass(Sample)}


@pytest.fixture
def node_factory(context: Context) -> Iterator[Any]:
    made: list[Node] = []

    def make(*overrides: Parameter) -> Node:
        made.append(rclpy.create_node('ros_params_probe', context=context,
                                      parameter_overrides=list(overrides)))
        return made[-1]

    yield make
    for node in made:
        node.destroy_node()


# --- specs from a dataclass --------------------------------------------------------------------

def test_every_leaf_field_is_a_spec_nested_ones_dotted_in_field_order() -> None:
    assert list(SPECS) == ['mode', 'enabled', 'alpha', 'seed', 'r_max', 'tiles.n_tilings',
                           'tiles.widths', 'note']
    assert [SPECS[n].ptype for n in SPECS] == [str, bool, float, int, float, int,
                                                tuple[float, ...], str]
    assert all(spec.read_only for spec in SPECS.values())


def test_defaults_come_from_the_instance_nested_ones_from_the_parents() -> None:
    assert SPECS['mode'].default == 'fast' and SPECS['r_max'].default is None
    assert SPECS['tiles.n_tilings'].default == 8  # the parent's default_factory, not Tiles()
    assert SPECS['tiles.widths'].default == (0.5, 0.25)


def test_descriptions_and_ranges_come_from_the_metadata() -> None:
    assert SPECS['alpha'].description == 'Learning rate.' and SPECS['alpha'].range == (0.0, 1.0)
    assert SPECS['tiles.n_tilings'].range == (1, 64)
    assert SPECS['seed'].range is None  # only one bound given
    assert SPECS['mode'].range is None
    assert SPECS['note'].description == ''  # no 'help'
    assert SPECS['r_max'].optional and not SPECS['alpha'].optional
    assert SPECS['r_max'].description == 'Largest reward, None: none.' + NONE_NOTE


def test_prefix_and_help_key() -> None:
    specs = {s.name: s for s in specs_from_dataclass(Sample, prefix='x.', help_key='text')}
    assert 'x.tiles.widths' in specs and 'tiles.widths' not in specs
    assert specs['x.note'].description == 'Under another key.'
    assert specs['x.mode'].description == ''


def test_a_field_without_a_ros_form_is_refused() -> None:
    @dataclass(frozen=True)
    class OptionalInt:
        count: int | None = None

    @dataclass(frozen=True)
    class Mixed:
        value: int | str = 0

    @dataclass(frozen=True)
    class Mapping:
        table: dict[str, int] = field(default_factory=dict)

    with pytest.raises(TypeError, match='only a float may be optional'):
        specs_from_dataclass(OptionalInt)
    with pytest.raises(TypeError, match='union of several types'):
        specs_from_dataclass(Mixed)
    with pytest.raises(TypeError, match='no ROS parameter form'):
        specs_from_dataclass(Mapping)
    with pytest.raises(TypeError, match='no ROS parameter form'):
        ParamSpec('pair', tuple[float, int], (0.0, 1))
    with pytest.raises(TypeError, match='only a float may be optional'):
        ParamSpec('xs', tuple[float, ...], (), optional=True)


# --- values ------------------------------------------------------------------------------------

@pytest.mark.parametrize(('value', 'ptype'), [
    (True, bool), (3, int), (0.25, float), ('text', str), ((1.0, 2.0), tuple[float, ...]),
    (['/a', '/b'], list[str]), ((), tuple[int, ...]),
])
def test_values_round_trip(value: Any, ptype: Any) -> None:
    ros = to_ros_value(value, ptype)
    assert not isinstance(ros, tuple)  # ROS arrays are lists
    back = from_ros_value(ros, ptype)
    assert back == value and type(back) is type(value)


def test_none_is_nan_for_an_optional_float_only() -> None:
    assert math.isnan(to_ros_value(None, float))
    assert from_ros_value(math.nan, float, optional=True) is None
    assert from_ros_value(2.5, float, optional=True) == 2.5
    assert math.isnan(from_ros_value(math.nan, float))  # not optional: NaN stays NaN
    with pytest.raises(TypeError, match='None has no ROS form'):
        to_ros_value(None, int)


def test_an_array_read_back_from_rclpy_is_the_spec_container() -> None:
    import array

    assert from_ros_value(array.array('d', [1.0, 2.0]), tuple[float, ...]) == (1.0, 2.0)


def test_type_names() -> None:
    assert [ros_type_name(t) for t in (bool, int, float, str)] == [
        'bool', 'integer', 'double', 'string']
    assert ros_type_name(tuple[float, ...]) == 'double[]'
    assert ros_type_name(list[str]) == 'string[]'
    assert item_type(tuple[float, ...]) is float and item_type(int) is int


# --- descriptors -------------------------------------------------------------------------------

@pytest.mark.parametrize(('ptype', 'expected'), [
    (bool, ParameterType.PARAMETER_BOOL), (int, ParameterType.PARAMETER_INTEGER),
    (float, ParameterType.PARAMETER_DOUBLE), (str, ParameterType.PARAMETER_STRING),
    (tuple[float, ...], ParameterType.PARAMETER_DOUBLE_ARRAY),
    (list[str], ParameterType.PARAMETER_STRING_ARRAY),
    (tuple[int, ...], ParameterType.PARAMETER_INTEGER_ARRAY),
    (tuple[bool, ...], ParameterType.PARAMETER_BOOL_ARRAY),
])
def test_descriptor_type(ptype: Any, expected: int) -> None:
    assert descriptor(ParamSpec('p', ptype, ptype())).type == expected


def test_descriptor_fields_and_ranges() -> None:
    desc = descriptor(SPECS['alpha'])
    assert (desc.name, desc.description, desc.read_only) == ('alpha', 'Learning rate.', True)
    (fp,) = desc.floating_point_range
    assert (fp.from_value, fp.to_value, fp.step) == (0.0, 1.0, 0.0)
    assert not desc.integer_range and desc.additional_constraints == ''
    (ir,) = descriptor(SPECS['tiles.n_tilings']).integer_range
    assert (ir.from_value, ir.to_value, ir.step) == (1, 64, 1)
    free = descriptor(ParamSpec('mode', str, 'a', read_only=False, constraints='one of a, b'))
    assert not free.read_only and free.additional_constraints == 'one of a, b'


def test_a_range_on_a_type_without_one_is_ignored() -> None:
    for spec in (ParamSpec('flag', bool, True, range=(0, 1)),
                 ParamSpec('xs', tuple[float, ...], (0.5,), range=(0.0, 1.0))):
        desc = descriptor(spec)
        assert not desc.integer_range and not desc.floating_point_range


# --- declaring on a node -----------------------------------------------------------------------

def test_declare_all_returns_python_values_and_keeps_the_descriptors(node_factory: Any) -> None:
    node = node_factory()
    values = declare_all(node, SPECS.values())
    assert values == {'mode': 'fast', 'enabled': True, 'alpha': 0.1, 'seed': 0, 'r_max': None,
                      'tiles.n_tilings': 8, 'tiles.widths': (0.5, 0.25), 'note': ''}
    assert math.isnan(node.get_parameter('r_max').value)  # ROS holds NaN for None
    assert node.get_parameter('tiles.widths').type_ == Parameter.Type.DOUBLE_ARRAY
    desc = node.describe_parameter('alpha')
    assert desc.read_only and desc.description == 'Learning rate.'
    assert desc.floating_point_range[0].to_value == 1.0


def test_declare_all_takes_the_given_values(node_factory: Any) -> None:
    node = node_factory(Parameter('r_max', value=2.0), Parameter('tiles.widths', value=[1.0]),
                        Parameter('alpha', value=1.0), Parameter('use_sim_time', value=True))
    values = declare_all(node, SPECS.values())
    assert values['r_max'] == 2.0 and values['tiles.widths'] == (1.0,)
    assert values['alpha'] == 1.0  # the range is inclusive


@pytest.mark.parametrize(('override', 'match'), [
    (Parameter('alpha', value=1), r"invalid parameter alpha: .*'INTEGER', expecting type "
                                  r"'DOUBLE'.*" + re.escape(DECIMAL_POINT_HINT)),
    (Parameter('tiles.widths', value=[1, 2]), r'invalid parameter tiles.widths: .*decimal point'),
    (Parameter('tiles.n_tilings', value=65), r'invalid parameter tiles.n_tilings: .*out of range'),
    (Parameter('mode', value=3), r'invalid parameter mode: .*expecting type .STRING.: mode$'),
    (Parameter('seed', Parameter.Type.NOT_SET, None),
     r"invalid parameter seed: The parameter 'seed' is not initialized"),
])
def test_a_refused_value_is_a_config_error_naming_the_parameter(
        node_factory: Any, override: Parameter, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        declare_all(node_factory(override), SPECS.values())


def test_the_decimal_point_hint_is_for_a_wrong_type_unless_asked_for_ranges(
        node_factory: Any) -> None:
    with pytest.raises(ConfigError, match='out of range') as plain:
        declare_all(node_factory(Parameter('alpha', value=1.5)), SPECS.values())
    assert DECIMAL_POINT_HINT not in str(plain.value)

    def hinted(spec: ParamSpec, err: Exception) -> Exception:
        return invalid_parameter(spec, err, hint_out_of_range=True)

    with pytest.raises(ConfigError, match='out of range') as hint:
        declare_all(node_factory(Parameter('alpha', value=1.5)), SPECS.values(), error=hinted)
    assert str(hint.value).endswith(DECIMAL_POINT_HINT)


def test_the_error_factory_makes_the_exception(node_factory: Any) -> None:
    class Refused(Exception):
        pass

    def refuse(spec: ParamSpec, err: Exception) -> Exception:
        return Refused(f'{spec.name}: {type(err).__name__}')

    with pytest.raises(Refused, match='^mode: InvalidParameterTypeException$') as exc_info:
        declare_all(node_factory(Parameter('mode', value=1)), SPECS.values(), error=refuse)
    assert exc_info.value.__cause__ is not None  # rclpy's exception is kept


def test_an_unknown_name_is_refused_after_declaring(node_factory: Any) -> None:
    node = node_factory(Parameter('alpah', value=0.5))
    with pytest.raises(ConfigError, match=r"unknown parameter 'alpah' \(did you mean 'alpha'"):
        declare_all(node, SPECS.values())
    assert node.has_parameter('note')  # every spec was declared first


def test_declare_one_raises_rclpys_exception(node_factory: Any) -> None:
    from rclpy.exceptions import InvalidParameterTypeException, ParameterUninitializedException

    node = node_factory(Parameter('alpha', value='x'), Parameter('seed', Parameter.Type.NOT_SET,
                                                                 None))
    assert declare(node, SPECS['r_max']) is None
    with pytest.raises(InvalidParameterTypeException):
        declare(node, SPECS['alpha'])
    with pytest.raises(ParameterUninitializedException):
        declare(node, SPECS['seed'])


def test_a_spec_is_a_frozen_dataclass_that_subclasses_can_extend() -> None:
    @dataclass(frozen=True, kw_only=True)
    class Checked(ParamSpec):
        expected: str

    spec = Checked('x', float, 1.0, expected='a number', range=(0.0, 2.0))
    assert descriptor(spec).floating_point_range[0].to_value == 2.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.name = 'y'  # type: ignore[misc]  # frozen: the assignment is the test


# --- import contract ---------------------------------------------------------------------------

def test_the_module_imports_without_ros() -> None:
    code = ('import json, sys, idrrl_common.ros_params; '
            "print(json.dumps([m for m in ('rclpy', 'rcl_interfaces') if m in sys.modules]))")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=60, check=True)
    assert json.loads(out.stdout) == []
