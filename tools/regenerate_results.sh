#!/bin/bash
# Regenerate the measurements quoted in docs/results/: the JSON and text files in
# docs/results/data/ and the figures in docs/results/. Each results page names the command
# behind each figure; this script runs them all (or the topics given) in that order:
#
#   tools/regenerate_results.sh [reproduction] [sensitivity] [relaxations] [iterate] [speed]
#                               [live_demo] [soak] [learned] [second_plant] [bags] [robot]
#                               [affine] [cluster_studies]
#
# About 2 hours on 2 cores for all of them (cluster_studies: 40 minutes). Run it on an
# otherwise idle machine (the speed figures need one), after `make build`. DDS stays on this machine; every loop takes a ROS
# domain of its own.
set -eo pipefail
cd "$(dirname "$0")/.."
source .venv/bin/activate
source ros_ws/install/setup.bash  # not under set -u: colcon's scripts read unset variables
set -u
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
BIN=ros_ws/install/dc_designer/lib/dc_designer
DATA=docs/results/data
FIGURES=docs/results
mkdir -p "$DATA"
topics=("$@")
[ ${#topics[@]} -eq 0 ] && topics=(reproduction relaxations iterate speed live_demo soak learned second_plant bags robot
                                affine mujoco cluster_studies)

say() { echo "[$(date +%H:%M:%S)] $*"; }

reproduction() {
    for mode in strict published soft scenario trim fixedpoint; do
        say "reproduce --mode $mode (1000 trials)"
        plot=()
        [ "$mode" = published ] && plot=(--plot "$FIGURES/figure1_published.png")
        "$BIN/reproduce" --mode "$mode" --trials 1000 --seed 0 --workers 2 --no-progress \
            --json "$DATA/reproduce_$mode.json" "${plot[@]}"
    done
    say 'published mode, 300 trials, with the gamma sweep'
    "$BIN/reproduce" --mode published --trials 300 --seed 0 --workers 2 --no-progress --sweep \
        --json "$DATA/published_300.json" --sweep-json "$DATA/published_300_sweep.json"
    sensitivity
    for departure in w-zero z1-published first-hull-dc normalise-n read-iterate nan-stable; do
        say "published mode, 300 trials, --no-$departure"
        "$BIN/reproduce" --mode published --trials 300 --seed 0 --workers 2 --no-progress \
            "--no-$departure" --json "$DATA/published_300_no_$departure.json"
    done
}

sensitivity() {  # the published robust figure against the solver's path, 400 trials a cell
    # --published-tol: the gap, feasibility and infeasibility tolerances together; 1e-6 (a
    # looser stop) with chordal decomposition on only
    local tols
    for lmi in 2x2 3x3; do
        for chordal in on off; do
            tols="1e-8 1e-9"
            if [ "$chordal" = on ]; then tols="$tols 1e-6"; fi
            for tol in $tols; do
                say "published mode, 400 trials, $lmi LMI, chordal $chordal, tol $tol"
                "$BIN/reproduce" --mode published --trials 400 --seed 0 --workers 2 \
                    --no-progress --published-lmi "$lmi" --published-chordal "$chordal" \
                    --published-tol "$tol" \
                    --json "$DATA/published_400_${lmi}_chordal_${chordal}_tol_${tol}.json"
            done
        done
    done
}

relaxations() {
    say 'yardstick'
    python tools/yardstick.py --json "$DATA/yardstick.json"
    say 'probe_relaxations (10 grids, 200 closed loops per gain)'
    python tools/probe_relaxations.py --seeds 10 --trials 200 | tee "$DATA/probe_relaxations.txt"
    say 'probe_fixedpoint (60 trials, four slack penalties)'
    python tools/probe_fixedpoint.py --trials 60 | tee "$DATA/probe_fixedpoint.txt"
}

summarise_iterate() {  # full iterate JSON -> the committed summary (no per-design records)
    python - "$1" "$2" <<'PYTHON'
import json
import sys

with open(sys.argv[1]) as handle:
    report = json.load(handle)
omitted = ['designs', 'K_path', 'u_bar_path']
summary = {key: value for key, value in report.items() if key not in omitted}
summary['omitted'] = omitted
with open(sys.argv[2], 'w') as handle:
    json.dump(summary, handle, indent=1)
    handle.write('\n')
PYTHON
}

iterate_run() {  # name, then iterate's options
    local name=$1
    shift
    say "iterate $name: $*"
    mkdir -p out/results
    "$BIN/iterate" --seeds 20 --redesigns 20 --workers 2 --no-progress \
        --json "out/results/iterate_$name.json" "$@"
    summarise_iterate "out/results/iterate_$name.json" "$DATA/iterate_$name.json"
}

iterate() {
    iterate_run soft_accept --relax soft --window 2000 --accept simulate \
        --plot "$FIGURES/iterate_accept.png"
    iterate_run soft_accept_seed1 --relax soft --window 2000 --accept simulate --seed 1
    iterate_run soft_accept_gamma0 --relax soft --window 2000 --accept simulate --gamma 0
    iterate_run soft_accept_gamma100 --relax soft --window 2000 --accept simulate --gamma 100
    iterate_run trim_accept --relax trim --window 2000 --accept simulate
    # Without the acceptance test no relaxed gain has a basis: these rows apply every returned
    # gain (--publish-unproven), to show what the loop does without the safeguard.
    iterate_run trim --relax trim --publish-unproven
    iterate_run trim_gamma0 --relax trim --gamma 0 --publish-unproven
    iterate_run trim_gamma100 --relax trim --gamma 100 --publish-unproven
    iterate_run soft_k0 --relax soft --k0=-0.1,-1 --publish-unproven
    iterate_run scenario_k0 --relax scenario --k0=-0.1,-1 --publish-unproven
    iterate_run soft_k0_rule --relax soft --k0=-0.1,-1
    iterate_run yardstick_fixed --relax none --k0=-0.1026,-1.7815
}

speed() {
    say 'bench'
    "$BIN/bench" --json "$DATA/bench.json" | tee "$DATA/bench.txt"
    say 'Table-1 protocol, strict mode, 1000 trials, wall time with start-up'
    { /usr/bin/time -f '%e s wall' "$BIN/reproduce" --mode strict --trials 1000 --workers 2 \
        --no-progress; } 2>&1 | tail -1 | tee "$DATA/reproduce_strict_wall.txt"
}

live_demo() {
    say 'live demo (make demo)'
    python tools/run_demo.py --json "$DATA/live_demo.json" --plot "$FIGURES/live_demo.png" \
        --log-dir out/live_demo_run | tee "$DATA/live_demo.txt"
}

soak() {
    say 'soak (make soak)'
    "$BIN/soak" --out "$DATA/soak.json" | tee "$DATA/soak.txt"
}

second_plant() {  # docs/results/second_plant.md: the 4-state paper_actuator benchmark
    say 'yardstick of paper_actuator (multi-start Nelder-Mead from K0 = 0)'
    python tools/yardstick.py --model paper_actuator \
        --json "$DATA/yardstick_paper_actuator.json" | tee "$DATA/yardstick_paper_actuator.txt"
    local K cost
    K=$(python -c "import json; print(','.join('%.4f' % k for k in json.load(open(
'$DATA/yardstick_paper_actuator.json'))['K'][0]))")
    cost=$(python -c "import json; print('%.3f' % json.load(open(
'$DATA/yardstick_paper_actuator.json'))['cost'])")
    local plant=(--model paper_actuator --k0 0,0,0,0 "--yardstick-k=$K" --yardstick-cost "$cost")
    iterate_run soft_accept_actuator "${plant[@]}" --relax soft --window 2000 \
        --accept simulate --plot "$FIGURES/iterate_actuator.png"
    iterate_run soft_accept_learned_actuator "${plant[@]}" --relax soft --window 2000 \
        --accept simulate --vertices learned --plot "$FIGURES/iterate_learned_actuator.png"
    iterate_run ce_actuator "${plant[@]}" --window 2000 --baseline ce
    iterate_run ce_once_actuator "${plant[@]}" --window 2000 --baseline ce_once
    for mode in strict soft; do
        for vertices in jacobians learned; do
            say "reproduce --model paper_actuator --mode $mode --vertices $vertices (1000 trials)"
            "$BIN/reproduce" --model paper_actuator --mode "$mode" --vertices "$vertices" \
                --trials 1000 --seed 0 --workers 2 --no-progress \
                --json "$DATA/reproduce_actuator_${mode}_$vertices.json"
        done
    done
}

