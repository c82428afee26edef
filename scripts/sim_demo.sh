#!/usr/bin/env bash
# The sim-in-the-loop demo (no ros2 launch): the simulator node, one policy node per robot and
# the team monitor, on a private ROS domain, faster than real time on simulated time.
#
#   bash scripts/sim_demo.sh [--scenario NAME|PATH] [--model PATH] [--rtf X] [--out DIR]
#                            [--wall-timeout S] [--domain ID] [--guide] [--seed S]
#                            [--free-running] [--robots N] [--connectivity pairwise|mst]

# Defaults: narrow_passageway, models/mrnav_policy.onnx, real-time factor 3, out/sim_demo,
# 300 s, seed 0. The headings are the batched evaluator's for --seed (mrnav-eval --scenes NAME
# --seed S draws the same). The simulator runs in lockstep with the policy ticks (time waits
# for every robot's command, so a slow or loaded machine cannot change the outcome; the
# real-time factor is a cap); --free-running lets time run at the real-time factor instead. --guide also starts the guide-point node (map = the scenario) and points the policy
# nodes at its /team/guide instead of /team/goal (not the paper's learned method alone).
# --robots N (2-6, default 3) runs a team robot1..robotN: the named scenes' starts for N
# (config/scenarios: team_starts), a team spec of N robots written to <out>/team.yaml and
# given to every node (team_config, team); --connectivity picks its rule (default: pairwise,
# the paper's, for N <= 3; mst, the connected communication graph, for N >= 4).
# Prints progress; on success prints the paths of the result JSON and trajectory PNG. The
# last line puts the episode's outcome, efficiency and connectivity beside the batched
# evaluator's on the same scene and headings and over heading seeds 0-19.
# Exit codes: 0 success; 1 collision or timeout; 2 bad arguments / no model; 3 the simulator
# never delivered ground truth; 4 a node died; 124 wall-clock timeout; 130/143 interrupted.
# Ctrl-C (or SIGTERM) stops every node it started. Node logs: <out>/logs/.
#
# Runs in the current Python environment (`python`, or $MRNAV_PY): scripts/demo.sh sets up
# .venv first. The domain is leased with a lock file (shared with the test suite), so two
# demos or test runs on one machine never see each other; discovery stays on localhost.
set -uo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.." || exit 2

PY="${MRNAV_PY:-python}"
scenario="narrow_passageway"
model="models/mrnav_policy.onnx"
rtf="3.0"
out="out/sim_demo"
wall_timeout="300"
domain=""
guide=0
seed="0"
lockstep="true"
robots="3"
connectivity=""

usage() { sed -n '2,/^[^#]/{/^#/p}' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }
say() { printf '[demo] %s\n' "$*"; }

while [[ $# -gt 0 ]]; do
    case "$1" in
        --scenario) scenario="${2:?--scenario needs a value}"; shift 2 ;;
        --model) model="${2:?--model needs a value}"; shift 2 ;;
        --rtf) rtf="${2:?--rtf needs a value}"; shift 2 ;;
        --out) out="${2:?--out needs a value}"; shift 2 ;;
        --wall-timeout) wall_timeout="${2:?--wall-timeout needs a value}"; shift 2 ;;
        --domain) domain="${2:?--domain needs a value}"; shift 2 ;;
        --guide) guide=1; shift ;;
        --seed) seed="${2:?--seed needs a value}"; shift 2 ;;
        --free-running) lockstep="false"; shift ;;
        --robots) robots="${2:?--robots needs a value}"; shift 2 ;;
        --connectivity) connectivity="${2:?--connectivity needs a value}"; shift 2 ;;
        -h|--help) usage; exit 0 ;;
        *) say "unknown argument: $1"; usage >&2; exit 2 ;;
    esac
done

if ! command -v "$PY" >/dev/null 2>&1 || ! "$PY" -c 'import rclpy, onnxruntime, mrnav_ros' \
        >/dev/null 2>&1; then
    say "$PY cannot import rclpy, onnxruntime and mrnav_ros: run scripts/demo.sh (it sets up"
    say ".venv), or set MRNAV_PY to a Python that has requirements/sim.txt and this package"
    exit 2
fi
if [[ ! -f "$model" ]]; then
    say "no trained policy at $model (and its .json sidecar next to it)."
    say "Train and export one (mrnav-train, then mrnav-export into models/), or pass --model."
    exit 2
fi
if [[ ! -f "${model%.onnx}.json" ]]; then
    say "the model $model has no sidecar ${model%.onnx}.json next to it (export with mrnav-export)"
    exit 2
fi

