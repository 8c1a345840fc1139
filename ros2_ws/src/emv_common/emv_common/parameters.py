"""Node parameters: specs with defaults and allowed ranges, and their checks
(pure Python).  Every node declares its specs; :func:`check_specs` fails with
a message naming the parameter and its allowed range, before anything is
started.
"""

import math
from collections import namedtuple

__all__ = ['ParameterError', 'Spec', 'check_one', 'check_specs', 'finite', 'one_of']

Spec = namedtuple('Spec', 'name default allowed test description')


class ParameterError(ValueError):
    """A parameter value is outside its allowed range."""


def finite(lo=-math.inf, hi=math.inf, lo_open=False):
    """Test for a finite float in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``)."""
    def test(x):
        return (isinstance(x, float) and math.isfinite(x)
                and (x > lo if lo_open else x >= lo) and x <= hi)
    return test


def one_of(*options):
    """Test for membership in ``options`` (bools are not ints here)."""
    return lambda x: any(x == o and type(x) is type(o) for o in options)


def _coerce(spec, x):
    if isinstance(spec.default, float) and isinstance(x, int) and not isinstance(x, bool):
        return float(x)
    return x


def check_specs(specs, values):
    """Validate ``values`` against ``specs``; return all of them, defaults filled.

    Raises :class:`ParameterError` naming the first bad or unknown parameter.
    """
    unknown = set(values) - {s.name for s in specs}
    if unknown:
        raise ParameterError(f'unknown parameter(s): {", ".join(sorted(unknown))}')
    out = {}
    for spec in specs:
        x = _coerce(spec, values.get(spec.name, spec.default))
        if not spec.test(x):
            raise ParameterError(f"parameter '{spec.name}' = {x!r} is invalid; "
                                 f'allowed: {spec.allowed}')
        out[spec.name] = x
    return out


def check_one(specs, name, value):
    """Validate a run-time change of parameter ``name``; return the clean value."""
    spec = next(s for s in specs if s.name == name)
    value = _coerce(spec, value)
    if not spec.test(value):
        raise ParameterError(f"parameter '{name}' = {value!r} is invalid; allowed: {spec.allowed}")
    return value
