# ADC channels of the bench and their calibration (driver_node's calibration_file).
# Each quantity: IIO device X (/sys/bus/iio/devices/iio:deviceX), channel Y
# (in_voltageY_raw), and either gain/offset (x = gain * v + offset, v in volts
# after the IIO scale) or a table of [v, x] points (strictly increasing v,
# interpolated linearly, extrapolated along the end segments).
# This example: a 0-3.3 V ADC; position sensor 0-3.3 V over -5..+5 mm; Hall
# current sensors centred at 1.65 V, +/-25 A over the range; supply through a
# 1:100 divider.  Replace every number by the bench's own calibration.
position:  {device: 0, channel: 0, gain: 3.0303030303e-3, offset: -5.0e-3}   # m
current_l: {device: 0, channel: 1, gain: 15.151515152, offset: -25.0}       # A
current_u: {device: 0, channel: 2, table: [[0.0, -25.0], [1.65, 0.0], [3.3, 25.0]]}   # A
supply:    {device: 0, channel: 3, gain: 100.0}                              # V
# search-coil fluxes (flux_source: search_coil), e.g. through an analog integrator:
# flux_l: {device: 0, channel: 4, gain: 0.01, offset: -0.0165}   # Vs
# flux_u: {device: 0, channel: 5, gain: 0.01, offset: -0.0165}   # Vs
