# Testbench configuration for model hoffmann2003 (scripts/run_testbench.sh --model hoffmann2003).
# Command-line options of run_testbench.sh override these.
plant_node:
  ros__parameters:
    model: hoffmann2003
    sample_time: 1.0e-4
    mode: lockstep
    initial_state: closed
    initial_hold_voltage: 0.0   # released at t = 0, the seed papers' idealisation
    flux_sensor: measured
controller_node:
  ros__parameters:
    model: hoffmann2003
    sample_time: 1.0e-4
    initial_state: closed
    wait_for_supervisor: true
ilc_supervisor:
  ros__parameters:
    model: hoffmann2003
    sample_time: 1.0e-4
    initial_state: closed
    dwell: 0.005
