# driver_node defaults (README "Hardware driver"); any -p name:=value overrides.
# A relative calibration_file is looked up in the working folder, then in this
# package's config folder.  0 for supply_voltage / voltage_limit / supply_min
# selects the model's rig supply / that supply / half of it.
/**:                              # driver_node or realtime_loop (hardware:=driver)
  ros__parameters:
    root: /                      # prefix of /sys and /dev (a fake tree for fake_device)
    calibration_file: calibration_example.yaml
    model: hoffmann2003          # flux map (seed 002 Eq. 19 / seed 003 Eq. 20), default supply
    sample_time: 1.0e-3          # s, wall-clock measurement period
    mode: realtime
    adc: sysfs                   # sysfs | buffered (/dev/iio:deviceX)
    adc_buffer_length: 64
    pwm_chip: 0
    pwm_channel_l: 0
    pwm_channel_u: 1
    pwm_period: 50000            # ns (20 kHz)
    pwm_polarity: normal
    max_duty: 1.0
    command_delay: 1             # a command acts from the next sample: lqr predicts over it
    measurement_delay: 0         # 1 where the ADC shows the sample before (the fake device)
    direction: none              # none | sysfs | gpiod (H-bridge direction lines)
    direction_line_l: 0
    direction_line_u: 1
    gpio_chip: /dev/gpiochip0
    heartbeat_gpio: none         # none | sysfs | gpiod: a line toggled every sample
    heartbeat_line: 2            #   (feeds a hardware watchdog, README Safety)
    supply_voltage: 0.0
    voltage_limit: 0.0
    current_limit: 10.0          # A, measured; beyond it: coils off, latched
    watchdog_timeout: 0.05       # s without a valid command: coils off until the next
    supply_min: 0.0
    flux_source: reconstructed   # reconstructed | search_coil | none
    export_timeout: 2.0