learned() {  # docs/results/learned.md: no plant equation in the design
    say 'bench: the learned redesign beside the Jacobian redesign, 2000 pairs of a loop record'
    python -c "import dc_designer, json, sys
from dc_designer.harness.bench import measure_learned_redesign
json.dump(measure_learned_redesign(20), sys.stdout, indent=1)" > "$DATA/bench_learned.json"
    for mode in strict soft; do
        for vertices in jacobians learned; do
            say "reproduce --mode $mode --vertices $vertices (1000 trials)"
            "$BIN/reproduce" --mode "$mode" --vertices "$vertices" --trials 1000 --seed 0 \
                --workers 2 --no-progress --json "$DATA/reproduce_${mode}_$vertices.json"
        done
    done
    say 'reproduce --mode fixedpoint --vertices learned (50 trials)'
    "$BIN/reproduce" --mode fixedpoint --vertices learned --trials 50 --seed 0 --workers 2 \
        --no-progress --json "$DATA/reproduce_fixedpoint_learned_50.json"
    iterate_run soft_accept_learned --relax soft --window 2000 --accept simulate \
        --vertices learned --plot "$FIGURES/iterate_learned.png"
    iterate_run ce --window 2000 --baseline ce
    iterate_run ce_once --window 2000 --baseline ce_once
    say 'live demo --vertices learned'
    python tools/run_demo.py --vertices learned --json "$DATA/live_demo_learned.json" \
        --plot "$FIGURES/live_demo_learned.png" --log-dir out/live_demo_learned_run \
        | tee "$DATA/live_demo_learned.txt"
}

