"""The training settings of the mixture density network (the config's ``train`` section) and
their bounds."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from tdcr_mdn.errors import TdcrError

LEARNING_RATE_SCHEDULES = ("cosine", "constant")
# Bounds of the settings: memory and time grow with each; far beyond any useful value, they stop
# a typo from asking for gigabytes or days.
INTEGER_BOUNDS = {
    "components": (1, 100),
    "hidden": (1, 4096),
    "depth": (1, 32),
    "points_per_configuration": (1, 100_000),
    "batch_configurations": (1, 100_000),
    "epochs": (1, 100_000),
    "patience": (1, 100_000),
    "seed": (0, 2**63 - 1),  # numpy's seeds are non-negative
}
MAX_LEARNING_RATE = 1.0  # Adam moves each weight by about this much per step: far too much
# points x configurations x components of one step: its forward and backward pass take about
# 160 bytes each (measured), so 1.3 GB at this bound; the paper's settings use 82k
MAX_STEP_ELEMENTS = 2**23


@dataclass(frozen=True)
class TrainSettings:
    """Hyperparameters (the config's ``train`` section; each may be swept). The schema holds
    their defaults; only ``validation_seed`` (not a config key) has one here."""

    components: int
    hidden: int
    depth: int
    learning_rate: float
    points_per_configuration: int
    batch_configurations: int
    epochs: int
    patience: int
    validation_fraction: float
    learning_rate_schedule: str
    seed: int  # the network's initialisation and the minibatches
    validation_seed: int | None = None  # the validation split (None: the same as seed)

    @classmethod
    def from_config(
        cls,
        section: dict[str, Any],
        seed: int,
        components: int,
        validation_seed: int | None = None,
    ) -> TrainSettings:
        """One model of the sweep: ``section`` one combination's settings
        (:func:`tdcr_mdn.mdn.sweep.expand_sweep`) or a whole ``train`` section that sweeps
        nothing but K (its other keys left out), K = ``components``, ``seed`` the model's,
        ``validation_seed`` the validation split's (the same for every seed; None: ``seed``)."""
        names = {f.name for f in fields(cls)} - {"components", "seed", "validation_seed"}
        chosen = {k: v for k, v in section.items() if k in names}
        return cls(components=components, seed=seed, validation_seed=validation_seed, **chosen)

    @property
    def split_seed(self) -> int:
        return self.seed if self.validation_seed is None else self.validation_seed

    def __post_init__(self):
        for name, (low, high) in INTEGER_BOUNDS.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise TdcrError(f"{name}: {value!r} is not an integer")
            if value < low:
                raise TdcrError(f"{name}: {value} must be >= {low}")
            if value > high:
                raise TdcrError(f"{name}: {value} must be <= {high}")
        vs = self.validation_seed
        if vs is not None and (
            isinstance(vs, bool) or not isinstance(vs, int | np.integer) or not 0 <= vs < 2**63
        ):
            raise TdcrError(f"validation_seed: {vs!r} is not an integer in [0, 2^63)")
        for name, low, high, closed in (
            ("learning_rate", 0.0, MAX_LEARNING_RATE, True),
            ("validation_fraction", 0.0, 1.0, False),
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
                raise TdcrError(f"{name}: {value!r} is not a number")
            if not (low < value < high or (closed and value == high)):
                bracket = "]" if closed else ")"
                raise TdcrError(f"{name}: {value} is not in ({low:g}, {high:g}{bracket}")
        if self.learning_rate_schedule not in LEARNING_RATE_SCHEDULES:
            raise TdcrError(
                f"learning_rate_schedule: {self.learning_rate_schedule!r} is not one of "
                f"{', '.join(LEARNING_RATE_SCHEDULES)}"
            )
        step = self.points_per_configuration * self.batch_configurations * self.components
        if step > MAX_STEP_ELEMENTS:
            raise TdcrError(
                f"points_per_configuration x batch_configurations x components = {step} is over "
                f"{MAX_STEP_ELEMENTS} (a step takes about 160 bytes for each)"
            )
