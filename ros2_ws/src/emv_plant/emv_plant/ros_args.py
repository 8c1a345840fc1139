"""The parameter values a ROS 2 command line gives a node, read without rclpy
(the guard must not load ROS): ``--params-file FILE`` and ``-p``/``--param
[node:]name:=value`` of every ``--ros-args`` section, as rcl applies them.
"""

import re

import yaml

from emv_common.parameters import ParameterError

__all__ = ['ros_parameters']

_ONE_ARG = {'-r', '--remap', '-e', '--enclave', '--log-level', '--log-config-file',
            '--log-file-name'}
_EXP_FLOAT = re.compile(r'[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+')


def _matches(key, node):
    """rcl's node-name keys: ``/**`` any namespaces, ``*`` one name."""
    pattern = re.escape('/' + str(key).lstrip('/'))
    pattern = pattern.replace(r'/\*\*', '(/[^/]+)*').replace(r'\*', '[^/]+')
    return re.fullmatch(pattern, '/' + node) is not None


def _number(value):
    # rcl reads 1e-3 as a double, PyYAML (YAML 1.1) as a string
    return float(value) if isinstance(value, str) and _EXP_FLOAT.fullmatch(value) else value


def _flatten(params, prefix=''):
    out = {}
    for name, value in params.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f'{prefix}{name}.'))
        else:
            out[f'{prefix}{name}'] = _number(value)
    return out


def _params_file(path, node):
    try:
        with open(path) as f:
            doc = yaml.safe_load(f) or {}
    except (OSError, yaml.YAMLError) as err:
        raise ParameterError(f'--params-file {path!r}: {err}') from None
    if not isinstance(doc, dict):
        raise ParameterError(f'--params-file {path!r}: not a mapping of node names')
    keys = [k for k in doc if _matches(k, node) and isinstance(doc[k], dict)]
    out = {}
    for key in sorted(keys, key=lambda k: '*' not in str(k)):   # wildcards first
        out.update(_flatten(doc[key].get('ros__parameters') or {}))
    return out


def ros_parameters(argv, node='driver_node'):
    """Parameter values the ROS command line ``argv`` gives node ``node``.

    Reads every ``--ros-args`` section (up to ``--``): ``--params-file FILE``
    and ``-p`` / ``--param [node:]name:=value`` in order, a later value
    winning; values are parsed as YAML, as rcl does.  Raises
    :class:`ParameterError` for a malformed rule or an unreadable file.
    """
    values, inside = {}, False
    args = iter(argv)
    for arg in args:
        if arg == '--ros-args':
            inside = True
        elif not inside:
            continue
        elif arg == '--':
            inside = False
        elif arg in ('-p', '--param'):
            rule = next(args, '')
            target, sep, value = rule.partition(':=')
            if not sep:
                raise ParameterError(f'{arg} {rule!r}: expected [node:]name:=value')
            scope, _, name = target.rpartition(':')
            if not scope or _matches(scope, node):
                values[name] = _number(yaml.safe_load(value))
        elif arg == '--params-file':
            values.update(_params_file(next(args, ''), node))
        elif arg in _ONE_ARG:
            next(args, None)
    return values
