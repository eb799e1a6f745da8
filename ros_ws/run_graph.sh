#!/usr/bin/env bash
# AVPLUG graph launcher (`make demo`): sim_bridge + the five nodes, each its own process, one YAML of parameters,
# a log file per node, one episode run by arm_executive, a clean stop, the result JSON as the LAST stdout line.
#
# usage: ros_ws/run_graph.sh [--scene tabletop|counter] [--tier 1|2|3] [--seed N] [--policy P] [--out DIR]
#                            [--params FILE] [--timeout S] [--grace S] [--no-bag] [--no-report] [--respawn]
#                            [--mode auto|venv|ros2] [--live] [--live-port N]
#                            [--target a19_bulb|mug|cracker_box|mustard_bottle] [--use-sim-time]
#                            [--sensing ideal|realistic] [--arm floating|fetch]
#   --policy    avplug | gridsearch | random | nbv (the view_planner's policy)
#   --target    the known target: sim_bridge places it, view_planner gets its packaged model (default a19_bulb)
#   --sensing   realistic: sim_bridge's structured-light sensor model (depth noise, quantization, holes, varied
#               lighting), and the grasp planner gets that sensor's settings (its near limit:
#               avplug_msgs_py.sensor_spec) as one configures it for a real camera; ideal (default): exact depth
#   --arm       fetch: sim_bridge moves the camera with the Fetch arm's IK and refuses unreachable views (the
#               executive tries the next-ranked view); floating (default): the seed's floating tool
#   --use-sim-time  every node (and the recorder) runs on simulated time: sim_bridge publishes /clock, frames and
#               bag times are simulated (a move lasts its length over sim_bridge's tool_speed_m_s)
#   --mode      venv: the console scripts of .venv/bin; ros2: `ros2 run <pkg> <exe>` from a sourced, colcon-built
#               workspace (a real Jazzy install); auto (default): ros2 when the avplug packages are on the ROS
#               package path, else venv. A half-sourced workspace (ros2 found, the avplug packages not) is refused.
#   --respawn   a node that dies mid-episode is started again (launch's respawn=True); without it the episode is
#               stopped at once and the result names the node.
#   --live      also start the live view, avplug_live (avplug_nodes; Foxglove WebSocket protocol) with
#               `-p port:=N` (--live-port, default 8765); refused when that executable is not installed. Its exit
#               does not end the episode (restarted with --respawn).
#   The ROS 2 launch file avplug_nodes/launch/avplug.launch.py starts the same graph (`ros2 launch avplug_nodes
#   avplug.launch.py scene:=counter ...` on a real install).
#
# DDS traffic is isolated: ROS_DOMAIN_ID from the environment, else a free one reserved (domain_coordinator) for the
# graph's lifetime; discovery LOCALHOST. Every child runs in its own process group and is stopped through it (SIGINT,
# SIGKILL after --grace seconds), so `ros2 run`, which does not forward SIGINT, stops its node too. A child that dies
# by a signal cannot remove its Fast DDS shared-memory files (RAM in /dev/shm); the launcher then removes every such
# zombie file set (python -m avplug_msgs_py.shm_clean: lock files no live process holds).
# Exit code: the executive's (0 success, 1 episode failure, 2 could not start), 1 when a node died without --respawn,
# 2 for bad arguments, 124 on --timeout, 0 when stopped by SIGINT / SIGTERM (the last line says so).
set -u

INTERRUPTED=''
on_signal() { INTERRUPTED="$1"; }
trap 'on_signal INT' INT
trap 'on_signal TERM' TERM

die() { echo "run_graph.sh: $*" >&2; exit 2; }

# No command substitution, $(...), from here on: bash (5.2) loses a SIGINT that lands while it waits for one to
# exit (its wait_for runs no trap for a child outside the jobs table), and the launcher then ran a whole episode
# after Ctrl-C. A foreground command is safe: capture runs one and reads its first output line from a file.
SCRATCH=''
for ((i = 0; i < 100; i++)); do
  SCRATCH="${TMPDIR:-/tmp}/run_graph.$$.$RANDOM"
  mkdir -m 700 "$SCRATCH" 2>/dev/null && break  # fails on an existing name: no one else's folder is used
  SCRATCH=''
done
[ -n "$SCRATCH" ] || die "cannot create a scratch folder under ${TMPDIR:-/tmp}"
trap 'rm -rf "$SCRATCH"' EXIT

