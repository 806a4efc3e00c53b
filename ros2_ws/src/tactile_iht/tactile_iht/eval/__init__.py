"""Evaluation: the paper's per-rollout metrics (on arrays or bags), the Table-I aggregation,
plots, and the command ``python -m tactile_iht.eval BAG... --out DIR``.

    from tactile_iht.eval import translation_metrics, translation_metrics_batch
    m = translation_metrics(t, object_pos_world)      # t (T,) s, pos (T, 3) m
    m.success, m.max_distance_m, m.avg_velocity_m_s
"""
from .metrics import (GOAL_TOLERANCE_M, TIME_LIMIT_S, TRANSLATION_AXIS_WORLD, RolloutMetrics, translation_metrics,
                      translation_metrics_batch)
from .table import Rollout, TableRow, aggregate, markdown_table, mean_std_ci, wilson_interval

__all__ = ["GOAL_TOLERANCE_M", "TIME_LIMIT_S", "TRANSLATION_AXIS_WORLD", "Rollout", "RolloutMetrics", "TableRow",
           "aggregate", "markdown_table", "mean_std_ci", "translation_metrics", "translation_metrics_batch",
           "wilson_interval"]
