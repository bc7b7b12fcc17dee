"""Message <-> dict / YAML / CSV conversion, with the semantics of rosidl_runtime_py.

message_to_yaml gives what `ros2 topic echo` prints: block-style YAML in field order, strings,
bytes and sequences truncated after `truncate_length` items with '...', numpy arrays and
array.array as lists, numpy scalars as Python numbers. set_message_fields fills a message from
a dict (the parsed YAML of `ros2 topic pub`), with the Jazzy keywords 'auto' (std_msgs/Header)
and 'now' (builtin_interfaces/Time).
"""

from __future__ import annotations

import array
import copy
import sys
from collections import OrderedDict
from functools import partial
from typing import Any, Callable, Dict, List, Optional

import numpy
import yaml

from .interfaces import import_namespaced_type


def _type_name(value_type) -> str:
    from rosidl_parser import definition as d
    if isinstance(value_type, d.BasicType):
        return value_type.typename
    if isinstance(value_type, d.AbstractString):
        return 'string'
    if isinstance(value_type, d.AbstractWString):
        return 'wstring'
    if isinstance(value_type, d.NamedType):
        return value_type.name
    if isinstance(value_type, d.NamespacedType):
        return '/'.join(value_type.namespaced_name())
    return 'unknown'


def _abbreviate_array(value, field_type) -> str:
    from rosidl_parser import definition as d
    name = _type_name(field_type.value_type)
    if isinstance(field_type, d.Array):
        return f'<array type: {name}[{field_type.size}]>'
    if isinstance(field_type, d.BoundedSequence):
        return f'<sequence type: {name}[{field_type.maximum_size}], length: {len(value)}>'
    if isinstance(field_type, d.UnboundedSequence):
        return f'<sequence type: {name}, length: {len(value)}>'
    return 'unknown'


def _is_sequence(value) -> bool:
    return isinstance(value, (list, tuple, array.array, numpy.ndarray))


def _convert_value(value, *, field_type=None, truncate_length=None, no_arr=False, no_str=False):
    kw = dict(truncate_length=truncate_length, no_arr=no_arr, no_str=no_str)
    if isinstance(value, bytes):
        if truncate_length is not None and len(value) > truncate_length:
            return ''.join(chr(c) for c in value[:truncate_length]) + '...'
        return ''.join(chr(c) for c in value)
    if isinstance(value, str):
        if no_str:
            return f'<string length: <{len(value)}>>'
        if truncate_length is not None and len(value) > truncate_length:
            return value[:truncate_length] + '...'
        return value
    if _is_sequence(value):
        container = tuple if isinstance(value, tuple) else list
        if no_arr and field_type is not None:
            return _abbreviate_array(value, field_type)
        if truncate_length is not None and len(value) > truncate_length:
            items = [_convert_value(v, **kw) for v in value[:truncate_length]] + ['...']
        else:
            items = [_convert_value(v, **kw) for v in value]
        return container(items)
    if isinstance(value, dict):
        new_value = OrderedDict() if isinstance(value, OrderedDict) else {}
        for k, v in value.items():
            new_value[_convert_value(k)] = _convert_value(v, **kw)
        return new_value
    if isinstance(value, numpy.number):
        return value.item()
    if isinstance(value, numpy.bool_):
        return bool(value)
    if isinstance(value, (bool, float, int)) or value is None:
        return value
    # anything else is taken to be a message
    return message_to_ordereddict(value, **kw)


def message_to_ordereddict(msg: Any, *, truncate_length: Optional[int] = None,
                           no_arr: bool = False, no_str: bool = False) -> OrderedDict:
    """The fields of a message, in definition order, converted to plain Python values."""
    d = OrderedDict()
    for field_name, field_type in zip(msg.get_fields_and_field_types().keys(), msg.SLOT_TYPES):
        d[field_name] = _convert_value(
            getattr(msg, field_name, None), field_type=field_type,
            truncate_length=truncate_length, no_arr=no_arr, no_str=no_str)
    return d


class _MessageDumper(yaml.Dumper):
    """yaml.Dumper that writes OrderedDicts as plain mappings, keeping their order."""


