#!/usr/bin/env bash
# Closed loop over ROS 2: every episode is the node (embodied-diffusion-ros2) and the
# simulator (embodied-diffusion-sim) as two processes talking DDS on loopback, at real-time
# factor 1 with the node's real inference latency (no lockstep).
#
#   sim/suite.sh OUT.csv [EMBODIMENTS] [KINDS] [SEEDS] [-- extra node parameters]
#   sim/suite.sh runs/ros.csv "ugv uav" "gate two_gates gate_obstacle corridor room" "0 1 2 3 4"
#
# Build first: cargo build --release -p embodied-diffusion-ros2 -p embodied-diffusion-sim
set -uo pipefail
out=${1:?usage: sim/suite.sh OUT.csv [EMBODIMENTS] [KINDS] [SEEDS] [-- node params]}
embodiments=${2:-"ugv uav"}
kinds=${3:-"gate two_gates gate_obstacle corridor room"}
seeds=${4:-"0 1 2 3 4"}
shift $(( $# < 4 ? $# : 4 ))
[ "${1:-}" = "--" ] && shift
bin="$(cd "$(dirname "$0")/.." && pwd)/target/release"
logs="${out%.csv}.logs"
mkdir -p "$logs"
echo "embodiment,kind,seed,outcome,time_s,path_length_m,min_clearance_m,final_goal_distance_m,plans,mean_latency_ms" > "$out"
domain=120
for e in $embodiments; do
  for k in $kinds; do
    for s in $seeds; do
      domain=$(( domain + 1 > 230 ? 120 : domain + 1 ))
      name="$logs/${e}_${k}_${s}"
      ROS_LOCALHOST_ONLY=1 ROS_DOMAIN_ID=$domain "$bin/embodied-diffusion-ros2" --ros-args \
        -p embodiment:="$e" -p use_sim_time:=true -p log_steps:=true "$@" > "$name.node.log" 2>&1 &
      node=$!
      ROS_LOCALHOST_ONLY=1 ROS_DOMAIN_ID=$domain "$bin/embodied-diffusion-sim" --kind "$k" \
        --seed "$s" --embodiment "$e" --trace "$name.trace.csv" > "$name.sim.out" 2> "$name.sim.log"
      kill "$node" 2>/dev/null; wait "$node" 2>/dev/null
      line=$(tail -n 1 "$name.sim.out")
      field() { echo "$line" | tr ' ' '\n' | sed -n "s/^$1=//p"; }
      plans=$(grep -c '] step ' "$name.node.log")
      latency=$(sed -n 's/.*latency \([0-9]*\) ms.*/\1/p' "$name.node.log" | awk '{s+=$1} END {if (NR) printf "%.0f", s/NR}')
      echo "$e,$k,$s,${line%% *},$(field time_s),$(field path_length_m),$(field min_clearance_m),$(field final_goal_distance_m),$plans,$latency" | tee -a "$out"
    done
  done
done