capture() {  # capture VAR CMD [ARGS...]: VAR = the first line CMD prints; returns CMD's exit status
  local __rc=0
  "${@:2}" >"$SCRATCH/capture" || __rc=$?
  IFS= read -r "$1" <"$SCRATCH/capture" || true  # no newline at the end, or no output: still assigned
  return "$__rc"
}

abs_dir() {  # abs_dir VAR DIR: VAR = DIR as an absolute (logical) path, as `cd DIR && pwd` prints it
  local __here="$PWD"
  CDPATH='' cd -- "$2" 2>/dev/null || return 1
  printf -v "$1" '%s' "$PWD"
  cd -- "$__here" || die "cannot return to $__here"
}

SCRIPT_DIR="${BASH_SOURCE[0]%/*}"
[ "$SCRIPT_DIR" != "${BASH_SOURCE[0]}" ] || SCRIPT_DIR=.
abs_dir ROOT "${SCRIPT_DIR:-/}/.." || die "cannot find the repository above $SCRIPT_DIR"
VENV_BIN="$ROOT/.venv/bin"

SCENE=tabletop TIER=1 SEED=0 POLICY=avplug TARGET=a19_bulb OUT='' PARAMS='' MODE=auto SIM_TIME=false
SENSING=ideal ARM=floating
TIMEOUT_S=120 GRACE_S=5 BAG=1 REPORT=1 RESPAWN=0 LIVE=0 LIVE_PORT=8765

while [ $# -gt 0 ]; do
  case "$1" in
    --scene) SCENE="${2:-}"; shift 2 || die "--scene needs a value" ;;
    --tier) TIER="${2:-}"; shift 2 || die "--tier needs a value" ;;
    --seed) SEED="${2:-}"; shift 2 || die "--seed needs a value" ;;
    --policy) POLICY="${2:-}"; shift 2 || die "--policy needs a value" ;;
    --target) TARGET="${2:-}"; shift 2 || die "--target needs a value" ;;
    --use-sim-time) SIM_TIME=true; shift ;;
    --sensing) SENSING="${2:-}"; shift 2 || die "--sensing needs a value" ;;
    --arm) ARM="${2:-}"; shift 2 || die "--arm needs a value" ;;
    --out) OUT="${2:-}"; shift 2 || die "--out needs a value" ;;
    --params) PARAMS="${2:-}"; shift 2 || die "--params needs a value" ;;
    --timeout) TIMEOUT_S="${2:-}"; shift 2 || die "--timeout needs a value" ;;
    --grace) GRACE_S="${2:-}"; shift 2 || die "--grace needs a value" ;;
    --mode) MODE="${2:-}"; shift 2 || die "--mode needs a value" ;;
    --no-bag) BAG=0; shift ;;
    --no-report) REPORT=0; shift ;;
    --respawn) RESPAWN=1; shift ;;
    --live) LIVE=1; shift ;;
    --live-port) LIVE_PORT="${2:-}"; shift 2 || die "--live-port needs a value" ;;
    -h|--help) awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "${BASH_SOURCE[0]}"; exit 0 ;;
    *) die "unknown argument '$1' (see --help)" ;;
  esac
done
case "$SCENE" in tabletop|counter) ;; *) die "--scene must be tabletop or counter, got '$SCENE'" ;; esac
case "$TIER" in 1|2|3) ;; *) die "--tier must be 1, 2 or 3, got '$TIER'" ;; esac
[[ "$SEED" =~ ^[0-9]+$ ]] || die "--seed must be a non-negative integer, got '$SEED'"
case "$POLICY" in avplug|gridsearch|random|nbv) ;; *) die "--policy must be avplug, gridsearch, random or nbv, got '$POLICY'" ;; esac
case "$TARGET" in a19_bulb|mug|cracker_box|mustard_bottle) ;; *) die "--target must be a19_bulb, mug, cracker_box or mustard_bottle, got '$TARGET'" ;; esac
case "$SENSING" in ideal|realistic) ;; *) die "--sensing must be ideal or realistic, got '$SENSING'" ;; esac
case "$ARM" in floating|fetch) ;; *) die "--arm must be floating or fetch, got '$ARM'" ;; esac
[[ "$TIMEOUT_S" =~ ^[0-9]+$ ]] && [ "$TIMEOUT_S" -gt 0 ] || die "--timeout must be a positive integer (s), got '$TIMEOUT_S'"
[[ "$GRACE_S" =~ ^[0-9]+$ ]] || die "--grace must be a non-negative integer (s), got '$GRACE_S'"
case "$MODE" in auto|venv|ros2) ;; *) die "--mode must be auto, venv or ros2, got '$MODE'" ;; esac
[[ "$LIVE_PORT" =~ ^[0-9]+$ ]] && [ "$LIVE_PORT" -ge 1 ] && [ "$LIVE_PORT" -le 65535 ] \
  || die "--live-port must be a port number (1-65535), got '$LIVE_PORT'"