# A private ROS domain: an exclusive lock in the lock folder the tests use too.
lockdir="${TMPDIR:-/tmp}/mrnav_ros_domains"
mkdir -p "$lockdir"
if [[ -z "$domain" ]]; then
    start=$(( $$ % 100 ))
    for k in $(seq 0 99); do
        d=$(( (start + k) % 100 + 1 ))
        [[ "$d" == "${ROS_DOMAIN_ID:-}" ]] && continue
        exec {lockfd}>"$lockdir/$d.lock" || continue
        if flock -n "$lockfd"; then domain="$d"; break; fi
        exec {lockfd}>&-
    done
    if [[ -z "$domain" ]]; then say "no free ROS domain id in 1..100"; exit 2; fi
fi
export ROS_DOMAIN_ID="$domain"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
unset ROS_STATIC_PEERS
mkdir -p "$out/logs" || exit 2
export ROS_LOG_DIR="${ROS_LOG_DIR:-$out/logs/ros}"
mkdir -p "$ROS_LOG_DIR"
export PYTHONUNBUFFERED=1
if [[ ! "$seed" =~ ^[0-9]+$ ]]; then say "--seed must be a non-negative integer: $seed"; exit 2; fi
if [[ ! "$robots" =~ ^[2-6]$ ]]; then say "--robots must be a team size from 2 to 6: $robots"; exit 2; fi
if [[ -z "$connectivity" ]]; then
    if (( robots <= 3 )); then connectivity="pairwise"; else connectivity="mst"; fi
fi
if [[ "$connectivity" != pairwise && "$connectivity" != mst ]]; then
    say "--connectivity must be pairwise or mst: $connectivity"; exit 2
fi
# The team: robot1..robotN, and config/team.yaml with N robots and the rule.
team_names=()
for i in $(seq 1 "$robots"); do team_names+=("robot$i"); done
team_list="[$(IFS=,; echo "${team_names[*]}")]"
team_config="$out/team.yaml"
if ! "$PY" -c 'import sys, yaml
from mrnav_ros.core.spec import TeamSpec
spec = TeamSpec.load(n_robots=int(sys.argv[1]), connectivity=sys.argv[2])
print(yaml.safe_dump({"team": spec.to_dict()}, sort_keys=False), end="")' \
        "$robots" "$connectivity" >"$team_config"; then
    say "cannot write the team spec $team_config"; exit 2
fi
team_params=(-p "team_config:=$team_config" -p "team:=$team_list")
# The scene with the evaluator's headings for this seed (a file the simulator and monitor load).
scene_file="$out/scenario.yaml"
if ! "$PY" -m mrnav_ros.evaluation.demo_summary scenario --scenario "$scenario" --seed "$seed" \
        --team-config "$team_config" --out "$scene_file"; then
    say "cannot load the scenario $scenario"
    exit 2
fi

pids=()
names=()
cleanup() {
    local pid i alive
    trap - INT TERM EXIT
    for pid in "${pids[@]}"; do kill -TERM "$pid" 2>/dev/null; done
    for i in $(seq 1 100); do  # up to 10 s for the nodes to send zero and exit
        alive=0
        for pid in "${pids[@]}"; do kill -0 "$pid" 2>/dev/null && alive=1; done
        [[ $alive -eq 0 ]] && break
        sleep 0.1
    done
    for pid in "${pids[@]}"; do kill -KILL "$pid" 2>/dev/null; done
    wait 2>/dev/null
}
interrupted() {
    say "interrupted: stopping every node"
    cleanup
    exit "$1"
}
trap 'interrupted 130' INT
trap 'interrupted 143' TERM
trap cleanup EXIT

# start <name> <module> <args...>: a node in the background, stdout+stderr in its log.
start() {
    local name="$1" module="$2"
    shift 2
    "$PY" -m "$module" "$@" >"$out/logs/$name.log" 2>&1 &
    pids+=("$!")
    names+=("$name")
}

say "scenario $scenario (headings of seed $seed), team of $robots ($connectivity" \
    "connectivity), model $model, real-time factor $rtf" \
    "($([[ $lockstep == true ]] && echo 'lockstep' || echo 'free running')), ROS_DOMAIN_ID=$domain"
say "logs in $out/logs/"
start sim mrnav_ros.nodes.sim_node --ros-args --params-file config/sim_node.yaml \
    -p "scenario:=$scene_file" -p "real_time_factor:=$rtf" -p wait_for_monitor:=true \
    -p "seed:=$seed" -p "lockstep:=$lockstep" -p start_on_tick:=true "${team_params[@]}"
