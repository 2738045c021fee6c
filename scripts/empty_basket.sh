#!/usr/bin/env bash
# Empty the basket: start the whole bin_picking graph (robot_driver, basket_detector,
# haf_grasp_planner, locomo_grasp_planner, executive), each node in its own process and
# session with its config file, wait until every service answers, reset the simulated scene,
# send the EmptyBasket goal, print the summary (HAF paper Tables II and III), and stop every
# process group on exit, on error and on Ctrl-C.
#
# Usage: empty_basket.sh [--planner haf|locomo|both] [--hand pg70|sensorhand]
#                        [--camera kinect|ensenso] [--objects N] [--object-set SET]
#                        [--seed N] [--record FILE.mcap] [--gui] [--no-fallback]
#                        [--max-attempts N] [--time-limit S] [--wait S] [--run-dir DIR]
# --hand is the one hand of the whole cell (driver, both planners, executive); --record
# writes every cloud, basket, grasp, marker and attempt of the run into one MCAP file.
# The launch file launch/empty_basket.launch.py starts the same nodes with the same files.
# Exit code: that of the goal client (0 emptied, 1 not emptied, 2 aborted, 3 graph not up).
# Environment: ROS_DOMAIN_ID (a free one is picked when unset), BIN_PICKING_VENV.
set -euo pipefail

planner=both
hand=pg70
camera=kinect
record=''
objects=-1
object_set=''
seed=0
gui=false
fallback=1
max_attempts=0
time_limit=0
wait_s=180
run_dir=''

usage() { sed -n '2,16p' "$0" | sed 's/^# \{0,1\}//'; }
while [ $# -gt 0 ]; do
  case "$1" in
    --gui|--no-fallback|-h|--help) ;;
    --*) [ $# -ge 2 ] || { echo "empty_basket.sh: $1 needs a value (see --help)" >&2; exit 2; } ;;
  esac
  case "$1" in
    --planner) planner="$2"; shift 2 ;;
    --hand) hand="$2"; shift 2 ;;
    --camera) camera="$2"; shift 2 ;;
    --record) record="$2"; shift 2 ;;
    --objects) objects="$2"; shift 2 ;;
    --object-set) object_set="$2"; shift 2 ;;
    --seed) seed="$2"; shift 2 ;;
    --gui) gui=true; shift ;;
    --no-fallback) fallback=0; shift ;;
    --max-attempts) max_attempts="$2"; shift 2 ;;
    --time-limit) time_limit="$2"; shift 2 ;;
    --wait) wait_s="$2"; shift 2 ;;
    --run-dir) run_dir="$2"; shift 2 ;;
    -h|--help) usage; exit 0 ;;
    *) echo "empty_basket.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done
case "$planner" in haf|locomo|both) ;; *)
  echo "empty_basket.sh: --planner must be haf, locomo or both, got '$planner'" >&2; exit 2 ;;
esac
case "$hand" in pg70|sensorhand) ;; *)
  echo "empty_basket.sh: --hand must be pg70 or sensorhand, got '$hand'" >&2; exit 2 ;;
esac
case "$camera" in kinect|ensenso) ;; *)
  echo "empty_basket.sh: --camera must be kinect or ensenso, got '$camera'" >&2; exit 2 ;;
esac
if [ -n "$record" ]; then
  mkdir -p "$(dirname "$record")"
  record="$(cd "$(dirname "$record")" && pwd)/$(basename "$record")"
fi

say() { echo "[empty_basket] $*" >&2; }

# --- environment: the source tree (bootstrap when needed) or an installed prefix -----------
own_dds_profile="${FASTRTPS_DEFAULT_PROFILES_FILE:-}"   # a profile of the caller's
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
if [ -f "$here/../tools/bootstrap.sh" ]; then
  repo="$(cd "$here/.." && pwd)"
  "$repo/tools/bootstrap.sh" --quiet
  # shellcheck disable=SC1091
  source "$repo/tools/env.sh"
  prefix="${BIN_PICKING_VENV:-$repo/.venv}"
else
  prefix="$(cd "$here/../../.." && pwd)"      # <prefix>/share/bin_picking/scripts
  export PATH="$prefix/bin:$PATH"
  export AMENT_PREFIX_PATH="$prefix${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
fi
python="$prefix/bin/python"
lib="$prefix/lib/bin_picking"
config="$prefix/share/bin_picking/config"
[ -x "$lib/executive" ] || { say "no bin_picking executables in $lib"; exit 3; }

# with a caller's profile, the caller's discovery range (LOCALHOST when unset)
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
unset ROS_LOCALHOST_ONLY
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
# the source folders must not shadow the installed package
export PYTHONSAFEPATH=1

# --- a free ROS domain, held with a lock for the life of this script ------------------------
domain_in_use() {  # any UDP socket bound in the domain's port range (7400 + 250 d ...)?
  local low=$((7400 + 250 * $1)) high=$((7400 + 250 * $1 + 249))
  ss -Huan 2>/dev/null | awk '{print $4}' | sed 's/.*://' \
    | awk -v lo="$low" -v hi="$high" '$1 >= lo && $1 <= hi {found=1} END {exit !found}'
}
if [ -z "${ROS_DOMAIN_ID:-}" ]; then
  for domain in $(shuf -i 1-100); do
    exec 8>"/tmp/bin_picking_domain_$domain.lock"
    if flock -n 8 && ! domain_in_use "$domain"; then
      export ROS_DOMAIN_ID="$domain"
      break
    fi
    exec 8>&-
  done
  [ -n "${ROS_DOMAIN_ID:-}" ] || { say "no free ROS_DOMAIN_ID in 1-100"; exit 3; }
