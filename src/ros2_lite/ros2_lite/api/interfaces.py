"""Message types by name, and their definitions as rosbag2 stores them.

Any installed interface package works: the Python class comes from ``importlib`` (as in
rosidl_runtime_py), the definition text and type hash from the files rosidl installs in
``<prefix>/share/<package>/msg/`` (``Name.msg``, ``Name.idl`` and ``Name.json``, the last holding
the type description with its RIHS01 hash and all the types it references).
"""
import importlib
import json
import os

from . import ament

# rosbag2's separator between the definitions of a type and of the types it references.
_DEFINITION_SEPARATOR = '=' * 80 + '\n'


def split_type_name(type_name: str) -> tuple[str, str]:
    """Split ``pkg/msg/Name`` or ``pkg/Name`` into ``(pkg, Name)``.

    :raises ValueError: for any other shape, or a service/action name.
    """
    parts = type_name.split('/')
    if len(parts) == 2:
        parts.insert(1, 'msg')
    if len(parts) != 3 or not all(parts) or parts[1] != 'msg':
        raise ValueError(
            f"The passed message type '{type_name}' is invalid: "
            "expected 'package/msg/Message' or 'package/Message'")
    return parts[0], parts[2]


def full_type_name(type_name: str) -> str:
    """Return the canonical ``pkg/msg/Name`` form of a message type name."""
    package, name = split_type_name(type_name)
    return f'{package}/msg/{name}'


def get_message(type_name: str):
    """Return the Python class of message ``pkg/msg/Name`` (or ``pkg/Name``).

    :raises LookupError: with a one-line reason when the type is not installed.
    """
    package, name = split_type_name(type_name)
    try:
        module = importlib.import_module(f'{package}.msg')
    except ImportError:
        raise LookupError(
            f"The passed message type '{type_name}' is invalid: "
            f"package '{package}' has no messages installed") from None
    cls = getattr(module, name, None)
    if not (isinstance(cls, type) and hasattr(cls, 'get_fields_and_field_types')):
        raise LookupError(
            f"The passed message type '{type_name}' is invalid: "
            f"package '{package}' has no message '{name}'")
    return cls


def type_name_of(msg_or_class) -> str:
    """Return ``pkg/msg/Name`` for a message instance or class (module ``pkg.msg._name``)."""
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    return f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"


def _interface_file(type_name: str, extension: str) -> str:
    package, name = split_type_name(type_name)
    return os.path.join(ament.package_share_directory(package), 'msg', name + extension)


def _read(path: str) -> str | None:
    try:
        with open(path, encoding='utf-8') as interface_file:
            return interface_file.read()
    except OSError:
        return None


def type_description(type_name: str) -> dict | None:
    """Return the installed ``Name.json`` type description (None when not installed)."""
    try:
        text = _read(_interface_file(type_name, '.json'))
    except LookupError:
        return None
    return None if text is None else json.loads(text)


def type_hash(type_name: str) -> str | None:
    """Return the ``RIHS01_...`` hash rosidl computed for the type (None when unknown)."""
    description = type_description(type_name)
    wanted = full_type_name(type_name)
    for entry in (description or {}).get('type_hashes', []):
        if entry.get('type_name') == wanted:
            return entry.get('hash_string')
    return None


def referenced_types(type_name: str) -> list[str]:
    """Return every type the message refers to, directly or not (``pkg/msg/Name``), sorted."""
    description = type_description(type_name)
    if description is None:
        return []
    referenced = description['type_description_msg']['referenced_type_descriptions']
    return sorted({entry['type_name'] for entry in referenced})


def message_definition(type_name: str) -> tuple[str, str]:
    """Return ``(encoding, text)`` of the full definition, as rosbag2 writes it into a bag.

    The text is the type's ``.msg`` followed by one ``MSG: pkg/Name`` section per referenced type
    (encoding ``ros2msg``); if some ``.msg`` file is missing, the ``.idl`` files are used, each
    in an ``IDL: pkg/msg/Name`` section (encoding ``ros2idl``).

    :raises LookupError: when neither form is installed.
    """
    wanted = full_type_name(type_name)
    dependencies = [t for t in referenced_types(wanted) if t != wanted]
    msg_texts = [_read(_interface_file(t, '.msg')) for t in [wanted] + dependencies]
    if all(text is not None for text in msg_texts):
        sections = [msg_texts[0]]
        for dependency, text in zip(dependencies, msg_texts[1:]):
            package, name = split_type_name(dependency)
            sections.append(f'{_DEFINITION_SEPARATOR}MSG: {package}/{name}\n{text}')
        return 'ros2msg', ''.join(_with_newline(s) for s in sections)
    idl_texts = [_read(_interface_file(t, '.idl')) for t in [wanted] + dependencies]
    if all(text is not None for text in idl_texts):
        return 'ros2idl', ''.join(
            f'{_DEFINITION_SEPARATOR}IDL: {t}\n{_with_newline(text)}'
            for t, text in zip([wanted] + dependencies, idl_texts))
    raise LookupError(f"No message definition installed for '{wanted}'")


def _with_newline(text: str) -> str:
    return text if text.endswith('\n') else text + '\n'


def interface_lines(type_name: str, comments: bool = True, nested_comments: bool = False,
                    _indent: int = 0) -> list[str]:
    """The lines ``ros2 interface show`` prints for message ``pkg/msg/Name``.

    The installed ``.msg`` text, line by line; after each field of a message type, that
    type's lines indented by one tab more. ``comments`` keeps comment lines, blank lines and
    trailing comments of this type (ros2cli: not ``--no-comments``), ``nested_comments`` those
    of the nested types (``--all-comments``). Lines are parsed with rosidl_adapter, as rosidl
    reads them, so a '#' inside a string constant is not taken for a comment.

    :raises LookupError: when the type has no installed ``.msg``.
    """
    from rosidl_adapter.parser import parse_message_string
    package, name = split_type_name(type_name)
    text = None
    try:
        text = _read(_interface_file(type_name, '.msg'))
    except LookupError:
        pass
    if text is None:
        raise LookupError(f"Unknown interface '{full_type_name(type_name)}'")
    lines = []
    for raw in text.splitlines():
        line = raw.rstrip()
        spec = parse_message_string(package, name, line)
        member = (spec.fields or spec.constants or [None])[0]
        if not comments:
            if not line or (member is None and spec.annotations.get('comment')):
                continue
            trailing = member.annotations.get('comment') if member is not None else None
            if trailing:
                line = line[:line.find(trailing[0]) - 1].strip().rstrip('#').rstrip()
        lines.append('\t' * _indent + line if line else '')
        if spec.fields and '/' in str(spec.fields[0].type):
            nested = str(spec.fields[0].type).split('[')[0]
            nested_package, nested_name = nested.split('/')
            lines.extend(interface_lines(f'{nested_package}/msg/{nested_name}', nested_comments,
                                         nested_comments, _indent + 1))
    return lines
