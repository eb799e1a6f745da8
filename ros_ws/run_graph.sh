#!/usr/bin/env bash
# AVPLUG graph launcher (`make demo`): sim_bridge + the five nodes, each its own process, one YAML of parameters,
# a log file per node, one episode run by arm_executive, a clean stop, the result JSON as the LAST stdout line.
#
# usage: ros_ws/run_graph.sh [--scene tabletop|counter] [--tier 1|2|3] [--seed N] [--policy avplug|gridsearch]
#                            [--out DIR] [--params FILE] [--timeout S] [--grace S] [--no-bag] [--no-report]
#
# Nodes run as `ros2 run <pkg> <exe> --ros-args --params-file <yaml> -p ...` when `ros2` is on PATH (a real Jazzy
# install), else as the same console scripts from .venv/bin. DDS traffic is isolated: ROS_DOMAIN_ID from the
# environment, else a free one reserved (domain_coordinator) for the graph's lifetime; discovery LOCALHOST.
# Ctrl-C / SIGTERM: every child is stopped by PID (SIGINT, SIGKILL after --grace seconds). Exit code: the executive's
# (0 success, 1 episode failure, 2 could not start), 2 for bad arguments, 124 on --timeout, 130 when interrupted.
set -u

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV_BIN="$ROOT/.venv/bin"
PY="$VENV_BIN/python"
[ -x "$PY" ] || PY="$(command -v python3)"

SCENE=tabletop TIER=1 SEED=0 POLICY=avplug OUT='' PARAMS="$ROOT/avplug_nodes/avplug_nodes/config/avplug.yaml"
TIMEOUT_S=120 GRACE_S=5 BAG=1 REPORT=1

die() { echo "run_graph.sh: $*" >&2; exit 2; }
while [ $# -gt 0 ]; do
  case "$1" in
    --scene) SCENE="${2:-}"; shift 2 || die "--scene needs a value" ;;
    --tier) TIER="${2:-}"; shift 2 || die "--tier needs a value" ;;
    --seed) SEED="${2:-}"; shift 2 || die "--seed needs a value" ;;
    --policy) POLICY="${2:-}"; shift 2 || die "--policy needs a value" ;;
    --out) OUT="${2:-}"; shift 2 || die "--out needs a value" ;;
    --params) PARAMS="${2:-}"; shift 2 || die "--params needs a value" ;;
    --timeout) TIMEOUT_S="${2:-}"; shift 2 || die "--timeout needs a value" ;;
    --grace) GRACE_S="${2:-}"; shift 2 || die "--grace needs a value" ;;
    --no-bag) BAG=0; shift ;;
    --no-report) REPORT=0; shift ;;
    -h|--help) sed -n '2,15p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) die "unknown argument '$1' (see --help)" ;;
  esac
done
case "$SCENE" in tabletop|counter) ;; *) die "--scene must be tabletop or counter, got '$SCENE'" ;; esac
case "$TIER" in 1|2|3) ;; *) die "--tier must be 1, 2 or 3, got '$TIER'" ;; esac
[[ "$SEED" =~ ^[0-9]+$ ]] || die "--seed must be a non-negative integer, got '$SEED'"
case "$POLICY" in avplug|gridsearch) ;; *) die "--policy must be avplug or gridsearch, got '$POLICY'" ;; esac
[[ "$TIMEOUT_S" =~ ^[0-9]+$ ]] && [ "$TIMEOUT_S" -gt 0 ] || die "--timeout must be a positive integer (s), got '$TIMEOUT_S'"
[[ "$GRACE_S" =~ ^[0-9]+$ ]] || die "--grace must be a non-negative integer (s), got '$GRACE_S'"
[ -f "$PARAMS" ] || die "params file not found: $PARAMS"

[ -n "$OUT" ] || OUT="$ROOT/demo_out/$(date +%Y%m%d-%H%M%S)-$SCENE-t$TIER-s$SEED-$POLICY"
mkdir -p "$OUT/logs" || die "cannot create output folder $OUT"
OUT="$(cd "$OUT" && pwd)"
RESULT="$OUT/result.json"
BAG_DIR="$OUT/bag"
REPORT_PATH=''
rm -f "$RESULT"

