"""A trained model as an MLflow ``pyfunc`` model: loadable, servable and comparable in MLflow.

``mlflow.pyfunc.load_model(uri).predict(table)`` takes a pandas table with one row per
configuration and the columns ``d1..dM`` (tendon displacements, m) and returns a pandas table
with one row per input row and three list-valued columns, the mixture at that configuration in
metres (the library's :class:`~tdcr_mdn.mdn.gmm.GaussianMixture`):

- ``weights``: K mixture weights (sum 1),
- ``means``: K means, each ``[x, y, z]`` (m),
- ``covariances``: K covariances, each a 3 x 3 nested list (m^2).

The MLflow model holds the model folder (model.json, model.pt) as its artifact ``model``, so
the weights are the plain files the pipeline writes, and its code is ``pyfunc_model.py``
(MLflow's "models from code": nothing pickled), which imports this module: loading needs
``tdcr_mdn`` importable (this project's environment).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

if TYPE_CHECKING:
    from tdcr_mdn.mdn.gmm import GaussianMixture

try:  # mlflow is a dependency of the project; the class must also import without it
    from mlflow.pyfunc import PythonModel
except ImportError:  # pragma: no cover
    PythonModel = object  # type: ignore[assignment,misc]

OUTPUT_COLUMNS = ("weights", "means", "covariances")


def input_columns(n_tendons: int) -> list[str]:
    """The input table's columns: d1..dM (displacements, m), as configurations.parquet."""
    return [f"d{i + 1}" for i in range(n_tendons)]


def mixture_table(mixtures: list[GaussianMixture]) -> pd.DataFrame:
    """The predict table of mixtures, a row per configuration: each one's
    :meth:`~tdcr_mdn.mdn.gmm.GaussianMixture.to_json`."""
    return pd.DataFrame([g.to_json() for g in mixtures], columns=list(OUTPUT_COLUMNS))


class MixturePyfunc(PythonModel):
    """The pyfunc model: loads the model folder (artifact ``model``) once, predicts mixtures."""

    def load_context(self, context: Any) -> None:
        from tdcr_mdn.mdn.trained import load_model

        self.model = load_model(Path(context.artifacts["model"]))

    def predict(self, context: Any, model_input: pd.DataFrame, params: Any = None) -> pd.DataFrame:
        from tdcr_mdn.errors import TdcrError

        columns = input_columns(self.model.n_tendons)
        missing = [c for c in columns if c not in model_input.columns]
        if missing:
            raise TdcrError(f"the model's input table lacks the columns {', '.join(missing)}")
        displacements = model_input[columns].to_numpy(dtype=np.float64)
        for row in displacements:  # the network only interpolates: within the limits
            self.model.check_displacements(row)
        return mixture_table(self.model.mixtures(displacements))


def signature(n_tendons: int, components: int) -> Any:
    """The model's signature: d1..dM doubles in; weights (K), means (K x 3) and covariances
    (K x 3 x 3) out, as arrays of doubles."""
    from mlflow.models import ModelSignature
    from mlflow.types import DataType
    from mlflow.types.schema import Array, ColSpec, Schema

    double = DataType.double
    inputs = Schema([ColSpec(double, name) for name in input_columns(n_tendons)])
    outputs = Schema(
        [
            ColSpec(Array(double), "weights"),
            ColSpec(Array(Array(double)), "means"),
            ColSpec(Array(Array(Array(double))), "covariances"),
        ]
    )
    return ModelSignature(inputs=inputs, outputs=outputs)


def input_example(limits: np.ndarray) -> pd.DataFrame:
    """Two configurations inside the limits ((M, 2), m): the relaxed robot's (zero, clipped
    into the limits) and the limits' midpoint."""
    limits = np.asarray(limits, dtype=np.float64)
    rest = np.clip(0.0, limits[:, 0], limits[:, 1])
    middle = limits.mean(axis=1)
    return pd.DataFrame([rest, middle], columns=input_columns(len(limits)))
