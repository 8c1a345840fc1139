"""Controller cores by the name the controller node's ``controller`` parameter uses."""

from emv_controller.clf import SontagController
from emv_controller.flatness import FlatnessController
from emv_controller.lqr_observer import LQRObserverController
from emv_controller.pi_current import PICurrentController
from emv_controller.posflux import PositionFluxController

__all__ = ['CONTROLLERS', 'make_controller']

#: name -> EventController subclass
CONTROLLERS = {cls.name: cls for cls in (LQRObserverController, PositionFluxController,
                                          SontagController, FlatnessController,
                                          PICurrentController)}


def make_controller(name, model, sample_time, supply_voltage, **options):
    """Design the controller ``name`` for ``model`` at start-up."""
    try:
        cls = CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"unknown controller '{name}'; allowed: "
                         f"{', '.join(sorted(CONTROLLERS))}") from None
    return cls(model, sample_time, supply_voltage, **options)
