# plant_node defaults (CONTRACT.md "Plant side"); any -p name:=value overrides.
# supply_voltage 0 selects the model's rig supply (200 V / 180 V / 42 V).
plant_node:
  ros__parameters:
    model: hoffmann2003
    sample_time: 1.0e-4
    mode: lockstep
    sensor_noise: false
    seed: 0
    initial_state: closed
    initial_hold_voltage: 0.0
    supply_voltage: 0.0
    gas_force_peak: 0.0
    restitution: 0.0
    eddy_currents: false
    flux_sensor: measured