# --- how to run a node: the venv's console scripts, or `ros2 run` on a real install -------------------------------
have_workspace() { command -v ros2 >/dev/null 2>&1 && ros2 pkg prefix avplug_nodes >/dev/null 2>&1 \
                   && ros2 pkg prefix sim_bridge >/dev/null 2>&1; }
if [ "$MODE" = auto ]; then
  if have_workspace; then MODE=ros2; elif [ -x "$VENV_BIN/python" ]; then MODE=venv
  elif command -v ros2 >/dev/null 2>&1; then
    die "ROS 2 is sourced but the avplug packages are not: source ros_ws/install/setup.bash (after colcon build), or run make demo for the .venv"
  else die "neither .venv ($VENV_BIN) nor a sourced ROS 2 workspace: run make demo, or colcon build and source ros_ws/install/setup.bash"; fi
fi
if [ "$MODE" = ros2 ]; then
  command -v ros2 >/dev/null 2>&1 || die "--mode ros2: no ros2 on PATH (source /opt/ros/jazzy/setup.bash and ros_ws/install/setup.bash)"
  have_workspace || die "--mode ros2: ROS 2 is sourced but the avplug packages are not: source ros_ws/install/setup.bash (after colcon build)"
  capture PY command -v python3 || die "--mode ros2: no python3 on PATH"
  capture NODES_PREFIX ros2 pkg prefix avplug_nodes || die "--mode ros2: ros2 pkg prefix avplug_nodes failed"
  [ -n "$PARAMS" ] || PARAMS="$NODES_PREFIX/share/avplug_nodes/config/avplug.yaml"
  # what `ros2 run avplug_nodes avplug_live` would run (ros2run looks in <prefix>/lib/<package>)
  LIVE_EXE="$NODES_PREFIX/lib/avplug_nodes/avplug_live"
else
  [ -x "$VENV_BIN/python" ] || die "--mode venv: $VENV_BIN/python not found (run make demo or bash scripts/bootstrap.sh)"
  PY="$VENV_BIN/python"
  [ -n "$PARAMS" ] || PARAMS="$ROOT/avplug_nodes/avplug_nodes/config/avplug.yaml"
  LIVE_EXE="$VENV_BIN/avplug_live"
fi
[ -f "$PARAMS" ] || die "params file not found: $PARAMS"
SENSOR_GRASP_P=()  # the grasp planner's settings for the realistic sensor: one place, a module that imports nothing
if [ "$SENSING" = realistic ]; then
  capture SENSOR_GRASP_TEXT "$PY" -c 'from avplug_msgs_py.sensor_spec import NOISY_SENSOR_GRASP_PARAMS as p
print(" ".join(f"-p {k}:={v}" for k, v in p.items()))' ||
    die "--sensing realistic: avplug_msgs_py.sensor_spec is not importable with $PY"
  read -ra SENSOR_GRASP_P <<< "$SENSOR_GRASP_TEXT"
fi
[ "$LIVE" = 0 ] || [ -x "$LIVE_EXE" ] || die "--live: the live view executable avplug_live is not installed ($LIVE_EXE not found)"

exe_argv() {  # exe_argv PKG EXE [ARGS...] -> ARGV (the executable of a package, either mode)
  local pkg="$1" exe="$2"; shift 2
  if [ "$MODE" = ros2 ]; then ARGV=(ros2 run "$pkg" "$exe" "$@"); else ARGV=("$VENV_BIN/$exe" "$@"); fi
}

