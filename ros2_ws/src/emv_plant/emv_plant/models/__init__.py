"""Actuator models of the four seed papers, selected by name."""

from emv_plant.models.base import ActuatorModel, ModelParameterError
from emv_plant.models.chung2007 import Chung2007
from emv_plant.models.hoffmann2003 import Hoffmann2003, Hoffmann2003Printed
from emv_plant.models.peterson2006 import Peterson2006

__all__ = ['ActuatorModel', 'ModelParameterError', 'MODELS', 'make_model']

#: model name (the plant node's ``model`` parameter) -> class
MODELS = {cls.name: cls for cls in (Hoffmann2003, Hoffmann2003Printed, Peterson2006, Chung2007)}


def make_model(name, **options):
    """Instantiate the model called ``name`` with its options (e.g. ``eddy_currents``)."""
    try:
        cls = MODELS[name]
    except KeyError:
        raise ModelParameterError(
            f"unknown model '{name}'; allowed: {', '.join(sorted(MODELS))}") from None
    return cls(**options)