goal_topic="/team/goal"
if [[ $guide -eq 1 ]]; then
    # In lockstep it ticks with the policy nodes: one guide point per control tick (2 Hz),
    # from that tick's poses, which the policy nodes wait for.
    guide_sync=()
    [[ $lockstep == true ]] && guide_sync=(-p tick_sync:=true -p rate:=2.0)
    start guide mrnav_ros.nodes.guide_node --ros-args --params-file config/guide_node.yaml \
        -p "map:=$scenario" -p use_sim_time:=true "${guide_sync[@]}" "${team_params[@]}"
    goal_topic="/team/guide"
    say "guide points on $goal_topic (mrnav_guide, map $scenario)"
fi
# In lockstep the clock races between ticks, so a node lagging behind it could find the
# republished goal older than goal_timeout at a tick; the sim's goal is latched and fixed, so
# it never expires there (mrnav_ros.evaluation.loop.LOCKSTEP_POLICY_PARAMS, the same rule).
lockstep_params=()
[[ $lockstep == true ]] && lockstep_params=(-p goal_timeout:=0.0)
for name in "${team_names[@]}"; do
    start "$name" mrnav_ros.nodes.policy_node --ros-args -r "__ns:=/$name" \
        --params-file config/policy_node.yaml -p "robot_name:=$name" \
        -p "model_path:=$model" -p use_sim_time:=true -p "goal_topic:=$goal_topic" \
        -p "tick_sync:=$lockstep" "${lockstep_params[@]}" "${team_params[@]}"
done
result_name="$(basename "${scenario%.yaml}")"
# The monitor's progress lines (stdout) go to the terminal, its ROS log to its log file.
"$PY" -m mrnav_ros.nodes.team_monitor --ros-args --params-file config/monitor.yaml \
    -p "scenario:=$scene_file" -p "result_dir:=$out" -p "result_name:=$result_name" \
    -p use_sim_time:=true "${team_params[@]}" \
    -p "wall_timeout:=$wall_timeout" 2>"$out/logs/monitor.log" &
monitor=$!
pids+=("$monitor")
names+=("monitor")
say "started sim, robot1..$robots$([[ $guide -eq 1 ]] && echo ', guide') and the monitor; waiting for the episode to end"

rc=""
t0=$SECONDS
while kill -0 "$monitor" 2>/dev/null; do
    for k in "${!pids[@]}"; do
        pid="${pids[$k]}"
        [[ "$pid" == "$monitor" ]] && continue
        if ! kill -0 "$pid" 2>/dev/null; then
            wait "$pid"
            code=$?
            # A node a signal stopped exits 128 + its number. This also catches the Ctrl-C
            # whose trap bash cannot run (a shell started with SIGINT ignored, as a
            # background job is, cannot trap it).
            if (( code == 130 || code == 143 )); then
                say "interrupted (${names[$k]} stopped by a signal): stopping every node"
                rc=$code; break 2
            fi
            say "${names[$k]} exited early (code $code); last lines of $out/logs/${names[$k]}.log:"
            tail -n 15 "$out/logs/${names[$k]}.log" | sed 's/^/    /'
            rc=4
            break 2
        fi
    done
    if (( SECONDS - t0 > wall_timeout )); then
        say "no result after $wall_timeout s of wall time"
        rc=124
        break
    fi
    sleep 0.2
done
if [[ -z "$rc" ]]; then
    wait "$monitor"
    case "$?" in  # the monitor's codes (mrnav_ros.nodes.team_monitor.EXIT_CODES)
        0) rc=0 ;;
        10|11) rc=1 ;;
        12) rc=3 ;;
        130|143) rc=130; say "interrupted: stopping every node" ;;  # stopped before a result
        *) rc=4; say "the monitor failed; last lines of $out/logs/monitor.log:"
           tail -n 15 "$out/logs/monitor.log" | sed 's/^/    /' ;;
    esac
fi
cleanup

json="$out/$result_name.json"
png="${json%.json}.png"
case "$rc" in
    0) say "SUCCESS: the team centroid reached the goal"
       say "result: $json"
       say "figure: $png" ;;
    1) say "FAILED (collision or timeout): see $json and $png" ;;
    3) say "the simulator delivered no ground truth; see $out/logs/sim.log" ;;
    130|143) ;;  # interrupted: said above
    *) say "FAILED (exit code $rc); see $out/logs/" ;;
esac
if [[ -f "$json" && ( "$rc" == 0 || "$rc" == 1 ) ]]; then
    "$PY" -m mrnav_ros.evaluation.demo_summary summary --scenario "$scenario" --result "$json" \
        --model "$model" --seed "$seed" --team-config "$team_config" 2>"$out/logs/summary.log" \
        || say "no comparison with the batched evaluator (see $out/logs/summary.log)"
fi
exit "$rc"