printf -v STAMP '%(%Y%m%d-%H%M%S)T' -1
[ -n "$OUT" ] || OUT="$ROOT/demo_out/$STAMP-$SCENE-t$TIER-s$SEED-$POLICY"
mkdir -p "$OUT/logs" || die "cannot create output folder $OUT"
abs_dir OUT "$OUT" || die "cannot enter output folder $OUT"
RESULT="$OUT/result.json"
BAG_DIR="$OUT/bag"
REPORT_PATH=''
rm -f "$RESULT"

# --- DDS isolation --------------------------------------------------------------------------------------------
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
# camera-sized messages through a large shared-memory segment instead of lossy UDP fragments (see the file)
if [ -z "${FASTRTPS_DEFAULT_PROFILES_FILE:-}" ]; then
  if [ "$MODE" = ros2 ]; then
    capture MSGS_PREFIX ros2 pkg prefix avplug_msgs_py 2>/dev/null
    PROFILE="$MSGS_PREFIX/share/avplug_msgs_py/config/fastdds_large_data.xml"
    # an install from before the profile was installed under share/: the copy inside the Python package
    [ -f "$PROFILE" ] || capture PROFILE "$PY" -c 'from avplug_msgs_py import FASTDDS_PROFILES_FILE as f; print(f)' 2>/dev/null
  else PROFILE="$ROOT/avplug_msgs_py/avplug_msgs_py/config/fastdds_large_data.xml"; fi
  if [ -n "$PROFILE" ] && [ -f "$PROFILE" ]; then export FASTRTPS_DEFAULT_PROFILES_FILE="$PROFILE"
  else echo "run_graph.sh: warning: Fast DDS profile fastdds_large_data.xml not found; camera messages go as UDP fragments" >&2; fi
fi
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
export PYTHONUNBUFFERED=1
export NUMBA_CACHE_DIR="${NUMBA_CACHE_DIR:-$ROOT/.numba_cache}"
export PYTHONFAULTHANDLER="${PYTHONFAULTHANDLER:-1}"  # a crash or the SIGABRT of a child that would not stop: stacks
DOMAIN_HOLDER_PID=''
if [ -z "${ROS_DOMAIN_ID:-}" ]; then
  # a holder process keeps the domain reserved (a bound port per id) for as long as the graph runs
  DOMAIN_FILE="$OUT/.domain_id"
  rm -f "$DOMAIN_FILE"
  "$PY" -c '
import os, random, signal, sys
signal.signal(signal.SIGINT, signal.SIG_IGN)  # the launcher stops it (SIGTERM), after the graph
signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))
from domain_coordinator import domain_id
start = random.Random(os.getpid()).randrange(100)
class Sel:
    def __init__(self): self.v = start
    def __call__(self):
        self.v += 1
        return self.v % 100 + 1
with domain_id(Sel()) as d:
    with open(sys.argv[1] + ".tmp", "w") as f:
        f.write(str(d))
    os.replace(sys.argv[1] + ".tmp", sys.argv[1])
    signal.pause()
' "$DOMAIN_FILE" </dev/null >/dev/null 2>"$OUT/logs/domain_holder.log" &
  DOMAIN_HOLDER_PID=$!
  for ((i = 0; i < 100; i++)); do [ -s "$DOMAIN_FILE" ] || [ -n "$INTERRUPTED" ] && break; sleep 0.05; done
  if [ -z "$INTERRUPTED" ]; then
    [ -s "$DOMAIN_FILE" ] || { kill "$DOMAIN_HOLDER_PID" 2>/dev/null; die "could not reserve a ROS domain id (see $OUT/logs/domain_holder.log)"; }
    read -r ROS_DOMAIN_ID <"$DOMAIN_FILE"
    export ROS_DOMAIN_ID
  fi
fi

# --- children -------------------------------------------------------------------------------------------------
declare -A PIDS=() ARGVS=() RESPAWNS=()
ORDER=()
# target: declared by sim_bridge and view_planner (the others ignore an override they do not declare)
COMMON_P=(-p "scene:=$SCENE" -p "tier:=$TIER" -p "seed:=$SEED" -p "policy:=$POLICY" -p "target:=$TARGET"
          -p "use_sim_time:=$SIM_TIME")

node_argv() {  # node_argv PKG EXE [extra --ros-args items...] -> ARGV
  local pkg="$1" exe="$2"; shift 2
  exe_argv "$pkg" "$exe" --ros-args --params-file "$PARAMS" "${COMMON_P[@]}" "$@"
}

