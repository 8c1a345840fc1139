"""State estimators by name, for every controller core that needs states.

* ``kalman``: steady-state Kalman filter of the contact-point linearisation,
  python-control ``dlqe`` with the sensors' covariances
  (:mod:`emv_controller.kalman`).
* ``ekf``: extended Kalman filter on the model's own equations with seat
  contact (:mod:`emv_controller.ekf`).

Both fuse position, both coil currents, the applied voltages and, where a
flux sensor is fitted, both fluxes, and share the interface and state
conventions of :mod:`emv_controller.estimation`.  The paper's position-only
Luenberger observer stays inside ``lqr_observer`` (seed 000 Sec. V).

Per event: ``reset(state)`` at the release with the known seated state, then
per sample ``estimate = correct(sample)`` (or ``correct_state(sample)``, the
state alone as a list, which spares the compiled ``ekf`` building the
estimate) and, once the voltages are applied, ``predict(u_l, u_u)``.
``ekf`` takes ``compiled=True`` (numba kernels, :mod:`emv_controller.kernels`).
"""

from emv_controller.ekf import ExtendedKalman
from emv_controller.estimation import AUGMENTED, DEFAULT_PROCESS, Estimate, ProcessNoise
from emv_controller.kalman import LinearKalman

__all__ = ['AUGMENTED', 'DEFAULT_PROCESS', 'ESTIMATORS', 'Estimate', 'ExtendedKalman',
           'LinearKalman', 'ProcessNoise', 'make_estimator']

#: name (a controller's ``estimator`` parameter) -> estimator class
ESTIMATORS = {cls.name: cls for cls in (LinearKalman, ExtendedKalman)}


def make_estimator(name, model, sample_time, sensors=None, **options):
    """Design the estimator ``name`` for ``model`` (see the classes for ``options``).

    ``sensors`` is the :class:`emv_plant.sensors.Sensors` whose noise the
    filter is designed for (default: the default sensors, with a flux sensor).
    """
    try:
        cls = ESTIMATORS[name]
    except KeyError:
        raise ValueError(f"unknown estimator '{name}'; allowed: "
                         f"{', '.join(sorted(ESTIMATORS))}") from None
    return cls(model, sample_time, sensors, **options)
