"""One valve event of a controller core against the simulated plant, no ROS.

The same loop plant_node and the controller node close over the wire, in
one function: for tests, design studies and the no-ROS benchmark ceiling.
"""

import math
from collections import namedtuple

from emv_plant.actuator import Actuator
from emv_plant.sensors import Sensors
from emv_plant.simulator import Simulator

from emv_controller.base import Mirrored, Sample, hold_voltage
from emv_controller.coil_resistance import HeldCoils, corrected

__all__ = ['EventResult', 'held_resistances', 'run_events', 'simulate_hold', 'simulate_event']

#: contact: first impact on the catching seat (emv_plant.simulator.Contact or None);
#: travel_time: from leaving the seat to that impact (s); trace: per-sample dicts
EventResult = namedtuple('EventResult', 'contact travel_time trace simulator')


def simulate_event(core, model, *, sample_time=1.0e-4, feedforward=None, direction='open',
                   samples=100, gas_force_peak=0.0, noise=False, seed=0, flux='measured',
                   supply_voltage=None, settle=0, held=False, stop=None, resistances=None):
    """Run ``core`` for one event from rest on the releasing seat.

    The plant starts released at t = 0 (no holding flux), as in the seed
    papers, or with ``held`` as on the bench: the releasing coil carries the
    steady flux of :func:`~emv_controller.base.hold_voltage`.  Runs
    ``samples`` samples, or until ``settle`` samples after the first impact
    on the catching seat when ``settle`` > 0, or until ``stop(core)`` is
    true after a sample.  ``resistances``: the (lower, upper) coils'
    resistances as a bench measured them (:func:`held_resistances`); each
    voltage is then corrected by them as the event runner does
    (:func:`emv_controller.coil_resistance.corrected`).

    Returns an :class:`EventResult`; ``trace`` holds, per sample, the true
    ``y``, ``v``, the applied ``u_l``, ``u_u`` and the core's ``phase`` and
    ``signals``.
    """
    if direction not in ('open', 'close'):
        raise ValueError(f"direction must be 'open' or 'close', got {direction!r}")
    sim = Simulator(model, sample_time, 'closed' if direction == 'open' else 'open',
                    initial_hold_voltage=hold_voltage(model) if held else 0.0,
                    gas_force_peak=gas_force_peak)
    sensors = Sensors(model, noise, seed, flux=flux)
    actuator = Actuator(supply_voltage or model.default_supply)
    runner = core if direction == 'open' else Mirrored(core)
    runner.start(feedforward)
    catch = -1 if direction == 'open' else 1
    if resistances is not None:   # each coil's correction (ValveEventRunner.corrections)
        dr_l, dr_u = (r - core.model.coil_resistance() for r in resistances)
    contact, t_leave, trace, after = None, None, [], 0
    for k in range(samples):
        y, i_l, i_u, phi_l, phi_u = sensors.read(sim.state)
        u_l, u_u = runner.update(Sample(k, sim.t, y, i_l, i_u, phi_l, phi_u))
        if not (math.isfinite(u_l) and math.isfinite(u_u)):
            raise FloatingPointError(f'controller returned ({u_l}, {u_u}) at k = {k}')
        if resistances is not None:
            u_l = corrected(u_l, i_l, dr_l, actuator.supply)
            u_u = corrected(u_u, i_u, dr_u, actuator.supply)
        u_l, u_u = actuator.apply(u_l), actuator.apply(u_u)
        i_true = model.currents(sim.state)
        trace.append({'k': k, 't': sim.t, 'y': sim.state[0], 'v': sim.state[1],
                      'i_l': i_true[0], 'i_u': i_true[1], 'u_l': u_l, 'u_u': u_u,
                      'phase': core.phase, **core.signals})
        was_seated = sim.seat
        for c in sim.step(u_l, u_u):
            if contact is None and c.seat == catch:
                contact = c
        if t_leave is None and was_seated and not sim.seat:
            t_leave = sim.t - sample_time   # left inside this sample
        if contact is not None:
            after += 1
            if settle and after >= settle:
                break
        if stop is not None and stop(core):
            break
    travel = None if contact is None or t_leave is None else contact.t - t_leave
    return EventResult(contact, travel, trace, sim)


def run_events(plant, runner, events, control, gap=50):
    """Alternating valve events through ``runner`` (a ValveEventRunner) on
    ``plant`` (an :class:`emv_plant.plant.Plant`), each commanded ``gap``
    samples after the last one ended.

    Per sample ``control(n, m)`` gets the sample index and the plant's
    measurement and returns the voltages the coils get and the finished
    record (or None): it steps the runner, or perturbs the loop around it (a
    skipped slot, a delayed measurement or command).  Returns ``(landed, |v_c|
    of the first arrival on the target seat or None)`` per event.
    """
    out, n, next_at, first = [], 0, 0, None
    while len(out) < events:
        m = plant.measurement()
        if not runner.busy and n >= next_at:
            runner.command(len(out), -(runner.seat or runner.last_event), n)
            first = None
        u, record = control(n, m)
        contacts = plant.command(float(n), *u) or []
        first = first or next((abs(c.v) for c in contacts if c.seat == runner.last_event), None)
        if record is not None:
            out.append((record.landed, first))
            next_at = n + gap
        n += 1
    return out


def simulate_hold(design, plant, sample_time, sensors, samples=50, voltage=None):
    """Readings ``(u, i, phi)`` of a hold of the lower seat on ``plant`` at
    ``voltage`` (default: the design's hold voltage), from the design's seated
    flux, through ``sensors``."""
    u = hold_voltage(design) if voltage is None else voltage
    sim = Simulator(plant, sample_time, 'open', initial_hold_voltage=hold_voltage(design))
    out = []
    for _ in range(samples):
        _, i_l, _, phi_l, _ = sensors.read(sim.state)
        out.append((u, i_l, phi_l))
        sim.step(u, 0.0)
    return out


def held_resistances(design, plant, sample_time=1.0e-4, seed=0, samples=50):
    """Both coils' resistances as one hold of each measures them
    (:class:`~emv_controller.coil_resistance.HeldCoils`, the plant's noisy
    sensors; the models are symmetric, so the upper coil's hold is simulated
    as the lower one's)."""
    coils = HeldCoils(design, sample_time)
    sensors = Sensors(plant, True, seed)
    for coil in (0, 1):
        coils.begin(coil)
        for n, (u, i, phi) in enumerate(simulate_hold(design, plant, sample_time, sensors,
                                                      samples)):
            coils.observe(n, u, i, phi)
        coils.end()
    return tuple(coils.resistance)