spawn() {  # spawn NAME: (re)start a child from its recorded argv, in its own process group
  local name="$1"
  # job control while forking: the child gets its own process group and a default SIGINT (a non-interactive
  # shell's background jobs would otherwise ignore SIGINT); off again so Ctrl-C reaches this script's trap
  set -m
  eval "${ARGVS[$name]}" </dev/null >>"$OUT/logs/$name.log" 2>&1 &
  PIDS[$name]=$!
  set +m
  echo "run_graph.sh: started $name (pid ${PIDS[$name]}), log $OUT/logs/$name.log" >&2
}

start_child() {  # start_child NAME ARGV...
  local name="$1"; shift
  [ -z "$INTERRUPTED" ] || return 0
  printf -v "ARGVS[$name]" '%q ' "$@"
  RESPAWNS[$name]=0
  ORDER+=("$name")
  spawn "$name"
}

signal_group() {  # signal_group SIG PID: the child's process group (ros2 run + its node), else the child alone
  kill "-$1" -- "-$2" 2>/dev/null || kill "-$1" "$2" 2>/dev/null
}

KILLED_CHILD=''  # set when a child died by a signal (or was SIGKILLed): Fast DDS could not remove its /dev/shm files
clean_shm() {  # the shared-memory files of killed participants stay in /dev/shm (RAM) until deleted
  [ -n "$KILLED_CHILD" ] || return 0
  KILLED_CHILD=''
  "$PY" -m avplug_msgs_py.shm_clean --min-age-s 1 >&2 || echo "run_graph.sh: shm_clean failed" >&2
}

