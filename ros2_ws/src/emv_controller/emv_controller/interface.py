"""The interface of an inner-loop controller core: the reference for writing
one (pure Python, no ROS).

A core is a class.  The bench designs it once, at start-up, and then runs
it one valve event at a time, always in the *opening* direction: the
armature leaves the upper seat (``+model.y_seat``) and is to be caught by
the lower coil on the lower seat (``-model.y_seat``).  Closing events are
mirrored onto it (:class:`emv_controller.base.Mirrored`: y -> -y, coils
swapped), so a core never knows the direction.  Around the core the bench
holds the seats between events, records every sample, ends an event
(landed, missed, turned back) and catches a missed armature
(:mod:`emv_controller.valve_event`, :mod:`emv_controller.recovery`).

Subclassing :class:`emv_controller.base.EventController` gives the
bookkeeping attributes and helpers (``release_voltage``, ``clip``); any
class with the members of :class:`ControllerCore` will do.

Register a core under a name with an entry point of the group
:data:`GROUP` in the package that holds it (``pyproject.toml``)::

    [project.entry-points."emv_controller.cores"]
    pd = "my_package.core:PDController"

then ``run_testbench.sh --controller pd``; a class that is not installed is
named ``--controller my_package.core:PDController`` (its package importable).
The five built-ins register the same way (emv_controller's ``setup.py``).
"""

from typing import Protocol, runtime_checkable

__all__ = ['ControllerCore', 'GROUP', 'LearnableCore', 'check_core']

#: entry-point group of controller cores: name -> ``module:Class``
GROUP = 'emv_controller.cores'


@runtime_checkable
class ControllerCore(Protocol):
    """What the bench uses of a core.

    Construction, once at start-up::

        core = Core(model, sample_time, supply_voltage, **options)

    ``model`` is the nominal design model (:mod:`emv_plant.models`: its
    parameters, ``derivatives``, ``currents``, ``fluxes``, ``coil_resistance``,
    ``flux_from_current``, ``y_seat``); the plant the core will meet differs
    from it.  ``sample_time`` (s) and ``supply_voltage`` (V, the bound of
    every returned voltage).  ``options`` are passed only to cores that
    declare them: ``estimator=NAME`` when the class sets ``takes_estimator =
    True``, ``compiled=True`` when it sets ``has_kernels = True``.  Design
    errors raise; the controller node then exits naming the core.

    Per event:

    * :meth:`start` at the release (k = 0), with the learner's feedforward
      (:class:`emv_controller.base.Feedforward`, or None for the core's own);
      never called inside an event.
    * :meth:`update` every sample with an :class:`emv_controller.base.Sample`
      ``(k, t, y, i_l, i_u, phi_l, phi_u)``: k samples since the release,
      plant time t (s), position y (m), coil currents (A), fluxes (Wb; NaN
      where the rig has no flux sensor).  It returns ``(u_l, u_u)``: finite
      voltages (V) within plus/minus the supply on the lower (catching) and
      upper (releasing) coil, held for one sample.  A non-finite value or an
      exception ends the core's part of the event: both coils off for that
      sample, the bench's recovery catches the armature, the error is
      logged with the core's name and counted (``controller_error``).

    * ``skip(samples)``, optional: on a real-time loop a missed deadline
      skips slots, so the next sample's ``k`` is ``samples + 1`` past the
      last one; the bench calls it before that :meth:`update`, the last
      voltages having been held meanwhile.  A core whose observer
      integrates the plant propagates it over those samples (without it the
      estimate lags: on the fake device at 10 kHz it fell millimetres
      behind within a flight).  :class:`emv_controller.base.EventController`
      ignores it.

    Attributes the bench reads after every :meth:`update`:

    * ``phase``: one of ``release``, ``preset``, ``feedback``, ``landed``
      (:data:`emv_controller.base.PHASES`); ``landed`` held for the bench's
      ``post_landing_samples`` ends the event as a landing.
    * ``switch_index``: k of the switch to feedback (None before it), and
      ``y_fb``, ``v_fb``: the position / velocity estimates there (seed 000's
      Y_fb, V_fb; NaN if none), for the event record.
    * ``signals``: dict of per-sample values for the event record; the keys
      ``y_hat``, ``v_hat`` (estimates), ``y_d`` (desired), ``y_r``
      (reference) are recorded, NaN where missing.

    Class attributes: ``name`` (the name it is registered under, shown in
    logs and records) and ``reference`` (the paper or author it comes from).
    """

    name: str
    reference: str
    phase: str
    signals: dict

    def start(self, feedforward=None):
        """Reset for a new event that releases at k = 0."""

    def update(self, sample):
        """``(u_l, u_u)`` for ``sample``."""


@runtime_checkable
class LearnableCore(ControllerCore, Protocol):
    """A core seed 000's SVD learning (``ilc_settings:=paper`` / ``svd``) can
    run on top of: the discrete closed loop from the catching coil's preset
    voltage to the position, linearised at the seat, and its equilibrium
    voltage ``u_eq`` (V).  Without them the supervisor's energy loop
    (``best``) still learns the preset level."""

    u_eq: float

    def closed_loop(self):
        """``control.StateSpace`` (discrete, ``dt`` = the sample time) from the
        preset voltage deviation to the position (first output)."""


def check_core(cls, origin):
    """``cls`` if it is a class with the members of :class:`ControllerCore`;
    else ``ValueError`` naming ``origin`` (where it came from) and what lacks."""
    if not isinstance(cls, type):
        raise ValueError(f'controller {origin} is {cls!r}, not a class')
    missing = [m for m in ('start', 'update') if not callable(getattr(cls, m, None))]
    missing += [a for a in ('name', 'reference') if not isinstance(getattr(cls, a, None), str)]
    if missing:
        raise ValueError(f"controller {origin} ({cls.__module__}.{cls.__qualname__}) lacks "
                         f"{', '.join(missing)} of emv_controller.interface.ControllerCore")
    return cls
