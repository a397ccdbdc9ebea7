"""edgefbg_ros.params: field docs with their rule, and check_fields naming the field."""

import math
from dataclasses import dataclass, field

import pytest

from edgefbg_ros.errors import ConfigError, EdgefbgError, ParameterError
from edgefbg_ros.params import check_fields, doc, field_problem, rule_text


@dataclass
class Example:
    rate: float = field(default=1.0, metadata=doc('per second', gt=0.0))
    depth: int = field(default=1, metadata=doc('history', ge=1))
    floor: float = field(default=0.0, metadata=doc('counts', le=0.0))
    fraction: float = field(default=0.5, metadata=doc('share', ge=0, lt=1))
    nice: int = field(default=10, metadata=doc('niceness', ge=0, le=19))
    factor: float = field(default=0.5, metadata=doc('cut', gt=0, lt=1))
    policy: str = field(default='batch', metadata=doc('overload', choices=('batch', 'latest')))
    name: str = field(default='', metadata=doc('free text'))
    plain: int = 3


def test_doc_appends_the_rule_to_the_description():
    assert doc('free text') == {'doc': 'free text'}
    assert doc('per second', gt=0.0) == {'doc': 'per second [> 0.0]', 'gt': 0.0}
    assert doc('history', ge=1)['doc'] == 'history [>= 1]'
    assert doc('counts', le=0.0)['doc'] == 'counts [<= 0.0]'
    assert doc('x', lt=5)['doc'] == 'x [< 5]'
    assert doc('share', ge=0, lt=1)['doc'] == 'share [in [0, 1)]'
    assert doc('niceness', ge=0, le=19)['doc'] == 'niceness [in [0, 19]]'
    assert doc('cut', gt=0, lt=1)['doc'] == 'cut [in (0, 1)]'
    assert doc('cut', gt=0, le=1)['doc'] == 'cut [in (0, 1]]'
    meta = doc('overload', choices=['batch', 'latest'])
    assert meta == {'doc': 'overload [one of batch, latest]', 'choices': ('batch', 'latest')}
    assert rule_text({}) == ''


@pytest.mark.parametrize('kwargs', [{'gt': 0, 'ge': 0}, {'le': 1, 'lt': 1},
                                    {'ge': 0, 'choices': ('a',)}])
def test_doc_refuses_contradictory_rules(kwargs):
    with pytest.raises(TypeError):
        doc('x', **kwargs)


def test_the_defaults_pass():
    check_fields(Example())


@pytest.mark.parametrize('kwargs, message', [
    ({'rate': 0.0}, "parameter 'rate' must be > 0.0, got 0.0"),
    ({'depth': 0}, "parameter 'depth' must be >= 1, got 0"),
    ({'floor': 1.0}, "parameter 'floor' must be <= 0.0, got 1.0"),
    ({'fraction': 1.0}, "parameter 'fraction' must be in [0, 1), got 1.0"),
    ({'fraction': -0.1}, "parameter 'fraction' must be in [0, 1), got -0.1"),
    ({'nice': 20}, "parameter 'nice' must be in [0, 19], got 20"),
    ({'factor': 0}, "parameter 'factor' must be in (0, 1), got 0"),
    ({'policy': 'fifo'}, "parameter 'policy' must be one of batch, latest, got 'fifo'"),
    ({'rate': math.nan}, "parameter 'rate' must be > 0.0, got nan"),
    ({'depth': 'abc'}, "parameter 'depth' must be a number >= 1, got 'abc'"),
])
def test_check_fields_names_the_field_and_its_rule(kwargs, message):
    with pytest.raises(ParameterError) as info:
        check_fields(Example(**kwargs))
    assert str(info.value) == message


def test_check_fields_bounds_are_inclusive_where_asked():
    check_fields(Example(depth=1, floor=0.0, fraction=0.0, nice=19))
    assert field_problem(0, {'ge': 0}) is None and field_problem(0, {'gt': 0}) == '> 0, got 0'


def test_named_formats_the_name_for_yaml_keys():
    with pytest.raises(ParameterError, match=r"^optim\.depth must be >= 1, got 0$"):
        check_fields(Example(depth=0), named='optim.{}')
    with pytest.raises(ParameterError, match="^policy must be one of"):
        check_fields(Example(policy='x'), named='{}')


def test_the_first_bad_field_in_declaration_order_is_named():
    with pytest.raises(ParameterError, match="'rate'"):
        check_fields(Example(rate=-1.0, depth=0))


def test_parameter_error_is_a_config_error_and_a_value_error():
    assert issubclass(ParameterError, ConfigError)
    assert issubclass(ParameterError, ValueError)
    assert issubclass(ParameterError, EdgefbgError)
    with pytest.raises(ValueError):
        check_fields(Example(depth=0))
