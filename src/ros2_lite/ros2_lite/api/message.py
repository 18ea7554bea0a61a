"""Fill messages from YAML values, and print messages as YAML or CSV (rosidl_runtime_py's job).

Fields are set from the message class's ``get_fields_and_field_types()`` and ``SLOT_TYPES`` (the
rosidl_parser types behind them), recursively through nested messages and arrays. Values are
checked here rather than left to the generated setters: in Jazzy those check nothing unless
``ROS_PYTHON_CHECK_FIELDS=1``, so a wrong value would otherwise only fail, obscurely, when the
message is serialized, or be silently truncated.
"""
from collections import OrderedDict
import array
import math
import sys
import time

from rosidl_parser import definition
import yaml

from .interfaces import get_message, type_name_of

DEFAULT_TRUNCATE_LENGTH = 128

_INTEGER_RANGES = {
    'int8': (-2**7, 2**7 - 1), 'uint8': (0, 2**8 - 1),
    'int16': (-2**15, 2**15 - 1), 'uint16': (0, 2**16 - 1),
    'int32': (-2**31, 2**31 - 1), 'uint32': (0, 2**32 - 1),
    'int64': (-2**63, 2**63 - 1), 'uint64': (0, 2**64 - 1),
    'char': (0, 2**8 - 1), 'wchar': (0, 2**16 - 1),
    'short': (-2**15, 2**15 - 1), 'unsigned short': (0, 2**16 - 1),
    'long': (-2**31, 2**31 - 1), 'unsigned long': (0, 2**32 - 1),
    'long long': (-2**63, 2**63 - 1), 'unsigned long long': (0, 2**64 - 1),
}
_FLOAT_TYPES = {'float', 'double', 'long double'}


class MessageFieldError(ValueError):
    """A YAML value that does not fit the message (unknown field, wrong type, out of range)."""


def parse_values(text: str) -> dict:
    """Parse the YAML of ``ros2 topic pub`` into a dict (empty text or ``{}``: defaults).

    :raises ValueError: one line saying where the YAML is malformed, or that it is no mapping.
    """
    try:
        values = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ValueError(f'Malformed YAML values {text!r}: {_yaml_error_summary(error)}') from None
    if values is None:
        return {}
    if not isinstance(values, dict):
        raise ValueError('The passed value needs to be a dictionary in YAML format')
    return values


def _yaml_error_summary(error: yaml.YAMLError) -> str:
    problem = getattr(error, 'problem', None)
    mark = getattr(error, 'problem_mark', None)
    if problem and mark is not None:
        return f'{problem} (line {mark.line + 1}, column {mark.column + 1})'
    return ' '.join(str(error).split())


def fields_of(msg_class) -> 'OrderedDict[str, definition.AbstractType]':
    """Return field name -> rosidl type, in the order of the .msg file."""
    return OrderedDict(zip(msg_class.get_fields_and_field_types(), msg_class.SLOT_TYPES))


def _class_of(namespaced: definition.NamespacedType):
    return get_message('/'.join(namespaced.namespaces + [namespaced.name]))


def _is_time(namespaced: definition.NamespacedType, name: str) -> bool:
    return namespaced.namespaces == ['builtin_interfaces', 'msg'] and namespaced.name == name


def set_message_fields(msg, values: dict, *, now_ns=None, _path: str = ''):
    """Set the fields of ``msg`` from ``values`` (a dict from YAML), recursively; return ``msg``.

    Extras in the spirit of ``ros2 topic pub``: a ``builtin_interfaces/Time`` may be ``now``
    or a number of seconds, a ``builtin_interfaces/Duration`` a number of seconds, and a
    ``std_msgs/Header`` ``auto`` (stamp now). ``now_ns`` gives "now" (default: wall clock).

    :raises MessageFieldError: naming the field path and what is wrong with the value.
    """
    if not isinstance(values, dict):
        raise MessageFieldError(
            f"{_path or type_name_of(msg)}: expected a mapping of field names to values, "
            f'got {values!r}')
    fields = fields_of(type(msg))
    for name, value in values.items():
        path = f'{_path}.{name}' if _path else str(name)
        if name not in fields:
            raise MessageFieldError(
                f"'{type_name_of(msg)}' has no field '{path}' "
                f"(fields: {', '.join(fields) or 'none'})")
        setattr(msg, name, _convert(fields[name], value, path, now_ns))
    return msg


def _convert(slot_type, value, path, now_ns):
    if isinstance(slot_type, definition.NamespacedType):
        return _convert_message(slot_type, value, path, now_ns)
    if isinstance(slot_type, definition.AbstractNestedType):
        return _convert_sequence(slot_type, value, path, now_ns)
    if isinstance(slot_type, (definition.AbstractString, definition.AbstractWString)):
        return _convert_string(slot_type, value, path)
    return _convert_basic(slot_type.typename, value, path)


