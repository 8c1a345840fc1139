#!/usr/bin/env bash
# The main job: plant, controller, ILC supervisor and recorder as separate
# processes for a number of valve cycles; then summary.json, cycles.csv and
# plots from the bag.  Works from a fresh checkout (sets up on first use).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)

usage() {
  cat <<EOF
usage: scripts/run_testbench.sh [options]
  --cycles N            valve cycles (events; default 40)
  --controller NAME     lqr | posflux | clf | flatness | pi (default lqr), a core installed
                        as a plug-in, or package.module:Class (docs/writing_a_controller.md)
  --model NAME          hoffmann2003 | hoffmann2003_printed | peterson2006 | chung2007
                        (default hoffmann2003)
  --no-ilc              inner loop only, no learning
  --gas-force-ramp N    gas-force peak grows by N newtons every 10 openings (default 0)
  --gas-force-max F     the peak stops growing at F newtons (default 20)
  --gas-force-sign +|-  + opposes the opening (default), - aids it
  --noise on|off        seed 000 sensor noise (default off)
  --plant-scale N=V     the plant deviates from the design model: N is mass, damping,
                        stiffness, resistance or inductance, V its factor (repeatable;
                        the controllers never see it)
  --resistance-drift P  coil heating: the resistance grows by P % over the run (spread
                        linearly over about 12 ms of plant time per cycle)
  --out DIR             output folder (default out/run-YYYYmmdd-HHMMSS)
  --driver              the real-time loop (emv_controller's realtime_loop: controller and
                        hardware driver in one process, one loop) on the bench, started by
                        its guard; driver parameters: emv_plant's config/driver.yaml; at the
                        end the driver's PWM channels must read disabled
  --fake-device         with --driver: a fake_device process (the model on files) on a
                        temporary tree in /dev/shm (or on --sysfs-root DIR); summary.json
                        then has the device's true impacts beside the sensors' figures
  --sysfs-root DIR      with --driver: the driver's root of /sys and /dev (default /)
  --realtime            the real-time loop on the simulator (a real-time HIL plant in the
                        loop's process) instead of the lock-step plant and controller nodes
  --sample-time S       with --driver or --realtime: the sample period (default 0.002 s)
  --composed            plant, controller and supervisor in one process (emv_bringup's
                        composed executable: one loop, same results); simulator only
  --live                a live view for Foxglove: each event, its samples and the cycle
                        figures on ws://127.0.0.1:8765 (docs/live_view.md); the first
                        event waits for it
  --live-port P         the live view on port P (implies --live)
  -h, --help            this text
Writes DIR/bag (rosbag2, MCAP), DIR/summary.json, DIR/cycles.csv, DIR/*.png, DIR/logs/.
EOF
}

fake_summary="" cycles=40 controller=lqr model=hoffmann2003 ilc=true ramp=0.0 ramp_max=20.0 sign=1.0 noise=false out=""
driver=false fake=false sysfs_root="" sample_time=0.002 composed=false drift=0 realtime=false
live=false live_port=8765
plant_args=() sup_args=()
while [ $# -gt 0 ]; do
  case "$1" in
    --cycles) cycles=$2; shift 2;;
    --controller) controller=$2; shift 2;;
    --model) model=$2; shift 2;;
    --no-ilc) ilc=false; shift;;
    --gas-force-ramp) ramp=$2; shift 2;;
    --gas-force-max) ramp_max=$2; shift 2;;
    --gas-force-sign) case "$2" in +) sign=1.0;; -) sign=-1.0;;
                        *) echo "run_testbench: --gas-force-sign takes + or -" >&2; exit 2;; esac
                      shift 2;;
    --noise) case "$2" in on) noise=true;; off) noise=false;;
               *) echo "run_testbench: --noise takes on or off" >&2; exit 2;; esac; shift 2;;
    --out) out=$2; shift 2;;
    --driver) driver=true; shift;;
    --composed) composed=true; shift;;
    --realtime) realtime=true; shift;;
    --live) live=true; shift;;
    --live-port) live=true; live_port=$2; shift 2;;
    --fake-device) fake=true; shift;;
    --sysfs-root) sysfs_root=$2; shift 2;;
    --sample-time) sample_time=$2; shift 2;;
    --plant-scale) case "$2" in
                     mass=*|damping=*|stiffness=*|resistance=*|inductance=*)
                       plant_args+=(-p "${2%%=*}_scale:=${2#*=}");;
                     *) echo "run_testbench: --plant-scale takes NAME=VALUE, NAME one of mass damping stiffness resistance inductance" >&2; exit 2;;
                   esac; shift 2;;
    --resistance-drift) drift=$2; shift 2;;
    -h|--help) usage; exit 0;;
    *) echo "run_testbench: unknown option $1" >&2; usage >&2; exit 2;;
  esac
done
case "$live_port" in ''|*[!0-9]*) echo "run_testbench: --live-port takes a port number" >&2; exit 2;; esac
case "$cycles" in ''|*[!0-9]*) echo "run_testbench: --cycles takes a positive integer" >&2; exit 2;; esac
case "$ramp" in ''|*[!0-9.]*) echo "run_testbench: --gas-force-ramp takes newtons >= 0" >&2; exit 2;; esac
[[ "$ramp" == *.* ]] || ramp="$ramp.0"
case "$ramp_max" in ''|*[!0-9.]*) echo "run_testbench: --gas-force-max takes newtons >= 0" >&2; exit 2;; esac
[[ "$ramp_max" == *.* ]] || ramp_max="$ramp_max.0"
case "$drift" in ''|*[!0-9.-]*) echo "run_testbench: --resistance-drift takes a percentage" >&2; exit 2;; esac
# % over the whole run as % per second of plant time: a cycle takes about 12 ms of
# plant time (200 lqr cycles on hoffmann2003: 2.26 s); the summary records the outcome
plant_args+=(-p "resistance_drift:=$(awk -v p="$drift" -v n="$cycles" 'BEGIN { printf "%.6g", p / (n * 0.012) }')")
if [ $composed = true ] && { [ $driver = true ] || [ $realtime = true ]; }; then
  echo "run_testbench: --composed runs the lock-step simulator; not with --driver or --realtime" >&2; exit 2
fi
if [ $driver = true ] && [ $realtime = true ]; then
  echo "run_testbench: --realtime runs the simulator; --driver the bench: choose one" >&2; exit 2
fi
if [ $driver = false ] && { [ $fake = true ] || [ -n "$sysfs_root" ]; }; then
  echo "run_testbench: --fake-device and --sysfs-root need --driver" >&2; exit 2
fi

"$root/scripts/setup.sh" -q
set +u   # colcon's setup.bash reads unset variables
# shellcheck disable=SC1091
source "$root/scripts/env.sh"
set -u
config="$root/ros2_ws/install/emv_bringup/share/emv_bringup/config/$model.yaml"
[ -f "$config" ] || { echo "run_testbench: no configuration for model '$model' ($config)" >&2; exit 2; }

out=${out:-$root/out/run-$(date +%Y%m%d-%H%M%S)}
if [ -e "$out/bag" ]; then echo "run_testbench: $out/bag exists; choose another --out" >&2; exit 2; fi
mkdir -p "$out/logs"
# a domain id no concurrent or recent run on this host uses, held while this script runs
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$(python -m emv_common.domains claim --pid $$)}
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}

declare -A pids
installed() { echo "$root/ros2_ws/install/$1/lib/$1/$2"; }   # installed PKG EXE
start() {   # start NAME PKG EXE ARGS...: one node as its own process, log in $out/logs
  local name=$1 pkg=$2 exe=$3; shift 3
  # the guard never through ros2 run: that would stand between it and its signals
  if [ "$exe" != guard ] && command -v ros2 >/dev/null 2>&1; then
    ros2 run "$pkg" "$exe" "$@" > "$out/logs/$name.log" 2>&1 &
  else
    "$(installed "$pkg" "$exe")" "$@" > "$out/logs/$name.log" 2>&1 &
  fi
  pids[$name]=$!
}

stop_all() {
  local name
  for name in "${!pids[@]}"; do kill -INT "${pids[$name]}" 2>/dev/null || true; done
  for _ in $(seq 100); do
    local alive=0
    for name in "${!pids[@]}"; do kill -0 "${pids[$name]}" 2>/dev/null && alive=1; done
    [ $alive -eq 0 ] && return 0
    sleep 0.1
  done
  for name in "${!pids[@]}"; do kill -KILL "${pids[$name]}" 2>/dev/null || true; done
}

interrupted=0
on_signal() { interrupted=1; echo; echo "run_testbench: stopping (signal); keeping what was recorded"; }
trap on_signal INT TERM

echo "run_testbench: $cycles cycles, $controller on $model, ILC $ilc, gas ramp $ramp N/10 openings up to $ramp_max N" \
     "(sign $sign), noise $noise, ROS_DOMAIN_ID $ROS_DOMAIN_ID -> $out"
start recorder emv_bringup recorder_node --ros-args -p "output:=$out/bag"
plant=plant timing=() watched=(plant controller recorder)
if [ $live = true ]; then
  start live emv_bringup live_view --ros-args -p "port:=$live_port"
  sup_args+=(-p wait_for_subscribers:=live_view)
  echo "run_testbench: live view on ws://127.0.0.1:$live_port (Foxglove: Open connection," \
       "Foxglove WebSocket; layout docs/foxglove_layout.json)"
fi
sleep 1 || true   # the recorder discovers the topics as they appear; give it a head start
if [ $composed = true ]; then   # one process, logged as the supervisor (it ends the run)
  watched=(recorder)
  start supervisor emv_bringup composed --ros-args --params-file "$config" \
    -p "sensor_noise:=$noise" "${plant_args[@]}" -p "controller:=$controller" -p "cycles:=$cycles" -p "ilc:=$ilc" \
    -p "gas_force_step:=$ramp" -p "gas_force_max:=$ramp_max" -p "gas_force_sign:=$sign" -p wait_for_recorder:=recorder "${sup_args[@]}"
elif [ $driver = true ] || [ $realtime = true ]; then   # one real-time loop: hardware + controller
  plant=loop
  timing=(-p "sample_time:=$sample_time")
  # the loop's thread alone at SCHED_FIFO 50, below the guard's 60 (the guard must
  # preempt a stalled loop): the other processes never preempt a sample
  loop_args=(--ros-args -p "controller:=$controller" -p "model:=$model" "${timing[@]}" -p priority:=50)
  # on two CPUs or more the loop's thread keeps the last one and the fake device
  # the first, so neither waits for the other (the rest go where the scheduler puts them)
  cpus=$(nproc); loop_cpu=-1; fake_cpu=-1
  if [ "$cpus" -ge 2 ]; then loop_cpu=$((cpus - 1)); fake_cpu=0; fi
  loop_args+=(-p "cpu:=$loop_cpu")
  if [ $realtime = true ]; then
    start loop emv_controller realtime_loop "${loop_args[@]}" -p hardware:=simulator \
      -p "sensor_noise:=$noise" "${plant_args[@]}"
  else
    # the driver's defaults first: the options above override them
    loop_args=(--ros-args --params-file "$root/ros2_ws/install/emv_plant/share/emv_plant/config/driver.yaml"
               "${loop_args[@]:1}" -p hardware:=driver)
    if [ $fake = true ]; then
      if [ -z "$sysfs_root" ]; then   # a tmpfs: the fake replaces its files every sample
        tmpbase=/dev/shm; [ -d "$tmpbase" ] || tmpbase=${TMPDIR:-/tmp}
        sysfs_root=$(mktemp -d "$tmpbase/emv-fake.XXXXXX")
        trap 'rm -rf "$sysfs_root"' EXIT
      fi
      fake_summary=$out/device.json
      start fake emv_plant fake_device --root "$sysfs_root" --model "$model" --direction-lines 0 1 \
        --step "$(awk -v t="$sample_time" 'BEGIN { s = t; print (s > 1e-4 ? 1e-4 : (s < 5e-5 ? 5e-5 : s)) }')" \
        --poll "$(awk -v t="$sample_time" 'BEGIN { print (t / 2 < 3e-4 ? t / 2 : 3e-4) }')" \
        --summary "$fake_summary" --priority 50 --cpu "$fake_cpu" \
        --calibration "$root/ros2_ws/install/emv_plant/share/emv_plant/config/calibration_example.yaml"
      for _ in $(seq 100); do [ -f "$sysfs_root/fake_device.ready" ] && break; sleep 0.1; done
      # the fake's H-bridge and ADC range; its ADC shows the state of its step
      # boundary before the read (1.1 samples old, docs/realtime.md); a watchdog that
      # tolerates this machine's rclpy spikes
      loop_args+=(-p direction:=sysfs -p current_limit:=24.0 -p measurement_delay:=1
                  -p watchdog_timeout:=0.25)
    fi
    [ -n "$sysfs_root" ] && loop_args+=(-p "root:=$sysfs_root")
    # the guard (README, Safety) runs the loop as its child, reads its outputs from these
    # arguments, and switches them off when the loop dies or stalls; the loop keeps its
    # scheduling (at SCHED_FIFO it would starve the publisher and the other nodes)
    driver_cmd=("$(installed emv_controller realtime_loop)" "${loop_args[@]}")
    start loop emv_plant guard --node realtime_loop --stall-limit 0.5 --driver-priority 0 "${driver_cmd[@]}"
  fi
else
  start plant emv_plant plant_node --ros-args --params-file "$config" -p "sensor_noise:=$noise" \
    "${plant_args[@]}"
fi
if [ $plant = loop ]; then   # the loop is the controller; the supervisor waits for its status
  start supervisor emv_ilc ilc_supervisor --ros-args --params-file "$config" "${timing[@]}" \
    -p "cycles:=$cycles" -p "controller:=$controller" -p "ilc:=$ilc" -p controller_node:=realtime_loop \
    -p "gas_force_step:=$ramp" -p "gas_force_max:=$ramp_max" -p "gas_force_sign:=$sign" -p wait_for_recorder:=recorder "${sup_args[@]}" \
    -p "plant_truth:=$realtime" -p measurement_seats:=false -p truth_lag_wait:=1.0
  watched=(loop recorder)
fi
if [ $composed = false ] && [ $plant = plant ]; then   # lock-step: plant and controller nodes
  start controller emv_controller controller_node --ros-args --params-file "$config" \
    -p "controller:=$controller"
  start supervisor emv_ilc ilc_supervisor --ros-args --params-file "$config" \
    -p "cycles:=$cycles" -p "controller:=$controller" -p "ilc:=$ilc" \
    -p "gas_force_step:=$ramp" -p "gas_force_max:=$ramp_max" -p "gas_force_sign:=$sign" -p wait_for_recorder:=recorder "${sup_args[@]}"
fi

[ $live = false ] || watched+=(live)

# no errexit while monitoring: a Ctrl-C also interrupts whatever the loop runs
# (sleep, grep), and the trap, not that exit status, decides what happens
set +e
status=0 shown=0
while :; do
  if ! kill -0 "${pids[supervisor]}" 2>/dev/null; then
    wait "${pids[supervisor]}" || status=$?
    unset 'pids[supervisor]'
    [ $status -eq 0 ] || echo "run_testbench: the supervisor failed (exit $status): $(tail -n 1 "$out/logs/supervisor.log"); see $out/logs/supervisor.log" >&2
    break
  fi
  for name in "${watched[@]}" ${pids[fake]:+fake}; do
    if ! kill -0 "${pids[$name]}" 2>/dev/null; then
      echo "run_testbench: $name died, see $out/logs/$name.log:" >&2
      tail -5 "$out/logs/$name.log" >&2
      unset "pids[$name]"; status=1
    fi
  done
  [ $status -eq 0 ] && [ $interrupted -eq 0 ] || break
  lines=$(grep -c 'ilc_supervisor\]: cycle ' "$out/logs/supervisor.log" 2>/dev/null || true)
  if [ "${lines:-0}" -gt "$shown" ]; then
    grep 'ilc_supervisor\]: cycle ' "$out/logs/supervisor.log" | sed -n "$((shown + 1)),${lines}p" \
      | sed 's/.*: cycle /  cycle /'
    shown=$lines
  fi
  sleep 0.2
done
stop_all
trap - INT TERM
set -e
pwm_status=0
if [ $driver = true ]; then   # after any end (the guard's included): no coil left on
  pwm=$("$(installed emv_plant guard)" --verify "${driver_cmd[@]}" 2>&1) || pwm_status=$?
  echo "run_testbench: $pwm"
fi

if [ ! -f "$out/bag/metadata.yaml" ]; then
  echo "run_testbench: no complete bag in $out/bag, see $out/logs/recorder.log" >&2
  exit 1
fi
echo "run_testbench: analysing $out/bag"
analyze_status=0
"$root/ros2_ws/install/emv_bringup/lib/emv_bringup/analyze" "$out/bag" --out "$out" \
  --model "$model" --controller "$controller" ${fake_summary:+--device "$fake_summary"} || analyze_status=$?
[ $pwm_status -ne 0 ] && exit $pwm_status
[ $interrupted -eq 1 ] && exit 130
[ $status -ne 0 ] && exit $status
exit $analyze_status