# --- DDS isolation --------------------------------------------------------------------------------------------
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
# camera-sized messages through a large shared-memory segment instead of lossy UDP fragments (see the file)
export FASTRTPS_DEFAULT_PROFILES_FILE="${FASTRTPS_DEFAULT_PROFILES_FILE:-$ROOT/avplug_msgs_py/avplug_msgs_py/config/fastdds_large_data.xml}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
export PYTHONUNBUFFERED=1
export NUMBA_CACHE_DIR="${NUMBA_CACHE_DIR:-$ROOT/.numba_cache}"
DOMAIN_HOLDER_PID=''
if [ -z "${ROS_DOMAIN_ID:-}" ]; then
  # a holder process keeps the domain reserved (a bound port per id) for as long as the graph runs
  DOMAIN_FILE="$OUT/.domain_id"
  rm -f "$DOMAIN_FILE"
  "$PY" -c '
import os, random, signal, sys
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
    signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))
    signal.pause()
' "$DOMAIN_FILE" </dev/null >/dev/null 2>"$OUT/logs/domain_holder.log" &
  DOMAIN_HOLDER_PID=$!
  for _ in $(seq 1 100); do [ -s "$DOMAIN_FILE" ] && break; sleep 0.05; done
  [ -s "$DOMAIN_FILE" ] || { kill "$DOMAIN_HOLDER_PID" 2>/dev/null; die "could not reserve a ROS domain id (see $OUT/logs/domain_holder.log)"; }
  export ROS_DOMAIN_ID="$(cat "$DOMAIN_FILE")"
fi

# --- children -------------------------------------------------------------------------------------------------
declare -A PIDS=()
ORDER=()
USE_ROS2=0
command -v ros2 >/dev/null 2>&1 && USE_ROS2=1
COMMON_P=(-p "scene:=$SCENE" -p "tier:=$TIER" -p "seed:=$SEED" -p "policy:=$POLICY")

node_argv() {  # node_argv PKG EXE [extra --ros-args items...] -> ARGV
  local pkg="$1" exe="$2"; shift 2
  if [ "$USE_ROS2" = 1 ]; then ARGV=(ros2 run "$pkg" "$exe"); else ARGV=("$VENV_BIN/$exe"); fi
  ARGV+=(--ros-args --params-file "$PARAMS" "${COMMON_P[@]}" "$@")
}

start_child() {  # start_child NAME ARGV...
  local name="$1"; shift
  # job control while forking: the child gets its own process group and a default SIGINT (a non-interactive
  # shell's background jobs would otherwise ignore SIGINT); off again so Ctrl-C reaches this script's trap
  set -m
  "$@" </dev/null >>"$OUT/logs/$name.log" 2>&1 &
  PIDS[$name]=$!
  set +m
  ORDER+=("$name")
  echo "run_graph.sh: started $name (pid ${PIDS[$name]}), log $OUT/logs/$name.log" >&2
}

stop_pid() {  # stop_pid NAME: SIGINT, SIGKILL after GRACE_S
  local name="$1" pid="${PIDS[$1]:-}"
  [ -n "$pid" ] || return 0
  if kill -0 "$pid" 2>/dev/null; then
    kill -INT "$pid" 2>/dev/null
    local i
    for ((i = 0; i < GRACE_S * 10; i++)); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    if kill -0 "$pid" 2>/dev/null; then
      echo "run_graph.sh: $name (pid $pid) ignored SIGINT for ${GRACE_S} s; SIGKILL" >&2
      kill -KILL -- "-$pid" 2>/dev/null || kill -KILL "$pid" 2>/dev/null
    fi
  fi
  wait "$pid" 2>/dev/null
  unset "PIDS[$name]"
}