ARM_WAIT_S=20  # a node's start-up until shutdown.install: ~0.1-0.5 s; 40x for a loaded machine
group_armed() {  # group_armed PGID: a process of the child's group catches SIGTERM, i.e. avplug_nodes.shutdown.install
  # has run and a stop is handled (exit 0) from here on; before it a signal lands in the interpreter's own start-up
  # (site, .pth files), where it kills the process or raises KeyboardInterrupt: a recorder then leaves no bag
  local pid key cgt
  pgrep -g "$1" >"$SCRATCH/group" 2>/dev/null
  while read -r pid; do
    while read -r key cgt; do
      [ "$key" = SigCgt: ] || continue
      (( (16#$cgt >> 14) & 1 )) && return 0  # bit 14: signal 15, SIGTERM
      break
    done 2>/dev/null <"/proc/$pid/status"  # a process that has just exited: no file, next one
  done <"$SCRATCH/group"
  return 1
}

stop_children() {  # stop_children NAME...: SIGINT to each one's process group at once, SIGKILL after GRACE_S
  local name pid i alive unarmed
  local -a names=()
  for name in "$@"; do
    [ -n "${PIDS[$name]:-}" ] && names+=("$name")
  done
  # a supervisor defers a stop until the child can handle it (as the suite's deferred_signals does): bounded
  for ((i = 0; i < ARM_WAIT_S * 10; i++)); do
    unarmed=''
    for name in "${names[@]}"; do
      pid="${PIDS[$name]}"
      kill -0 "$pid" 2>/dev/null && ! group_armed "$pid" && { unarmed="$name"; break; }
    done
    [ -z "$unarmed" ] && break
    sleep 0.1
  done
  [ -z "$unarmed" ] || echo "run_graph.sh: $unarmed did not finish starting within ${ARM_WAIT_S} s; stopping it anyway" >&2
  for name in "${names[@]}"; do
    pid="${PIDS[$name]}"
    kill -0 "$pid" 2>/dev/null && signal_group INT "$pid"
  done
  for ((i = 0; i < GRACE_S * 10; i++)); do
    alive=0
    for name in "${names[@]}"; do kill -0 "${PIDS[$name]}" 2>/dev/null && alive=1; done
    [ "$alive" = 0 ] && break
    sleep 0.1
  done
  for name in "${names[@]}"; do
    pid="${PIDS[$name]}"
    if kill -0 "$pid" 2>/dev/null; then
      # SIGABRT first: Python's faulthandler (PYTHONFAULTHANDLER, set below) writes every thread's stack to the
      # child's log, also when a C call holds the GIL, so a node that would not stop says where it was
      echo "run_graph.sh: $name (pid $pid) ignored SIGINT for ${GRACE_S} s; SIGABRT (stacks in its log), SIGKILL" >&2
      signal_group ABRT "$pid"
      sleep 1
      signal_group KILL "$pid"
      KILLED_CHILD=1
    fi
    wait "$pid" 2>/dev/null
    unset "PIDS[$name]"
  done
  clean_shm
}

stop_all() {  # every child at once (the executive has finished: the recorder has the whole episode)
  stop_children "${ORDER[@]}"
  if [ -n "$DOMAIN_HOLDER_PID" ]; then kill -TERM "$DOMAIN_HOLDER_PID" 2>/dev/null; wait "$DOMAIN_HOLDER_PID" 2>/dev/null; DOMAIN_HOLDER_PID=''; fi
}

final_json() {  # final_json EXIT_CODE FAILURE_OVERRIDE: the CONTRACT line, last on stdout
  "$PY" - "$RESULT" "$SCENE" "$TIER" "$SEED" "$POLICY" "$BAG_PATH_OUT" "$REPORT_PATH" "$2" "$TARGET" "$SENSING" \
    "$ARM" <<'EOF'
import json, sys
path, scene, tier, seed, policy, bag, report, failure, target, sensing, arm = sys.argv[1:12]
try:
    with open(path) as f:
        r = json.load(f)
except (OSError, ValueError):
    r = {}
found = bool(r.get('grasp_found', r.get('success', False)))
out = {'success': bool(r.get('success', False)) and not failure, 'grasp_found': found and not failure,
       'steps': int(r.get('steps', 0)), 'distance_m': round(float(r.get('distance_m', 0.0)), 4),
       'plan_ms_median': None if r.get('plan_ms_median') is None else round(float(r['plan_ms_median']), 2),
       'scene': scene, 'tier': int(tier), 'seed': int(seed), 'policy': policy, 'target': target,
       'sensing': sensing, 'arm': arm,
       'bag': bag or None, 'report': report or None}
reason = failure or r.get('failure') or (None if r else 'no result from arm_executive')
if reason:
    out['failure'] = reason
print(json.dumps(out))
EOF
}

BAG_PATH_OUT=''
T0=$SECONDS
echo "run_graph.sh: scene=$SCENE tier=$TIER seed=$SEED policy=$POLICY sensing=$SENSING arm=$ARM mode=$MODE ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-}" \
     "RMW_IMPLEMENTATION=$RMW_IMPLEMENTATION FASTRTPS_DEFAULT_PROFILES_FILE=${FASTRTPS_DEFAULT_PROFILES_FILE:-} out=$OUT" >&2

start_node() {  # start_node PKG EXE
  node_argv "$1" "$2"
  start_child "$2" "${ARGV[@]}"
}
node_argv sim_bridge sim_bridge -p "sensing:=$SENSING" -p "arm_mode:=$ARM"
start_child sim_bridge "${ARGV[@]}"
start_node avplug_nodes octree_mapper
start_node avplug_nodes target_detector
GRASP_P=(-p "workcell:=$SCENE")  # the robot knows its fixed surroundings
GRASP_P+=("${SENSOR_GRASP_P[@]}")  # and, with the realistic sensor, that sensor's settings
node_argv avplug_nodes suction_grasp_planner "${GRASP_P[@]}"
start_child suction_grasp_planner "${ARGV[@]}"
# the view planner's graspability gain judges the seen surface by the grasp planner's tests: the same sensor
node_argv avplug_nodes view_planner "${SENSOR_GRASP_P[@]}"
start_child view_planner "${ARGV[@]}"
if [ "$LIVE" = 1 ]; then  # the live view: started before the executive, so it sees the whole episode
  node_argv avplug_nodes avplug_live -p "port:=$LIVE_PORT"
  start_child avplug_live "${ARGV[@]}"
fi
if [ "$BAG" = 1 ] && [ -z "$INTERRUPTED" ]; then
  rm -rf "$BAG_DIR"
  exe_argv avplug_nodes avplug-bag record --out "$BAG_DIR" --ros-args -p "use_sim_time:=$SIM_TIME"
  start_child bag_record "${ARGV[@]}"
  BAG_PATH_OUT="$BAG_DIR"
  # the executive starts once the recorder hears the camera (avplug_msgs_py.names, CONTRACT.md): a slow recorder
  # (the machine loaded, sim_bridge the last to advertise) otherwise missed an episode's first frames on sim time
  RECORDER_WAIT_S=90
  capture CAMERA_TOPICS "$PY" -c 'from avplug_msgs_py import names as n
print(n.COLOR_IMAGE_TOPIC, n.DEPTH_IMAGE_TOPIC, n.DEPTH_CAMERA_INFO_TOPIC, n.CAMERA_POSE_TOPIC)' 2>/dev/null ||
    echo "run_graph.sh: avplug_msgs_py.names not importable; not waiting for the recorder" >&2
  for ((i = 0; i < RECORDER_WAIT_S * 10; i++)); do
    [ -z "$INTERRUPTED" ] && [ -n "$CAMERA_TOPICS" ] && [ -n "${PIDS[bag_record]:-}" ] &&
      kill -0 "${PIDS[bag_record]}" 2>/dev/null || break
    missing=0
    for topic in $CAMERA_TOPICS; do
      grep -q "matched $topic\$" "$OUT/logs/bag_record.log" 2>/dev/null || { missing=1; break; }
    done
    [ "$missing" = 0 ] && break
    sleep 0.1
  done
  [ "${missing:-0}" = 0 ] || [ -n "$INTERRUPTED" ] || echo "run_graph.sh: the recorder did not hear the camera within ${RECORDER_WAIT_S} s; starting the episode anyway" >&2
fi
node_argv avplug_nodes arm_executive -p "result_path:=$RESULT"
start_child arm_executive "${ARGV[@]}"

# --- wait for the executive (bounded); a node that dies is respawned (--respawn) or ends the episode -------------
EXIT_CODE=''
FAILURE=''
while [ -z "$INTERRUPTED" ]; do
  for name in "${ORDER[@]}"; do
    pid="${PIDS[$name]:-}"
    [ -n "$pid" ] && ! kill -0 "$pid" 2>/dev/null || continue
    wait "$pid"; code=$?
    unset "PIDS[$name]"
    if [ "$code" -ge 128 ]; then KILLED_CHILD=1; clean_shm; fi  # killed by a signal: remove what it left in /dev/shm
    if [ "$name" = arm_executive ] && [ -s "$RESULT" ]; then EXIT_CODE=$code; break 2; fi  # the episode is over
    echo "run_graph.sh: $name (pid $pid) exited with code $code; see $OUT/logs/$name.log" >&2
    if [ "$name" = bag_record ]; then BAG_PATH_OUT=''; continue; fi  # no bag, but the episode goes on
    if [ "$name" = avplug_live ] && [ "$RESPAWN" = 0 ]; then continue; fi  # no live view, the episode goes on
    if [ "$RESPAWN" = 1 ]; then
      RESPAWNS[$name]=$((RESPAWNS[$name] + 1))
      echo "run_graph.sh: respawning $name (respawn ${RESPAWNS[$name]})" >&2
      spawn "$name"
    else
      FAILURE="$name exited with code $code mid-episode (use --respawn to restart it)"; EXIT_CODE=1; break 2
    fi
  done
  if [ $((SECONDS - T0)) -ge "$TIMEOUT_S" ]; then FAILURE="graph timeout after ${TIMEOUT_S} s"; EXIT_CODE=124; break; fi
  sleep 0.2
done
if [ -n "$INTERRUPTED" ]; then FAILURE="interrupted by SIG$INTERRUPTED"; EXIT_CODE=0; fi

stop_all
if [ -n "$BAG_PATH_OUT" ] && [ ! -d "$BAG_PATH_OUT" ]; then BAG_PATH_OUT=''; fi
if [ "$REPORT" = 1 ] && [ -n "$BAG_PATH_OUT" ] && [ -z "$INTERRUPTED" ]; then
  exe_argv avplug_nodes avplug-report "$BAG_PATH_OUT" --out "$OUT/report.html"
  if "${ARGV[@]}" >"$OUT/logs/report.log" 2>&1 && [ -f "$OUT/report.html" ]; then
    REPORT_PATH="$OUT/report.html"
  else
    echo "run_graph.sh: avplug-report failed, see $OUT/logs/report.log" >&2
  fi
fi
[ -n "$INTERRUPTED" ] && FAILURE="interrupted by SIG$INTERRUPTED" && EXIT_CODE=0
echo "run_graph.sh: finished in $((SECONDS - T0)) s, exit code $EXIT_CODE, logs in $OUT/logs" >&2
final_json "$EXIT_CODE" "$FAILURE"
exit "$EXIT_CODE"
