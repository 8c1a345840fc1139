# Testbench configuration for model peterson2006 (scripts/run_testbench.sh --model peterson2006).
# Command-line options of run_testbench.sh override these.
plant_node:
  ros__parameters:
    model: peterson2006
    sample_time: 1.0e-4
    mode: lockstep
    initial_state: closed
    initial_hold_voltage: 0.0   # released at t = 0, the seed papers' idealisation
    flux_sensor: measured
controller_node:
  ros__parameters:
    model: peterson2006
    sample_time: 1.0e-4
    initial_state: closed
    wait_for_supervisor: true
ilc_supervisor:
  ros__parameters:
    model: peterson2006
    sample_time: 1.0e-4
    initial_state: closed
    dwell: 0.005