stop_all() {  # the recorder first (so it closes the bag cleanly), then the nodes, newest first
  local i
  [ -n "${PIDS[bag_record]:-}" ] && stop_pid bag_record
  for ((i = ${#ORDER[@]} - 1; i >= 0; i--)); do stop_pid "${ORDER[$i]}"; done
  if [ -n "$DOMAIN_HOLDER_PID" ]; then kill -TERM "$DOMAIN_HOLDER_PID" 2>/dev/null; wait "$DOMAIN_HOLDER_PID" 2>/dev/null; DOMAIN_HOLDER_PID=''; fi
}

final_json() {  # final_json EXIT_CODE FAILURE_OVERRIDE: the CONTRACT line, last on stdout
  "$PY" - "$RESULT" "$SCENE" "$TIER" "$SEED" "$POLICY" "$BAG_PATH_OUT" "$REPORT_PATH" "$2" <<'EOF'
import json, sys
path, scene, tier, seed, policy, bag, report, failure = sys.argv[1:9]
try:
    with open(path) as f:
        r = json.load(f)
except (OSError, ValueError):
    r = {}
out = {'success': bool(r.get('success', False)) and not failure, 'steps': int(r.get('steps', 0)),
       'distance_m': round(float(r.get('distance_m', 0.0)), 4),
       'plan_ms_median': None if r.get('plan_ms_median') is None else round(float(r['plan_ms_median']), 2),
       'scene': scene, 'tier': int(tier), 'seed': int(seed), 'policy': policy,
       'bag': bag or None, 'report': report or None}
reason = failure or r.get('failure') or (None if r else 'no result from arm_executive')
if reason:
    out['failure'] = reason
print(json.dumps(out))
EOF
}

INTERRUPTED=''
on_signal() { INTERRUPTED="$1"; }
trap 'on_signal INT' INT
trap 'on_signal TERM' TERM

BAG_PATH_OUT=''
T0=$SECONDS
echo "run_graph.sh: scene=$SCENE tier=$TIER seed=$SEED policy=$POLICY ROS_DOMAIN_ID=$ROS_DOMAIN_ID out=$OUT" >&2

start_node() {  # start_node PKG EXE
  node_argv "$1" "$2"
  start_child "$2" "${ARGV[@]}"
}
start_node sim_bridge sim_bridge
start_node avplug_nodes octree_mapper
start_node avplug_nodes target_detector
start_node avplug_nodes suction_grasp_planner
start_node avplug_nodes view_planner
if [ "$BAG" = 1 ] && [ -x "$VENV_BIN/avplug-bag" ] && [ -f "$ROOT/avplug_nodes/avplug_nodes/tools/bag.py" ]; then
  rm -rf "$BAG_DIR"
  start_child bag_record "$VENV_BIN/avplug-bag" record --out "$BAG_DIR"
  BAG_PATH_OUT="$BAG_DIR"
fi
node_argv avplug_nodes arm_executive -p "result_path:=$RESULT"
start_child arm_executive "${ARGV[@]}"
EXEC_PID="${PIDS[arm_executive]}"

# --- wait for the executive (bounded); a node that dies is only reported (the executive rides through or fails) --
EXIT_CODE=''
FAILURE=''
declare -A REPORTED_DEAD=()
while :; do
  for name in "${ORDER[@]}"; do  # a node that died is reported once (the executive rides through or fails)
    pid="${PIDS[$name]:-}"
    if [ -n "$pid" ] && [ "$name" != arm_executive ] && [ -z "${REPORTED_DEAD[$name]:-}" ] && ! kill -0 "$pid" 2>/dev/null; then
      REPORTED_DEAD[$name]=1
      echo "run_graph.sh: $name (pid $pid) exited early; see $OUT/logs/$name.log" >&2
    fi
  done
  if ! kill -0 "$EXEC_PID" 2>/dev/null; then
    wait "$EXEC_PID"; EXIT_CODE=$?; unset "PIDS[arm_executive]"; break
  fi
  if [ -n "$INTERRUPTED" ]; then FAILURE="interrupted by SIG$INTERRUPTED"; EXIT_CODE=130; break; fi
  if [ $((SECONDS - T0)) -ge "$TIMEOUT_S" ]; then FAILURE="graph timeout after ${TIMEOUT_S} s"; EXIT_CODE=124; break; fi
  sleep 0.2
done

stop_all
if [ -n "$BAG_PATH_OUT" ] && [ ! -d "$BAG_PATH_OUT" ]; then BAG_PATH_OUT=''; fi
if [ "$REPORT" = 1 ] && [ -n "$BAG_PATH_OUT" ] && [ -z "$INTERRUPTED" ] && [ -x "$VENV_BIN/avplug-report" ] \
   && [ -f "$ROOT/avplug_nodes/avplug_nodes/tools/report.py" ]; then
  if "$VENV_BIN/avplug-report" "$BAG_PATH_OUT" --out "$OUT/report.html" >"$OUT/logs/report.log" 2>&1 \
     && [ -f "$OUT/report.html" ]; then
    REPORT_PATH="$OUT/report.html"
  else
    echo "run_graph.sh: avplug-report failed, see $OUT/logs/report.log" >&2
  fi
fi
echo "run_graph.sh: finished in $((SECONDS - T0)) s, exit code $EXIT_CODE, logs in $OUT/logs" >&2
final_json "$EXIT_CODE" "$FAILURE"
exit "$EXIT_CODE"
