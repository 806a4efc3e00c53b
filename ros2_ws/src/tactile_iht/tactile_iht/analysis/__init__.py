"""The paper's experimental analysis (sec. VI-C), on arrays, without ROS.

- :mod:`.rollout`: the per-rollout arrays (:class:`Rollout`) both the bag loader and the
  simulation evaluation produce, and their checks (:class:`InputError`).
- :mod:`.latent`: z_hat dispersion per group with bootstrap CIs, its correlation with success,
  the 2-D t-SNE.
- :mod:`.gait`: phase portraits and Poincare sections (crossings of q_dot = 0), their spread per
  finger and policy.
- :mod:`.loader`: rosbag2/MCAP recordings + manifest -> rollouts. :mod:`.figures`, :mod:`.tables`:
  outputs. :mod:`.cli`: ``python -m tactile_iht.analysis --manifest runs.yaml --out DIR``.
"""
from .gait import GaitConfig, Sections, rollout_sections, section_crossings, spread_table
from .latent import bootstrap_dispersion, dispersion, dispersion_table, success_correlation, tsne_embedding
from .rollout import InputError, Rollout, outcome_from_positions

__all__ = ["GaitConfig", "InputError", "Rollout", "Sections", "bootstrap_dispersion", "dispersion",
           "dispersion_table", "outcome_from_positions", "rollout_sections", "section_crossings",
           "spread_table", "success_correlation", "tsne_embedding"]
