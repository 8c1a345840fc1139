"""Controller cores by the name the controller node's ``controller`` parameter uses."""

from emv_controller.clf import SontagController
from emv_controller.flatness import FlatnessController
from emv_controller.lqr_observer import LQRObserverController
from emv_controller.pi_current import PICurrentController
from emv_controller.posflux import PositionFluxController

__all__ = ['AUTO', 'COMPILED', 'CONTROLLERS', 'ESTIMATING', 'OWN_OBSERVER', 'make_controller']

#: name -> EventController subclass
CONTROLLERS = {cls.name: cls for cls in (LQRObserverController, PositionFluxController,
                                          SontagController, FlatnessController,
                                          PICurrentController)}


#: controllers that take an ``estimator`` (one of emv_controller.estimators)
#: instead of their paper's own observer
ESTIMATING = ('lqr',)
#: the value of a controller's ``estimator`` option that keeps its paper's observer
OWN_OBSERVER = 'luenberger'
#: the ``estimator`` option that picks ``ekf`` where a controller takes one, its
#: own observer elsewhere
AUTO = 'auto'


#: controllers with compiled kernels (``compiled=True``: emv_controller.kernels)
COMPILED = ('lqr', 'posflux')


def make_controller(name, model, sample_time, supply_voltage, estimator=OWN_OBSERVER,
                    **options):
    """Design the controller ``name`` for ``model`` at start-up, with its own
    observer or the ``estimator`` named (see :data:`ESTIMATING`, :data:`AUTO`)."""
    try:
        cls = CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"unknown controller '{name}'; allowed: "
                         f"{', '.join(sorted(CONTROLLERS))}") from None
    if estimator == AUTO:
        estimator = 'ekf' if name in ESTIMATING else OWN_OBSERVER
    if estimator != OWN_OBSERVER:
        if name not in ESTIMATING:
            raise ValueError(f"controller '{name}' runs its paper's own observer only; "
                             f"estimator:={estimator} needs one of {', '.join(ESTIMATING)}")
        options['estimator'] = estimator
    return cls(model, sample_time, supply_voltage, **options)
