#!/usr/bin/env bash
# The whole pipeline from scratch: grasp caches, teacher, five students, export, evaluation, curves.
# Usage: training/run_pipeline.sh [RUNS_DIR]   (env: TEACHER_STEPS, STUDENT_STEPS, EVAL_EPISODES, TEACHER_MIN, STUDENT_MIN)
set -euo pipefail
cd "$(dirname "$0")/.."
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
RUNS=${1:-training/runs}
TEACHER_STEPS=${TEACHER_STEPS:-4000000}
STUDENT_STEPS=${STUDENT_STEPS:-400000}
EVAL_EPISODES=${EVAL_EPISODES:-50}
TEACHER_MIN=${TEACHER_MIN:-60}
STUDENT_MIN=${STUDENT_MIN:-15}
python -m tactile_iht.envs.grasps --object all --per-scale 32
python -m training.stage1 --out "$RUNS/teacher" --total-steps "$TEACHER_STEPS" --num-envs 64 --horizon 16 \
    --max-minutes "$TEACHER_MIN" --resume
for m in s3_axis u3_axis signed_shear normal_only proprio_only; do
  python -m training.stage2 --teacher "$RUNS/teacher/teacher.pt" --modality "$m" --out "$RUNS/$m" \
      --total-steps "$STUDENT_STEPS" --max-minutes "$STUDENT_MIN" --resume
done
python -m training.export --runs "$RUNS"
P=ros2_ws/src/tactile_iht/tactile_iht/data/policies
python -m training.evaluate --episodes "$EVAL_EPISODES" --out training/results/eval --policies hold=hold \
    teacher=$P/teacher.pt s3_axis=$P/s3_axis.pt u3_axis=$P/u3_axis.pt signed_shear=$P/signed_shear.pt \
    normal_only=$P/normal_only.pt proprio_only=$P/proprio_only.pt
python -m training.plot_curves --runs "$RUNS" --out training/results
