#!/usr/bin/env bash
# The whole pipeline from scratch: grasp caches, teacher, five students and the context comparison
# (in parallel), export, evaluation (one process per policy, merged), curves, the paper's analyses.
# About 2 h 40 min on the 2-core machine (docs/training.md, "Pipeline").
# Usage: training/run_pipeline.sh [RUNS_DIR]
#   env: TEACHER_STEPS, TEACHER_MIN, STUDENT_STEPS, STUDENT_MIN, EVAL_EPISODES, SKIP_GRASPS=1, SKIP_TEACHER=1
set -euo pipefail
cd "$(dirname "$0")/.."
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
RUNS=${1:-training/runs}
TEACHER_STEPS=${TEACHER_STEPS:-20000000}
TEACHER_MIN=${TEACHER_MIN:-50}
STUDENT_STEPS=${STUDENT_STEPS:-2000000}
STUDENT_MIN=${STUDENT_MIN:-35}
EVAL_EPISODES=${EVAL_EPISODES:-100}
MODALITIES="s3_axis u3_axis signed_shear normal_only proprio_only"
mkdir -p "$RUNS"
if [ "${SKIP_GRASPS:-0}" != 1 ]; then
  for o in cylinder_train cylinder hammer screwdriver bottle; do
    python -m tactile_iht.envs.grasps --object "$o" --per-shape 96
  done
fi
if [ "${SKIP_TEACHER:-0}" != 1 ]; then
  python -m training.stage1 --out "$RUNS/teacher" --total-steps "$TEACHER_STEPS" --max-minutes "$TEACHER_MIN" --resume
fi
pids=()
for m in $MODALITIES; do
  python -m training.stage2 --teacher "$RUNS/teacher/teacher.pt" --modality "$m" --out "$RUNS/$m" \
      --total-steps "$STUDENT_STEPS" --max-minutes "$STUDENT_MIN" --resume > "$RUNS/$m.log" 2>&1 &
  pids+=($!)
done
# the context comparison: S3-Axis with the release's 1.5 s window only
python -m training.stage2 --teacher "$RUNS/teacher/teacher.pt" --modality s3_axis --long-history 0 \
    --out "$RUNS/s3_axis_short" --total-steps "$STUDENT_STEPS" --max-minutes "$STUDENT_MIN" --resume \
    > "$RUNS/s3_axis_short.log" 2>&1 &
pids+=($!)
for p in "${pids[@]}"; do wait "$p"; done
python -m training.export --runs "$RUNS"
P=ros2_ws/src/tactile_iht/tactile_iht/data/policies
pids=()
for pol in hold=hold teacher=$P/teacher.pt $(for m in $MODALITIES; do echo "$m=$P/$m.pt"; done) \
           s3_axis_short=$RUNS/s3_axis_short/student.pt; do
  name=${pol%%=*}
  case $name in
    teacher|s3_axis|proprio_only) conds=all ;;
    s3_axis_short) conds=in_domain,cylinder ;;
    *) conds=in_domain,cylinder,hammer,screwdriver,bottle ;;
  esac
  python -m training.evaluate --episodes "$EVAL_EPISODES" --episodes-ood 50 --episodes-deploy 30 \
      --conditions "$conds" --out "$RUNS/eval_$name" --policies "$pol" > "$RUNS/eval_$name.log" 2>&1 &
  pids+=($!)
done
for p in "${pids[@]}"; do wait "$p"; done
python -m training.evaluate --merge "$RUNS"/eval_*/rollouts.json --out training/results/eval
python -m training.plot_curves --runs "$RUNS" --out training/results