bags() {  # docs/results/bags.md: design from a 100,000-pair rosbag2
    say 'bench --bags-only: design BAG on 100,000 pairs beside the bare rosbags read'
    "$BIN/bench" --bags-only --json "$DATA/bench_bags.json" | tee "$DATA/bench_bags.txt"
}

robot() {  # docs/results/robot.md: the supervisor's revert trace, operator approval
    for seed in 51 52 53; do
        say "supervisor_trace --seed $seed"
        local suffix=""
        [ "$seed" = 51 ] || suffix="_seed$seed"
        "$BIN/supervisor_trace" --seed "$seed" --json "$DATA/supervisor_trace$suffix.json" \
            --plot "out/supervisor_trace$suffix.png" --log-dir "out/supervisor_trace_run$seed"
    done
    cp out/supervisor_trace.png "$FIGURES/supervisor_trace.png"
    say 'live demo --approve, 2 redesigns'
    "$BIN/live_demo" --approve --iterations 2 --steps-per-iteration 500 --seed 0 \
        --plot out/live_demo_approve.png --json out/live_demo_approve.json \
        --log-dir out/live_demo_approve_run > "$DATA/live_demo_approve.txt"
}

affine() {  # docs/results/affine.md: the two-stage u_bar against the linear design
    say 'affine --model paper_example: 20 designs, 1000 trials each, the headroom search'
    "$BIN/affine" --designs 20 --yardstick-k=-0.1026,-1.7815 \
        --json "$DATA/affine_paper_example.json" --plot "$FIGURES/affine_paper_example.png"
    say 'affine --model paper_actuator'
    "$BIN/affine" --model paper_actuator --designs 20 \
        --yardstick-k=-0.2831,-3.1568,-2.0477,-1.6094 \
        --json "$DATA/affine_paper_actuator.json" --plot "$FIGURES/affine_paper_actuator.png"
}

