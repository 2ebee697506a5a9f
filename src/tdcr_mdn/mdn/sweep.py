"""The training sweep: every combination of the list-valued training settings, per K.

In the config's ``train`` section, ``components`` is the list of K; any other setting given as
a list is swept too (e.g. ``hidden: [64, 128]`` x ``learning_rate: [0.001, 0.003]``), every
combination its own job and folder, named after the swept values (``default`` when nothing
else is swept). Choosing the model: the lowest test NLL among the models without collapsed
components, as the paper chooses K (Sec. 4).
"""

from __future__ import annotations

import itertools
from typing import Any

from tdcr_mdn.errors import TdcrError
from tdcr_mdn.mdn.train import TrainSettings

SETTINGS = [f for f in TrainSettings.__dataclass_fields__ if f not in ("components", "seed")]


def expand_sweep(section: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """{combination name: settings without components} for the train section."""
    swept = {k: v for k, v in section.items() if k in SETTINGS and isinstance(v, list)}
    fixed = {k: v for k, v in section.items() if k in SETTINGS and not isinstance(v, list)}
    if any(len(v) == 0 for v in swept.values()):
        raise TdcrError("train: a swept setting has an empty list")
    combos = {}
    for values in itertools.product(*swept.values()):
        chosen = dict(zip(swept, values, strict=True))
        name = "_".join(f"{k}-{v}" for k, v in chosen.items()) or "default"
        combos[name] = {**fixed, **chosen}
    return combos


def components_list(section: dict[str, Any]) -> list[int]:
    k = section["components"]
    ks = k if isinstance(k, list) else [k]
    if not ks or any(int(v) < 1 for v in ks):
        raise TdcrError(f"train.components: {k} must be integers >= 1")
    return [int(v) for v in ks]


def choose_model(results: list[dict[str, Any]]) -> dict[str, Any]:
    """The chosen (combination, K) and why: lowest test NLL among collapse-free models (all
    models if every one collapsed, said so)."""
    if not results:
        raise TdcrError("no trained model to choose from")
    clean = [r for r in results if r["collapse"]["collapsed"] == 0]
    pool = clean or results
    best = min(pool, key=lambda r: r["test_nll"])
    reason = (
        f"lowest test NLL ({best['test_nll']:.4f} nats per point) among the "
        f"{len(clean)} of {len(results)} models without a collapsed component"
        if clean
        else f"every model has a collapsed component; lowest test NLL ({best['test_nll']:.4f})"
    )
    collapsed = sorted(
        {(r["combination"], r["components"]) for r in results if r["collapse"]["collapsed"] > 0}
    )
    return {
        "combination": best["combination"],
        "components": best["components"],
        "test_nll": best["test_nll"],
        "reason": reason,
        "criterion": "lowest test NLL among models without mode collapse (the paper, Sec. 4)",
        "collapsed_models": [{"combination": c, "components": k} for c, k in collapsed],
    }