def _convert_message(slot_type, value, path, now_ns):
    cls = _class_of(slot_type)
    if isinstance(value, cls):
        return value
    msg = cls()
    stamp_now = value == 'now' and _is_time(slot_type, 'Time')
    if stamp_now or (value == 'auto' and slot_type.namespaces == ['std_msgs', 'msg']
                     and slot_type.name == 'Header'):
        nanoseconds = time.time_ns() if now_ns is None else now_ns
        stamp = msg if stamp_now else msg.stamp
        stamp.sec, stamp.nanosec = divmod(nanoseconds, 10**9)
        return msg
    if (_is_time(slot_type, 'Time') or _is_time(slot_type, 'Duration')) and _is_number(value):
        if not math.isfinite(value):
            raise MessageFieldError(f"field '{path}': {value!r} is not a finite number of seconds")
        sec = math.floor(value)
        msg.sec, msg.nanosec = int(sec), min(int(round((value - sec) * 1e9)), 10**9 - 1)
        return msg
    return set_message_fields(msg, value, now_ns=now_ns, _path=path)


def _convert_sequence(slot_type, value, path, now_ns):
    if not isinstance(value, (list, tuple)):
        raise MessageFieldError(f"field '{path}': expected a list, got {value!r}")
    if isinstance(slot_type, definition.Array) and len(value) != slot_type.size:
        raise MessageFieldError(
            f"field '{path}': expected exactly {slot_type.size} elements, got {len(value)}")
    if isinstance(slot_type, definition.BoundedSequence) and len(value) > slot_type.maximum_size:
        raise MessageFieldError(
            f"field '{path}': expected at most {slot_type.maximum_size} elements, "
            f'got {len(value)}')
    return [_convert(slot_type.value_type, item, f'{path}[{index}]', now_ns)
            for index, item in enumerate(value)]


def _convert_string(slot_type, value, path):
    if value is None or isinstance(value, (dict, list)):
        raise MessageFieldError(f"field '{path}': expected a string, got {value!r}")
    # YAML reads `data: 1.5` as a number; ros2cli turns scalars into strings as well.
    text = value if isinstance(value, str) else str(value)
    maximum = getattr(slot_type, 'maximum_size', None)
    if maximum is not None and len(text) > maximum:
        raise MessageFieldError(
            f"field '{path}': string longer than its bound of {maximum} characters")
    return text


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _convert_basic(typename, value, path):
    if typename == 'boolean':
        if not isinstance(value, bool):
            raise MessageFieldError(f"field '{path}': expected true or false, got {value!r}")
        return value
    if typename in _FLOAT_TYPES:
        if not _is_number(value):
            raise MessageFieldError(f"field '{path}': expected a number, got {value!r}")
        return float(value)
    if typename == 'octet':
        return _convert_octet(value, path)
    low, high = _INTEGER_RANGES[typename]
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if not _is_number(value) or isinstance(value, float):
        raise MessageFieldError(f"field '{path}': expected an integer, got {value!r}")
    if not low <= value <= high:
        raise MessageFieldError(f"field '{path}': {value} is out of range for {typename} "
                                f'[{low}, {high}]')
    return value


def _convert_octet(value, path):
    if isinstance(value, (bytes, str)) and len(value) == 1:
        return value.encode('latin-1') if isinstance(value, str) else value
    if _is_number(value) and not isinstance(value, float) and 0 <= value <= 255:
        return bytes([value])
    raise MessageFieldError(
        f"field '{path}': expected a byte (0..255 or one character), got {value!r}")


def _plain(value, truncate_length):
    """Convert a field value to plain Python data for YAML/CSV, as ros2cli prints it."""
    if hasattr(value, 'get_fields_and_field_types'):
        return message_to_ordereddict(value, truncate_length)
    if isinstance(value, bytes):
        value = ''.join(chr(c) for c in value)
    if isinstance(value, str):
        if truncate_length is not None and len(value) > truncate_length:
            return value[:truncate_length] + '...'
        return value
    if isinstance(value, array.array) or hasattr(value, 'tolist'):
        value = value.tolist()  # array.array, numpy arrays and numpy scalars
    if isinstance(value, (list, tuple)):
        truncated = truncate_length is not None and len(value) > truncate_length
        kept = value[:truncate_length] if truncated else value
        items = [_plain(v, truncate_length) for v in kept]
        return items + ['...'] if truncated else items
    return value


def message_to_ordereddict(msg, truncate_length=None) -> OrderedDict:
    """Return the fields of ``msg`` as an OrderedDict of plain values, in .msg order."""
    return OrderedDict(
        (name, _plain(getattr(msg, name), truncate_length))
        for name in msg.get_fields_and_field_types())


class _OrderedDumper(yaml.SafeDumper):
    """A dumper that keeps field order: registered here, not globally on yaml."""


_OrderedDumper.add_representer(
    OrderedDict, lambda dumper, data: dumper.represent_dict(data.items()))


def message_to_yaml(msg, truncate_length=None, flow_style=False) -> str:
    """Return ``msg`` as block YAML, the way ``ros2 topic echo`` prints it."""
    return yaml.dump(
        message_to_ordereddict(msg, truncate_length), Dumper=_OrderedDumper,
        allow_unicode=True, width=sys.maxsize, default_flow_style=flow_style)


def message_to_csv(msg, truncate_length=None) -> str:
    """Return every leaf value of ``msg`` separated by commas (``ros2 topic echo --csv``)."""
    def leaves(value):
        if isinstance(value, dict):
            for item in value.values():
                yield from leaves(item)
        elif isinstance(value, list):
            for item in value:
                yield from leaves(item)
        else:
            yield str(value)
    return ','.join(leaves(message_to_ordereddict(msg, truncate_length)))
