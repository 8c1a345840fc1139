"""The plant's parameter specs (the checks: :mod:`emv_common.parameters`).
``PARAMETERS`` are plant_node's.  :data:`SHARED` declares once the
parameters every node of a graph has alike (the supervisor checks model and
sample time across the nodes' ready statuses); a node takes them with its
own description where its use differs.
"""

from emv_common.parameters import ParameterError, Spec, check_specs, finite, one_of
from emv_plant.models import MODELS
from emv_plant.models.base import SCALE_NAMES
from emv_plant.sensors import FLUX_SOURCES

__all__ = ['PARAMETERS', 'SHARED', 'check']

#: the parameters every node of one graph has alike, by name; supply_voltage
#: <= 0 means "the model's rig supply" (seed 000: 200 V, seeds 002/003: 180 V,
#: seed 001: 42 V)
SHARED = {spec.name: spec for spec in (
    Spec('model', 'hoffmann2003', ' | '.join(sorted(MODELS)), one_of(*MODELS),
         'actuator model (paper)'),
    Spec('sample_time', 1.0e-4, '(0, 0.01] s', finite(0.0, 0.01, lo_open=True),
         'sample period of the zero-order hold'),
    Spec('initial_state', 'closed', 'closed | open', one_of('closed', 'open'),
         'seat at t = 0 (closed = upper)'),
    Spec('supply_voltage', 0.0, '(0, 1000] V, or 0 for the model\'s rig supply',
         finite(0.0, 1000.0), 'commands are clipped to plus/minus this'))}

PARAMETERS = (
    SHARED['model'],
    SHARED['sample_time'],
    Spec('mode', 'lockstep', 'lockstep | realtime', one_of('lockstep', 'realtime'),
         'lockstep: wait for command n before integrating; realtime: wall clock'),
    Spec('sensor_noise', False, 'true | false', one_of(True, False),
         'position (seed 000 Sec. VIII) and current noise'),
    Spec('seed', 0, 'integer >= 0', lambda x: type(x) is int and x >= 0,
         'seed of the sensor-noise generator'),
    SHARED['initial_state'],
    Spec('initial_hold_voltage', 0.0, '[0, supply_voltage] V', finite(0.0),
         'held coil starts at this voltage\'s steady-state flux; 0 = released at t = 0'),
    SHARED['supply_voltage'],
    Spec('gas_force_peak', 0.0, 'finite N, |F| <= 2000', finite(-2000.0, 2000.0),
         'peak gas force at the upper seat during opening (signed; run-time settable)'),
    Spec('restitution', 0.0, '[0, 1)', finite(0.0, 0.999), 'coefficient of restitution'),
    Spec('eddy_currents', False, 'true | false (chung2007 only)', one_of(True, False),
         'eddy-current branch of seed 001 Eqs. (26)-(28)'),
    Spec('flux_sensor', 'measured', ' | '.join(FLUX_SOURCES), one_of(*FLUX_SOURCES),
         'phi_l, phi_u on the wire: search coil, reconstructed from i and y, or NaN'),
    Spec('position_noise_open', 0.09e-3, '[0, 1e-3] m', finite(0.0, 1e-3),
         'mean position-noise amplitude at the open end'),
    Spec('position_noise_closed', 0.06e-3, '[0, 1e-3] m', finite(0.0, 1e-3),
         'mean position-noise amplitude at the closed end'),
    Spec('current_noise', 0.01, '[0, 10] A', finite(0.0, 10.0),
         'current-noise standard deviation'),
    Spec('position_lsb', 0.0, '[0, 1e-3] m', finite(0.0, 1e-3),
         'position ADC resolution (0 = off)'),
    Spec('current_lsb', 0.0, '[0, 1] A', finite(0.0, 1.0), 'current ADC resolution (0 = off)'),
    Spec('pwm_bits', 0, '[0, 24]', lambda x: type(x) is int and 0 <= x <= 24,
         'PWM duty resolution in bits per polarity (0 = ideal)'),
    *(Spec(f'{name}_scale', 1.0, '[0.1, 10]', finite(0.1, 10.0),
           f'the plant\'s {name} over the design model\'s (controllers never see it)')
      for name in SCALE_NAMES),
    Spec('resistance_drift', 0.0, '[-1000, 1000] % per second', finite(-1000.0, 1000.0),
         'coil heating: the coil resistance changes linearly with plant time (a short '
         'lock-step run spreads a warm-up over little plant time)'),
    Spec('republish_period', 0.2, '(0, 10] s', finite(0.0, 10.0, lo_open=True),
         'lockstep: re-publish the current sample when no command came for this long'),
    Spec('command_timeout', 0.05, '(0, 60] s (wall clock)', finite(0.0, 60.0, lo_open=True),
         'realtime: no valid command for this long -> both coils 0 V (the actuator\'s '
         'fail-safe: the springs centre the armature) until commands come again'),
)

def check(values):
    """Validate plant_node parameters; fill the model's supply when 0."""
    out = check_specs(PARAMETERS, values)
    if out['supply_voltage'] == 0.0:
        out['supply_voltage'] = MODELS[out['model']].default_supply
    if out['initial_hold_voltage'] > out['supply_voltage']:
        raise ParameterError(f"parameter 'initial_hold_voltage' = {out['initial_hold_voltage']} "
                             f"is invalid; allowed: [0, supply_voltage = "
                             f"{out['supply_voltage']}] V")
    if out['eddy_currents'] and out['model'] != 'chung2007':
        raise ParameterError("parameter 'eddy_currents' = True is invalid for model "
                             f"'{out['model']}'; allowed: chung2007 only")
    return out
