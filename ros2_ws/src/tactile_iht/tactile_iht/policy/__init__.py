"""Policy contract shared by training and deployment: spec, observation builder, networks,
checkpoint format and the deployment runtime (see docs/training.md)."""
from .checkpoint import CheckpointError, load_checkpoint, make_test_checkpoint, save_checkpoint
from .networks import NetworkConfig, Student, Teacher
from .obs import ObservationBuilder
from .runtime import PolicyRuntime, StepResult
from .spec import Normalizer, PolicySpec

__all__ = ["CheckpointError", "load_checkpoint", "make_test_checkpoint", "save_checkpoint", "NetworkConfig",
           "Student", "Teacher", "ObservationBuilder", "PolicyRuntime", "StepResult", "Normalizer", "PolicySpec"]
