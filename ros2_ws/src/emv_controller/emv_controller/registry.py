"""Controller cores by the name the ``controller`` parameter uses: the entry
points of :data:`emv_controller.interface.GROUP` (the built-ins' included),
or ``package.module:Class`` for a class that is not installed."""

import importlib
from functools import lru_cache
from importlib.metadata import entry_points

from emv_controller.interface import GROUP, check_core

__all__ = ['AUTO', 'BUILTIN', 'OWN_OBSERVER', 'available', 'builtins', 'find_core',
           'make_controller']

#: the value of a controller's ``estimator`` option that keeps its paper's observer
OWN_OBSERVER = 'luenberger'
#: the ``estimator`` option that picks ``ekf`` where a controller takes one, its
#: own observer elsewhere
AUTO = 'auto'
#: the package of the built-in cores
BUILTIN = 'emv_controller'


@lru_cache(maxsize=1)
def available():
    """``{name: 'module:Class'}`` of every registered core, built-ins included."""
    return {ep.name: ep.value for ep in entry_points(group=GROUP)}


def builtins():
    """Names of the built-in cores, sorted."""
    return sorted(n for n, v in available().items() if v.startswith(BUILTIN + '.'))


def _unknown(name):
    return ValueError(f"unknown controller '{name}'; available: {', '.join(sorted(available()))} "
                      f"(or package.module:Class)")


@lru_cache(maxsize=None)
def find_core(name):
    """The core class registered as ``name``, or named by ``name`` =
    ``package.module:Class``; ``ValueError`` naming it when it cannot be
    found, loaded, or lacks the interface."""
    target = name if ':' in name else available().get(name)
    if target is None:
        raise _unknown(name)
    module, _, attr = target.partition(':')
    origin = f"'{name}'" if target == name else f"'{name}' ({target})"
    try:
        cls = getattr(importlib.import_module(module), attr)
    except Exception as err:   # a plug-in's import may raise anything: name it
        raise ValueError(f'controller {origin} cannot be loaded: '
                         f'{type(err).__name__}: {err}') from err
    return check_core(cls, origin)


def make_controller(name, model, sample_time, supply_voltage, estimator=OWN_OBSERVER,
                    **options):
    """Design the controller ``name`` for ``model`` at start-up, with its own
    observer or the ``estimator`` named (cores with ``takes_estimator``;
    :data:`AUTO` picks ``ekf`` there).  A plug-in's design error is a
    ``ValueError`` naming it."""
    cls = find_core(name)
    takes = getattr(cls, 'takes_estimator', False)
    if estimator == AUTO:
        estimator = 'ekf' if takes else OWN_OBSERVER
    if estimator != OWN_OBSERVER:
        if not takes:
            raise ValueError(f"controller '{name}' runs its own observer only; "
                             f"estimator:={estimator} needs one that takes an estimator")
        options['estimator'] = estimator
    try:
        return cls(model, sample_time, supply_voltage, **options)
    except Exception as err:   # a plug-in's design may raise anything: name it
        if isinstance(err, ValueError) and cls.__module__.split('.')[0] == BUILTIN:
            raise   # the built-ins' own messages name them
        raise ValueError(f"controller '{name}' failed in its design: "
                         f'{type(err).__name__}: {err}') from err
