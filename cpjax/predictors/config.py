"""The training settings of the recurrent predictors: one frozen dataclass, validated on
construction. It imports neither flax nor optax, so the command line reads its defaults
from this module."""

from __future__ import annotations

import dataclasses

from cpjax.validate import check_int, check_real, check_seed


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    epochs: int = 40
    """Settings of :func:`cpjax.predictors.train.train` (see its module docstring for the
    two loss terms).

    Attributes:
      epochs, batch_size, lr: Adam's epochs, minibatch size and peak learning rate
        (linear warm-up over ``warmup_steps``, then cosine decay); clip_norm: global-norm
        clipping.
      rollout_horizon, rollout_branches: steps and starting points of the rollout loss.
      teacher_weight, rollout_weight: weights of the two loss terms.
      val_fraction, patience: the validation part held out of the training recordings
        and the epochs without improvement before early stopping.
      seed: minibatches, branches and the validation split.
      branch_from_t0: rollout branches start in the mission window [t0, S-2].
    """

    batch_size: int = 64
    lr: float = 3e-3
    warmup_steps: int = 100
    clip_norm: float = 1.0
    rollout_horizon: int = 20
    rollout_branches: int = 4
    teacher_weight: float = 1.0
    rollout_weight: float = 1.0
    val_fraction: float = 0.1
    patience: int = 6
    seed: int = 0
    branch_from_t0: bool = True  # rollout branches start in the mission window [t0, S-2]

    def __post_init__(self):
        n = "TrainConfig."
        check_int(n + "epochs", self.epochs, 1)
        check_int(n + "batch_size", self.batch_size, 1)
        check_real(n + "lr", self.lr, 0.0, lo_open=True)
        check_int(n + "warmup_steps", self.warmup_steps, 0)
        check_real(n + "clip_norm", self.clip_norm, 0.0, lo_open=True)
        check_int(n + "rollout_horizon", self.rollout_horizon, 1)
        check_int(n + "rollout_branches", self.rollout_branches, 1)
        check_real(n + "teacher_weight", self.teacher_weight, 0.0)
        check_real(n + "rollout_weight", self.rollout_weight, 0.0)
        if self.teacher_weight == 0 and self.rollout_weight == 0:
            raise ValueError(
                "TrainConfig.teacher_weight and rollout_weight are both 0: nothing to train."
            )
        check_real(n + "val_fraction", self.val_fraction, 0.0, 1.0, hi_open=True)
        check_int(n + "patience", self.patience, 1)
        check_seed(n + "seed", self.seed)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)