def _represent_ordereddict(dumper, data):
    items = [(dumper.represent_data(k), dumper.represent_data(v)) for k, v in data.items()]
    return yaml.nodes.MappingNode('tag:yaml.org,2002:map', items)


_MessageDumper.add_representer(OrderedDict, _represent_ordereddict)


def message_to_yaml(msg: Any, *, truncate_length: Optional[int] = None, no_arr: bool = False,
                    no_str: bool = False, flow_style: bool = False) -> str:
    return yaml.dump(
        message_to_ordereddict(msg, truncate_length=truncate_length, no_arr=no_arr,
                               no_str=no_str),
        Dumper=_MessageDumper, allow_unicode=True, width=sys.maxsize,
        default_flow_style=flow_style)


def message_to_csv(msg: Any, *, truncate_length: Optional[int] = None, no_arr: bool = False,
                   no_str: bool = False) -> str:
    def to_string(val, field_type=None) -> str:
        if _is_sequence(val):
            if no_arr and field_type is not None:
                return _abbreviate_array(val, field_type)
            out = []
            for i, v in enumerate(val):
                if truncate_length is not None and i >= truncate_length:
                    out.append('...')
                    break
                out.append(to_string(v))
            return ','.join(out)
        if isinstance(val, (bool, bytes, float, int, str, numpy.number, numpy.bool_)):
            if no_str and isinstance(val, str):
                val = f'<string length: <{len(val)}>>'
            elif isinstance(val, (bytes, str)):
                if truncate_length is not None and len(val) > truncate_length:
                    val = val[:truncate_length] + (b'...' if isinstance(val, bytes) else '...')
            return str(val)
        return message_to_csv(val, truncate_length=truncate_length, no_arr=no_arr,
                              no_str=no_str)

    return ','.join(to_string(getattr(msg, name), field_type)
                    for name, field_type in zip(msg.get_fields_and_field_types().keys(),
                                                msg.SLOT_TYPES))


def _slot_types(msg) -> Dict[str, Any]:
    return dict(zip(msg.get_fields_and_field_types().keys(), msg.SLOT_TYPES))


def _qualified_name(cls) -> str:
    return f'{cls.__module__}.{cls.__name__}'


def set_message_fields(msg: Any, values: Dict[str, Any], expand_header_auto: bool = False,
                       expand_time_now: bool = False) -> List[Callable[[Any], None]]:
    """Fill `msg` from a dict; returns setters for the 'auto'/'now' stamps (call with a Time).

    Raises AttributeError for an unknown field and TypeError/ValueError for a wrong value.
    """
    from rosidl_parser.definition import AbstractNestedType, NamespacedType

    stamp_setters: List[Callable[[Any], None]] = []

    def fill(msg, values):
        values = copy.deepcopy(values)
        try:
            items = values.items()
        except AttributeError:
            raise TypeError(f"Value '{values}' is expected to be a dictionary but is a "
                            f'{type(values).__name__}') from None
        for field_name, field_value in items:
            field = getattr(msg, field_name)
            field_type = type(field)
            qualified = _qualified_name(field_type)
            if field_type is array.array:
                value = field_type(field.typecode, field_value)
            elif field_type is numpy.ndarray:
                value = numpy.array(field_value, dtype=field.dtype)
            elif type(field_value) is field_type:
                value = field_value
            elif (expand_header_auto and field_value == 'auto'
                  and qualified == 'std_msgs.msg._header.Header'):
                stamp_setters.append(partial(setattr, field, 'stamp'))
                continue
            elif (expand_time_now and field_value == 'now'
                  and qualified == 'builtin_interfaces.msg._time.Time'):
                stamp_setters.append(partial(setattr, msg, field_name))
                continue
            else:
                try:
                    value = field_type(field_value)
                except TypeError:
                    value = field_type()
                    fill(value, field_value)
            rosidl_type = _slot_types(msg)[field_name]
            if (isinstance(rosidl_type, AbstractNestedType)
                    and isinstance(rosidl_type.value_type, NamespacedType)):
                elem_type = import_namespaced_type(rosidl_type.value_type)
                for i in range(len(value)):
                    sub = elem_type()
                    fill(sub, value[i])
                    value[i] = sub
            setattr(msg, field_name, value)

    fill(msg, values)
    return stamp_setters
