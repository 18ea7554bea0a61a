"""Ament index look-ups and the environment that ROS processes need.

Packages are found by ament_index_python (the first prefix of ``AMENT_PREFIX_PATH`` that marks
them); executables are the executable files under ``<prefix>/lib/<package>``, as ros2run
resolves them. The project's venv is one install prefix: ``scripts/bootstrap.sh`` sets
``AMENT_PREFIX_PATH`` to it in every venv Python (as sourcing a ROS workspace would), and
:func:`with_ament_prefix_path` defaults it for children started from anywhere else.
"""
import os
import sys

from ament_index_python.packages import get_package_prefix, PackageNotFoundError

AMENT_PREFIX_PATH = 'AMENT_PREFIX_PATH'

# The ros_wheels_bootstrapper .pth re-execs Python once to set LD_LIBRARY_PATH and marks that
# with this variable; a child must inherit both variables or neither (docs/design.md §5).
_BOOTSTRAP_MARK = '_ROS_WHEELS_BOOTSTRAP_COMPLETE'
_LIBRARY_PATH = 'LD_LIBRARY_PATH'


def package_prefix(package: str) -> str:
    """Return the prefix in which ``package`` is installed (ament_index_python).

    :raises LookupError: with ros2cli's message when no prefix marks the package.
    """
    try:
        return get_package_prefix(package)
    except (PackageNotFoundError, EnvironmentError):
        raise LookupError(f"Package '{package}' not found") from None


def package_share_directory(package: str) -> str:
    """Return ``<prefix>/share/<package>`` (interface files, package.xml) of a package."""
    return os.path.join(package_prefix(package), 'share', package)


def executable_paths(package: str) -> list[str]:
    """Return every executable file under ``<prefix>/lib/<package>`` (ros2pkg's definition)."""
    lib_dir = os.path.join(package_prefix(package), 'lib', package)
    paths = []
    for dirpath, dirnames, filenames in os.walk(lib_dir):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith('.'))
        for filename in sorted(filenames):
            path = os.path.join(dirpath, filename)
            if os.access(path, os.X_OK):
                paths.append(path)
    return paths


def resolve_executable(package: str, executable: str) -> str:
    """Return the path of ``executable`` of ``package``, as ``ros2 run`` finds it.

    :raises LookupError: "Package 'x' not found", "No executable found" or
        "Multiple executables found: ..." (ros2cli's wording).
    """
    matches = [p for p in executable_paths(package) if os.path.basename(p) == executable]
    if not matches:
        raise LookupError('No executable found')
    if len(matches) > 1:
        raise LookupError('Multiple executables found:' + ''.join(f'\n- {p}' for p in matches))
    return matches[0]


def _is_python_script(path: str) -> bool:
    if path.endswith('.py'):
        return True
    try:
        with open(path, 'rb') as script:
            first_line = script.readline(256)
    except OSError:
        return False
    return first_line.startswith(b'#!') and b'python' in first_line


def command_for(path: str) -> list[str]:
    """Return the argv that runs the executable at ``path``.

    Python scripts are run with ``sys.executable``: their ``#!/usr/bin/env python3`` would pick
    whatever python3 is first on PATH, which need not be the venv's interpreter with rclpy.
    """
    return [sys.executable, path] if _is_python_script(path) else [path]


def with_ament_prefix_path(env: dict) -> dict:
    """Return a copy of ``env`` with ``AMENT_PREFIX_PATH`` defaulted to sys.prefix.

    ament_index_python raises when the variable is unset, so every child gets it.
    """
    env = dict(env)
    if not env.get(AMENT_PREFIX_PATH):
        env[AMENT_PREFIX_PATH] = sys.prefix
    return env


#: Fast DDS reads its default XML profile from this file (Fast DDS 2.x, ROS 2 Jazzy).
FASTDDS_PROFILES_FILE = 'FASTRTPS_DEFAULT_PROFILES_FILE'
#: The profile (``share/ros2_lite``) that makes Fast DDS discover localhost only, for up to
#: 120 processes per domain: rmw_fastrtps's LOCALHOST range reaches only 32 (see the file).
LOCALHOST_PROFILE = 'fastdds_localhost.xml'
#: The variables that put a process into the same isolated graph as the children.
DISCOVERY_VARIABLES = ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', FASTDDS_PROFILES_FILE)


def localhost_profile() -> str:
    """Return the path of the installed localhost-discovery profile for Fast DDS.

    :raises LookupError: when it is not installed (``scripts/bootstrap.sh`` installs it).
    """
    path = os.path.join(package_share_directory('ros2_lite'), LOCALHOST_PROFILE)
    if not os.path.isfile(path):
        raise LookupError(f'{path} is missing: run scripts/bootstrap.sh')
    return path


def ros_environment(
    domain_id: int | None = None, localhost_only: bool = True, base: dict | None = None
) -> dict:
    """Return a copy of the environment (or of ``base``) ready for a ROS child process.

    ``AMENT_PREFIX_PATH`` is defaulted, ``ROS_DOMAIN_ID`` set when ``domain_id`` is given, and
    ``PYTHONUNBUFFERED=1`` so that a child's output reaches its log as it is printed (the tests
    and the start script wait for ready lines). ``localhost_only`` keeps discovery on this
    machine, so parallel runs do not talk to the network: with Fast DDS (the only rmw of the
    wheels) through :func:`localhost_profile` and ``ROS_AUTOMATIC_DISCOVERY_RANGE=
    SYSTEM_DEFAULT`` (the rmw then leaves discovery to that profile), because the rmw's own
    ``LOCALHOST`` range finds at most 32 processes of a domain; with any other rmw through
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.
    """
    env = with_ament_prefix_path(os.environ if base is None else base)
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(int(domain_id))
    if localhost_only:
        if env.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') == 'rmw_fastrtps_cpp':
            env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SYSTEM_DEFAULT'
            env[FASTDDS_PROFILES_FILE] = localhost_profile()
        else:
            env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    # Half of the bootstrap pair would make the child skip the re-exec with a wrong library
    # path: drop the mark, and the child's bootstrapper recomputes LD_LIBRARY_PATH itself.
    if (_BOOTSTRAP_MARK in env) != (_LIBRARY_PATH in env):
        env.pop(_BOOTSTRAP_MARK, None)
    return env


def ros_args(parameters: dict) -> list[str]:
    """``--ros-args -p name:=value ...`` for a dict of parameters (booleans as true/false)."""
    out = ['--ros-args']
    for key, value in parameters.items():
        text = str(value).lower() if isinstance(value, bool) else str(value)
        out += ['-p', f'{key}:={text}']
    return out


def join_localhost_graph() -> None:
    """Make this process discover as :func:`ros_environment`'s children do (localhost only).

    Call it before this process creates its first ROS context: Fast DDS reads its default
    profile once, when the first participant is made.
    """
    env = ros_environment()
    for key in ('ROS_AUTOMATIC_DISCOVERY_RANGE', FASTDDS_PROFILES_FILE, AMENT_PREFIX_PATH):
        if key in env:
            os.environ[key] = env[key]
