#!/usr/bin/env bash
# The whole pipeline from scratch: grasp caches, teacher, five students (in parallel), export,
# evaluation (one process per policy, merged), curves. About 2 h on the 2-core machine.
# Usage: training/run_pipeline.sh [RUNS_DIR]
#   env: TEACHER_STEPS, TEACHER_MIN, STUDENT_STEPS, STUDENT_MIN, EVAL_EPISODES, SKIP_GRASPS=1
set -euo pipefail
cd "$(dirname "$0")/.."
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
RUNS=${1:-training/runs}
TEACHER_STEPS=${TEACHER_STEPS:-20000000}
TEACHER_MIN=${TEACHER_MIN:-70}
STUDENT_STEPS=${STUDENT_STEPS:-2000000}
STUDENT_MIN=${STUDENT_MIN:-30}
EVAL_EPISODES=${EVAL_EPISODES:-50}
MODALITIES="s3_axis u3_axis signed_shear normal_only proprio_only"
if [ "${SKIP_GRASPS:-0}" != 1 ]; then
  python -m tactile_iht.envs.grasps --object all --per-scale 32
fi
python -m training.stage1 --out "$RUNS/teacher" --total-steps "$TEACHER_STEPS" --max-minutes "$TEACHER_MIN" --resume
pids=()
for m in $MODALITIES; do
  python -m training.stage2 --teacher "$RUNS/teacher/teacher.pt" --modality "$m" --out "$RUNS/$m" \
      --total-steps "$STUDENT_STEPS" --max-minutes "$STUDENT_MIN" --resume > "$RUNS/$m.log" 2>&1 &
  pids+=($!)
done
for p in "${pids[@]}"; do wait "$p"; done
python -m training.export --runs "$RUNS"
P=ros2_ws/src/tactile_iht/tactile_iht/data/policies
pids=()
for pol in hold=hold teacher=$P/teacher.pt $(for m in $MODALITIES; do echo "$m=$P/$m.pt"; done); do
  name=${pol%%=*}
  python -m training.evaluate --episodes "$EVAL_EPISODES" --out "$RUNS/eval_$name" --policies "$pol" \
      > "$RUNS/eval_$name.log" 2>&1 &
  pids+=($!)
done
for p in "${pids[@]}"; do wait "$p"; done
python -m training.evaluate --merge "$RUNS"/eval_*/rollouts.json --episodes "$EVAL_EPISODES" --out training/results/eval
python -m training.plot_curves --runs "$RUNS" --out training/results
