"""The paper's experimental analysis (sec. VI-C), on arrays, without ROS.

- :mod:`.rollout`: the per-rollout arrays (:class:`Rollout`) both the bag loader and the
  simulation evaluation produce, and their checks (:class:`InputError`).
- :mod:`.latent`: z_hat dispersion per group with bootstrap CIs, its correlation with success,
  the 2-D t-SNE.
- :mod:`.gait`: phase portraits and Poincare sections (crossings of q_dot = 0), their spread per
  finger and policy.
- :func:`analyse` (rollouts, out_dir): everything below on arrays, e.g. the simulation
  evaluation's rollouts; :func:`save_rollout` writes one as .npz for the CLI's manifest.
- :mod:`.loader`: rosbag2/MCAP recordings + manifest -> rollouts. :mod:`.figures`, :mod:`.tables`:
  outputs. :mod:`.cli`: ``python -m tactile_iht.analysis --manifest runs.yaml --out DIR``.
"""
from .cli import AnalysisConfig, analyse
from .gait import GaitConfig, Sections, rollout_sections, section_crossings, spread_table
from .latent import bootstrap_dispersion, dispersion, dispersion_table, success_correlation, tsne_embedding
from .rollout import InputError, Rollout, load_rollout_npz, save_rollout

__all__ = ["AnalysisConfig", "GaitConfig", "analyse", "InputError", "Rollout", "Sections", "bootstrap_dispersion", "dispersion",
           "dispersion_table", "load_rollout_npz", "rollout_sections", "section_crossings",
           "save_rollout", "spread_table", "success_correlation", "tsne_embedding"]
