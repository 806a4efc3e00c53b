"""Deployment-side policy: one object the policy node (or any script) drives at the control rate.

    rt = PolicyRuntime.from_checkpoint("s3_axis.pt")
    rt.check_compatible(joint_names, modality="s3_axis")     # ValueError naming a mismatch
    rt.reset(q_measured, tactile)                             # at the first tick: fills the histories
    res = rt.step(q_measured, tactile)                        # every tick (the first one included)
    publish(res.target)                                       # (16,) rad, CAN order

It uses the same ObservationBuilder and target integrator as the training environment, so for the
same sequence of measured joints and tactile readings it builds the same observation (a test checks
this). Calling ``reset`` and then ``step`` with the same reading reproduces the training env's
first observation (a history filled with that reading).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .. import constants as C
from .checkpoint import CheckpointError, load_checkpoint
from .obs import ObservationBuilder
from .spec import PolicySpec


@dataclass
class StepResult:
    target: np.ndarray   # (16,) joint position targets, rad, CAN order
    action: np.ndarray   # (16,) raw action in [-1, 1], CAN order
    z_hat: np.ndarray    # (extrinsics_dim,) estimated extrinsics


class PolicyRuntime:
    """A student policy (proprio + tactile) for one hand, deterministic (mean action)."""

    def __init__(self, net, spec: PolicySpec, source: str = "<memory>"):
        if spec.kind != "student":
            raise CheckpointError(f"{source} holds a {spec.kind} policy, which needs privileged simulator state; "
                                  "deploy a student checkpoint")
        self.net, self.spec, self.source = net.eval(), spec, source
        self.builder = ObservationBuilder(spec, 1)
        self.target: np.ndarray | None = None
        self.goal = np.asarray(spec.goal, np.float64)

    @staticmethod
    def from_checkpoint(path: str | Path) -> "PolicyRuntime":
        ck = load_checkpoint(path)
        return PolicyRuntime(ck.build(), ck.spec, str(path))

    @property
    def initial_pose(self) -> np.ndarray:
        """(16,) rad, CAN order: a training grasp pose to move the hand to before starting."""
        return np.asarray(self.spec.initial_pose, np.float64)

    @property
    def modality(self) -> str:
        return self.spec.modality

    def check_compatible(self, joint_names=None, modality: str | None = None, history: int | None = None) -> None:
        """Raise ValueError naming the first mismatch (joint names, tactile modality, history)."""
        self.spec.check_compatible(joint_names, modality, history)

    def set_goal(self, goal) -> None:
        """Goal (3,) m: the object's displacement from where it is at reset, in the reskin_pad frame
        (x = translation direction; training draws (d, 0, 0) with d in [2, 10] cm)."""
        g = np.asarray(goal, np.float64).reshape(-1)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise ValueError(f"goal must be 3 finite values (m, reskin_pad frame), got {goal}")
        self.goal = g
        self.builder.goal[0] = g

    def reset(self, q_measured, tactile, target=None) -> None:
        """Start an episode: target := `target` (default q_measured, clipped to the limits);
        histories filled with this reading."""
        q = np.asarray(q_measured, np.float64)
        if q.shape != (C.NUM_JOINTS,):
            raise ValueError(f"q_measured must have shape (16,) (rad, CAN order), got {q.shape}")
        lo, hi = self.spec.limits()
        self.target = np.clip(q if target is None else np.asarray(target, np.float64).reshape(C.NUM_JOINTS), lo, hi)
        self.builder.reset(q[None], self.target[None], np.asarray(tactile, np.float32).reshape(1, C.NUM_TAXELS, 3),
                           goal=self.goal[None])

    def observe(self, q_measured, tactile) -> None:
        """Push one reading (q (16,) rad CAN, tactile (16, 3)) without acting."""
        if self.target is None:
            self.reset(q_measured, tactile)
        self.builder.push(np.asarray(q_measured).reshape(1, C.NUM_JOINTS), self.target[None],
                          np.asarray(tactile).reshape(1, C.NUM_TAXELS, 3))

    def act(self) -> StepResult:
        """Run the network on the current histories and integrate the target."""
        if self.target is None:
            raise RuntimeError("PolicyRuntime.act() before reset()")
        obs = torch.from_numpy(self.builder.actor_obs())
        prop = torch.from_numpy(self.builder.proprio_history())
        tac = torch.from_numpy(self.builder.tactile_history())
        with torch.no_grad():
            mu, _, z = self.net(obs, prop, tac)
        a_can = self.spec.action_to_can(np.clip(mu[0].numpy().astype(np.float64), -1.0, 1.0))
        self.target = self.spec.next_target(self.target, a_can)
        return StepResult(target=self.target.copy(), action=a_can, z_hat=z[0].numpy().astype(np.float64))

    def step(self, q_measured, tactile) -> StepResult:
        """One control tick: push the reading (with the target currently held), act, integrate."""
        self.observe(q_measured, tactile)
        return self.act()