fi

stamp="$(date -u +%Y%m%dT%H%M%SZ)"
run_dir="${run_dir:-${HOME}/.ros/bin_picking_runs/${stamp}_$$}"
mkdir -p "$run_dir"
run_dir="$(cd "$run_dir" && pwd)"
export ROS_LOG_DIR="$run_dir/ros_log"
# Fast DDS profile of every process: UDP on 127.0.0.1 only (no shared memory, nothing in
# /dev/shm) and a short lease (a node that crashes leaves the graph after 3 s, not 20 s).
# rmw_fastrtps adds shared memory under ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, so the
# profile does the localhost-only part itself (see bin_picking/executive/dds_profile.py).
if [ -z "$own_dds_profile" ]; then
  "$python" -m bin_picking.executive.dds_profile "$run_dir/fastdds_profile.xml" >/dev/null
  export FASTRTPS_DEFAULT_PROFILES_FILE="$run_dir/fastdds_profile.xml"
  export FASTDDS_DEFAULT_PROFILES_FILE="$FASTRTPS_DEFAULT_PROFILES_FILE"
  export ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET
fi
say "run folder $run_dir, ROS_DOMAIN_ID $ROS_DOMAIN_ID, planner $planner, hand $hand"

# --- process groups and their cleanup --------------------------------------------------------
declare -A group_of=()
client_pid=''
cleanup() {
  local status=$?
  trap - EXIT INT TERM
  if [ -n "$client_pid" ] && kill -0 "$client_pid" 2>/dev/null; then
    kill -INT "$client_pid" 2>/dev/null || true   # it cancels the goal and reports
    for _ in $(seq 150); do kill -0 "$client_pid" 2>/dev/null || break; sleep 0.1; done
    kill -KILL "$client_pid" 2>/dev/null || true
  fi
  local name pgid
  for name in "${!group_of[@]}"; do
    kill -INT -- "-${group_of[$name]}" 2>/dev/null || true
  done
  for _ in $(seq 50); do
    local alive=0
    for pgid in "${group_of[@]}"; do kill -0 -- "-$pgid" 2>/dev/null && alive=1; done
    [ "$alive" = 0 ] && break
    sleep 0.1
  done
  for name in "${!group_of[@]}"; do
    if kill -0 -- "-${group_of[$name]}" 2>/dev/null; then
      say "$name did not stop on SIGINT within 5 s: killing its process group"
      kill -KILL -- "-${group_of[$name]}" 2>/dev/null || true
    fi
  done
  wait 2>/dev/null || true   # reap the killed children: nothing is left when this returns
  say "all processes stopped; logs in $run_dir"
  exit "$status"
}
trap cleanup EXIT
trap 'say "interrupted"; exit 130' INT
trap 'say "terminated"; exit 143' TERM

start_node() {  # start_node <executable> [ros args...]: own session, own log, pgid recorded
  local name="$1"; shift
  local params=()
  [ -f "$config/$name.yaml" ] && params=(--params-file "$config/$name.yaml")
  setsid bash -c 'echo $$ > "$0.pgid"; exec "$@"' "$run_dir/$name" \
    "$lib/$name" --ros-args "${params[@]}" "$@" >"$run_dir/$name.log" 2>&1 8>&- &
  for _ in $(seq 50); do [ -s "$run_dir/$name.pgid" ] && break; sleep 0.02; done
  group_of[$name]="$(cat "$run_dir/$name.pgid")"
  say "started $name (process group ${group_of[$name]}, log $run_dir/$name.log)"
}

# the same nodes, files and overrides as launch/empty_basket.launch.py
start_node robot_driver -p "gui:=$gui" -p "hand_profile:=$hand" -p "camera_profile:=$camera"
start_node basket_detector
start_node haf_grasp_planner -p "hand_profile:=$hand"
start_node locomo_grasp_planner -p "hand_profile:=$hand"
executive_args=(-p "log_directory:=$run_dir" -p "hand_profile:=$hand")
[ -z "$record" ] || executive_args+=(-p "record_file:=$record")
start_node executive "${executive_args[@]}"

optional=''
case "$planner" in
  locomo) optional=haf ;;
  haf) optional=locomo ;;
esac
client_args=(--planner "$planner" --objects "$objects" --object-set "$object_set"
             --seed "$seed" --wait "$wait_s" --optional "$optional"
             --max-attempts "$max_attempts" --time-limit "$time_limit")
[ "$fallback" = 1 ] || client_args+=(--no-fallback)

"$python" -m bin_picking.executive.send_goal "${client_args[@]}" 8>&- &
client_pid=$!
set +e
wait "$client_pid"
code=$?
set -e
client_pid=''
if [ "$code" != 0 ]; then
  for name in "${!group_of[@]}"; do
    if ! kill -0 -- "-${group_of[$name]}" 2>/dev/null; then
      say "$name is not running; the end of its log:"
      tail -n 15 "$run_dir/$name.log" >&2 || true
    fi
  done
fi
exit "$code"
