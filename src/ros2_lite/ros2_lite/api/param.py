"""Parameters of running nodes over their parameter services (ros2param's api).

The calls go through ``rclpy.parameter_client.AsyncParameterClient``; the texts are
ros2cli's (``ros2param/verb/*.py``, Jazzy): the labels of ``get``, the type names of
``list --param-type`` and ``describe``, the descriptor block of ``describe``, the YAML of
``dump`` and the result lines of ``set`` and ``load``.
"""
import rclpy
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
import yaml

#: How long a call waits for the node's parameter services and for the answer.
SERVICE_TIMEOUT_S = 5.0

TYPE_NAMES = {
    ParameterType.PARAMETER_BOOL: 'boolean',
    ParameterType.PARAMETER_INTEGER: 'integer',
    ParameterType.PARAMETER_DOUBLE: 'double',
    ParameterType.PARAMETER_STRING: 'string',
    ParameterType.PARAMETER_BYTE_ARRAY: 'byte array',
    ParameterType.PARAMETER_BOOL_ARRAY: 'boolean array',
    ParameterType.PARAMETER_INTEGER_ARRAY: 'integer array',
    ParameterType.PARAMETER_DOUBLE_ARRAY: 'double array',
    ParameterType.PARAMETER_STRING_ARRAY: 'string array',
    ParameterType.PARAMETER_NOT_SET: 'not set',
}

# ros2param get: the label printed before each type's value.
_GET_LABELS = {
    ParameterType.PARAMETER_BOOL: 'Boolean value is:',
    ParameterType.PARAMETER_INTEGER: 'Integer value is:',
    ParameterType.PARAMETER_DOUBLE: 'Double value is:',
    ParameterType.PARAMETER_STRING: 'String value is:',
    ParameterType.PARAMETER_BYTE_ARRAY: 'Byte values are:',
    ParameterType.PARAMETER_BOOL_ARRAY: 'Boolean values are:',
    ParameterType.PARAMETER_INTEGER_ARRAY: 'Integer values are:',
    ParameterType.PARAMETER_DOUBLE_ARRAY: 'Double values are:',
    ParameterType.PARAMETER_STRING_ARRAY: 'String values are:',
}


def absolute_node_name(name: str) -> str:
    """``name`` with a leading '/' (ros2node's get_absolute_node_name)."""
    return name if name.startswith('/') else '/' + name


def python_value(parameter_value):
    """The Python value of an ``rcl_interfaces/ParameterValue`` (lists for arrays)."""
    value = parameter_value_to_python(parameter_value)
    return value.tolist() if hasattr(value, 'tolist') else \
        list(value) if isinstance(value, (list, tuple)) else value


def format_get(parameter_value, hide_type: bool = False) -> str:
    """The line ``ros2 param get`` prints for a value (e.g. 'Double value is: 3.0')."""
    if parameter_value.type == ParameterType.PARAMETER_NOT_SET:
        return 'None' if hide_type else 'Parameter not set.'
    label = _GET_LABELS.get(parameter_value.type)
    if label is None:
        raise ValueError(f"Unknown parameter type '{parameter_value.type}'")
    value = python_value(parameter_value)
    return str(value) if hide_type else f'{label} {value}'


def format_descriptor(descriptor) -> str:
    """The block ``ros2 param describe`` prints for one descriptor."""
    lines = [f'Parameter name: {descriptor.name}',
             f'  Type: {TYPE_NAMES[descriptor.type]}']
    if descriptor.description:
        lines.append(f'  Description: {descriptor.description}')
    lines.append('  Constraints:')
    if descriptor.read_only:
        lines.append('    Read only: true')
    ranges = list(descriptor.floating_point_range) + list(descriptor.integer_range)
    if ranges:
        lines.append(f'    Min value: {ranges[0].from_value}')
        lines.append(f'    Max value: {ranges[0].to_value}')
        if ranges[0].step:
            lines.append(f'    Step: {ranges[0].step}')
    if descriptor.additional_constraints:
        lines.append(f'    Additional constraints: {descriptor.additional_constraints}')
    return '\n'.join(lines)


def dump_yaml(node_name: str, names, values) -> str:
    """The YAML of ``ros2 param dump``: ``{node: {ros__parameters: {...}}}``, nested by '.'.

    A parameter without a value (None) is left out, so the dump is a parameter file that
    starts a node with the same values.
    """
    parameters = {}
    for name, value in zip(names, values):
        if value is None:
            continue
        *prefixes, last = name.split('.')
        level = parameters
        for prefix in prefixes:
            level = level.setdefault(prefix, {})
        level[last] = value
    return yaml.dump({absolute_node_name(node_name): {'ros__parameters': parameters}},
                     default_flow_style=False)


def result_line(result, name: str = '') -> str:
    """ros2cli's line for a SetParametersResult ('Set parameter successful', ...)."""
    if name:
        text = f'Set parameter {name} successful' if result.successful else \
            f'Set parameter {name} failed'
    else:
        text = 'Set parameter successful' if result.successful else 'Setting parameter failed'
    return text + (f': {result.reason}' if result.reason else '')


class ParameterCalls:
    """Blocking calls to one node's parameter services from a CLI node (spun here)."""

    def __init__(self, node, node_name: str, timeout_s: float = SERVICE_TIMEOUT_S):
        self.node = node
        self.node_name = absolute_node_name(node_name)
        self.timeout_s = timeout_s
        self.client = AsyncParameterClient(node, self.node_name)
        if not self.client.wait_for_services(timeout_sec=timeout_s):
            raise RuntimeError('Wait for service timed out waiting for parameter services for '
                               f'node {self.node_name}')

    def _wait(self, future, what: str):
        rclpy.spin_until_future_complete(self.node, future, timeout_sec=self.timeout_s)
        if not future.done():
            raise RuntimeError(f'Timed out calling {what} of node {self.node_name}')
        if future.exception() is not None or future.result() is None:
            raise RuntimeError(f'Exception while calling service of node {self.node_name}: '
                               f'{future.exception()}')
        return future.result()

    def list(self, prefixes=()) -> list[str]:
        return sorted(self._wait(self.client.list_parameters(list(prefixes)),
                                 'list_parameters').result.names)

    def get(self, names):
        """The values of ``names``, NOT_SET for a parameter without a value.

        rclpy's service answers nothing at all when one of the names has no value (an array
        declared by type only), so then each name is asked for on its own.
        """
        from rcl_interfaces.msg import ParameterValue
        names = list(names)
        values = list(self._wait(self.client.get_parameters(names), 'get_parameters').values)
        if len(values) == len(names) or len(names) == 1:
            return values
        return [(self.get([name]) or [ParameterValue()])[0] for name in names]

    def describe(self, names):
        return list(self._wait(self.client.describe_parameters(list(names)),
                               'describe_parameters').descriptors)

    def set(self, parameters):
        """Set ``rcl_interfaces/Parameter`` messages one by one; return their results."""
        return list(self._wait(self.client.set_parameters(list(parameters)),
                               'set_parameters').results)