mujoco() {  # docs/results/mujoco.md: the engine's cart-pole, the arm, the double pendulum
    say 'the yardstick of the cart-pole (multi-start from the Riccati gain)'
    local kr
    kr=$(python -c 'import numpy as np
from dc_designer.core.identification import origin_riccati_gain
from dc_plant.model.models import make_model
K = origin_riccati_gain(make_model("mujoco_cartpole"))
print(",".join("%.17g" % v for v in np.ravel(K)))')
    python tools/yardstick.py --model mujoco_cartpole --k0 "$kr" --workers 2 --quiet \
        --json "$DATA/yardstick_mujoco_cartpole.json"
    say 'MuJoCo cart-pole: the fixed gains with the yardstick, and with 2, 3 and 5 times its noise'
    local yardstick
    yardstick=$(python -c 'import json, sys
print(",".join("%.17g" % v for v in json.load(open(sys.argv[1]))["K"][0]))' \
        "$DATA/yardstick_mujoco_cartpole.json")
    python tools/mujoco_baselines.py --gain "yardstick=$yardstick" \
        --json "$DATA/mujoco_baselines_cartpole.json"
    for scale in 2 3 5; do
        python tools/mujoco_baselines.py --noise-scale "$scale" \
            --json "$DATA/mujoco_baselines_cartpole_noise$scale.json"
    done
    local k0
    k0=$(python -c 'import numpy as np
from dc_designer.core.identification import cautious_gain
from dc_plant.model.models import make_model
print(",".join("%.17g" % v for v in np.ravel(cautious_gain(make_model("mujoco_cartpole")))))')
    iterate_run mujoco_cartpole --model mujoco_cartpole --k0 "$k0" --relax soft --window 2000 \
        --accept simulate --plot "$FIGURES/mujoco_iterate_cartpole.png"
    iterate_run mujoco_cartpole_learned --model mujoco_cartpole --k0 "$k0" --relax soft \
        --window 2000 --accept simulate --vertices learned \
        --plot "$FIGURES/mujoco_iterate_cartpole_learned.png"
    iterate_run mujoco_cartpole_ce --model mujoco_cartpole --k0 "$k0" --baseline ce \
        --accept none --window 2000
    say 'cart-pole frames under K0, K = 0 and the final gain (OSMesa)'
    python tools/render_frames.py --iterate-json "$DATA/iterate_mujoco_cartpole.json" \
        --out "$FIGURES/mujoco_cartpole_frames.png"
    say 'the supervisor on the cart-pole (horizon 100, and the default 30)'
    python tools/supervisor_study.py --model mujoco_cartpole --horizon 100 \
        --json "$DATA/supervisor_mujoco_cartpole.json"
    python tools/supervisor_study.py --model mujoco_cartpole \
        --json "$DATA/supervisor_mujoco_cartpole_h30.json"
    say 'the rollout benchmark: 1000 closed loops of 500 steps'
    "$BIN/bench" --rollouts-only --json "$DATA/bench_rollouts.json"
    say 'live demo on the cart-pole'
    python tools/run_demo.py --model mujoco_cartpole --json "$DATA/mujoco_live_demo.json" \
        --plot "$FIGURES/mujoco_live_demo.png" --log-dir out/mujoco_demo_run \
        | tee "$DATA/mujoco_live_demo.txt"
    say 'the two-link arm (two inputs) and the double pendulum: fixed gains; the arm live'
    for model in arm2 double_pendulum; do
        python tools/mujoco_baselines.py --model "mujoco_$model" \
            --json "$DATA/mujoco_baselines_$model.json"
    done
    # A window of 500: with the shipped 2000 the arm's redesign outlasts the demo's 90 s.
    python tools/run_demo.py --model mujoco_arm2 --iterations 3 --window 500 \
        --service-timeout 300 --json "$DATA/mujoco_live_demo_arm2.json" \
        --plot "$FIGURES/mujoco_live_demo_arm2.png" --log-dir out/mujoco_demo_arm2 \
        | tee "$DATA/mujoco_live_demo_arm2.txt"
}

cluster_start() {  # a scheduler and 2 single-threaded workers, all on 127.0.0.1 (interfaces §9)
    CLUSTER_DIR=$(mktemp -d)
    export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
    command dask scheduler --host 127.0.0.1 --port 0 --no-dashboard --dashboard-address 127.0.0.1:0 \
        --scheduler-file "$CLUSTER_DIR/scheduler.json" > "$CLUSTER_DIR/scheduler.log" 2>&1 &
    CLUSTER_PIDS=($!)
    for _ in $(seq 600); do [ -s "$CLUSTER_DIR/scheduler.json" ] && break; sleep 0.1; done
    sleep 1  # the file is written before it is complete
    DC_DASK_SCHEDULER=$(python -c 'import json, sys; print(json.load(open(sys.argv[1]))["address"])' \
        "$CLUSTER_DIR/scheduler.json")
    for index in 0 1; do
        command dask worker "$DC_DASK_SCHEDULER" --nthreads 1 --host 127.0.0.1 --no-dashboard \
            --dashboard-address 127.0.0.1:0 > "$CLUSTER_DIR/worker$index.log" 2>&1 &
        CLUSTER_PIDS+=($!)
    done
    python -c 'import distributed, sys
with distributed.Client(sys.argv[1], set_as_default=False, timeout=60) as client:
    client.wait_for_workers(2, timeout=60)' "$DC_DASK_SCHEDULER"
    export DC_DASK_SCHEDULER
    say "Dask cluster at $DC_DASK_SCHEDULER (logs in $CLUSTER_DIR)"
}

cluster_stop() {
    kill "${CLUSTER_PIDS[@]}" 2> /dev/null || true
    wait "${CLUSTER_PIDS[@]}" 2> /dev/null || true
    unset DC_DASK_SCHEDULER
}

cluster_studies() {  # docs/results/dask.md and sweep.md: through a Dask cluster, and its overhead
    cluster_start
    trap cluster_stop EXIT
    say 'reproduce --mode fixedpoint (1000 trials) on the cluster'
    "$BIN/reproduce" --mode fixedpoint --trials 1000 --seed 0 --no-progress \
        --json "$DATA/reproduce_fixedpoint_dask.json"
    say 'sweep: 2 plants x 5 gammas x 3 relaxations x 2 vertex modes x 100 trials'
    rm -rf out/sweep
    "$BIN/sweep" --out out/sweep --quiet
    cp out/sweep/sweep.json "$DATA/sweep.json"
    cp out/sweep/trials.csv "$DATA/sweep_trials.csv"
    cp out/sweep/aggregate.csv "$DATA/sweep_aggregate.csv"
    cp out/sweep/aggregate.md "$DATA/sweep_aggregate.md"
    cp out/sweep/sweep.png "$FIGURES/sweep.png"
    cluster_stop
    trap - EXIT
    say 'the local pool against a LocalCluster, 1000 strict trials'
    python tools/bench_dask.py --json "$DATA/bench_dask.json" | tee "$DATA/bench_dask.txt"
}

for topic in "${topics[@]}"; do
    "$topic"
done
say done
