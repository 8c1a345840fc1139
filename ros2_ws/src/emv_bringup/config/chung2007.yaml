# Testbench configuration for model chung2007 (scripts/run_testbench.sh --model chung2007).
# Command-line options of run_testbench.sh override these.
/**:   # every node of the graph alike (the supervisor refuses a model or sample_time mismatch)
  ros__parameters:
    model: chung2007
    sample_time: 1.0e-4
    initial_state: closed
plant_node:
  ros__parameters:
    mode: lockstep
    initial_hold_voltage: 0.0   # released at t = 0, the seed papers' idealisation
    flux_sensor: measured
controller_node:
  ros__parameters:
    wait_for_supervisor: true
ilc_supervisor:
  ros__parameters:
    dwell: 0.005
