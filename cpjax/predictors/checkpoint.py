"""Checkpoints of trained predictors: flax msgpack for the parameters, JSON for the rest.

A checkpoint is a directory holding ``params.msgpack`` (``flax.serialization.to_bytes``)
and ``predictor.json`` (format version, cpjax version, model config, training log). No
pickle anywhere. Loading rebuilds the model from its config, restores the parameters
into a template of the same structure and checks every leaf's shape and dtype, so a
checkpoint that does not match the model fails with a message naming the first
mismatch.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import numpy as np
from flax import serialization

from cpjax._version import __version__
from cpjax.predictors.lstm import LSTMConfig, LSTMPredictor

FORMAT = "cpjax-predictor"
FORMAT_VERSION = 1


def save(
    predictor: LSTMPredictor, directory: str | Path, extra: dict[str, Any] | None = None
) -> Path:
    """Write ``predictor`` (and JSON-serialisable ``extra``, e.g. a training log)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    (d / "params.msgpack").write_bytes(serialization.to_bytes(predictor.params))
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "cpjax_version": __version__,
        "model_config": predictor.cfg.to_dict(),
        "extra": extra or {},
    }
    (d / "predictor.json").write_text(json.dumps(meta, indent=2) + "\n")
    return d


def _describe(tree) -> dict[str, tuple]:
    flat = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {
        jax.tree_util.keystr(k): (tuple(np.shape(v)), str(np.asarray(v).dtype)) for k, v in flat
    }


def load(directory: str | Path, num_agents: int = 3) -> LSTMPredictor:
    """Read a checkpoint written by :func:`save`."""
    d = Path(directory)
    meta_path, params_path = d / "predictor.json", d / "params.msgpack"
    for p in (meta_path, params_path):
        if not p.exists():
            raise FileNotFoundError(
                f"{d} is not a cpjax predictor checkpoint: {p.name} is missing."
            )
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{meta_path} is not valid JSON ({e}).") from e
    if meta.get("format") != FORMAT:
        raise ValueError(f"{meta_path} is not a cpjax predictor checkpoint.")
    if int(meta.get("format_version", 0)) > FORMAT_VERSION:
        raise ValueError(
            f"{d} was written by a newer cpjax (format {meta['format_version']}); upgrade."
        )
    try:
        cfg = LSTMConfig(**meta["model_config"])
    except (TypeError, ValueError) as e:
        raise ValueError(f"{meta_path}: bad model config ({e}).") from e
    template = LSTMPredictor.init_params(cfg, jax.random.key(0), num_agents)
    try:
        params = serialization.from_bytes(template, params_path.read_bytes())
    except Exception as e:  # msgpack / structure errors from flax
        raise ValueError(
            f"{params_path} does not match the model in {meta_path.name} "
            f"({cfg.model}, hidden={cfg.hidden}): {e}"
        ) from e
    want, got = _describe(template), _describe(params)
    for k, spec in want.items():
        if got.get(k) != spec:
            raise ValueError(
                f"{params_path} does not match the model in {meta_path.name} "
                f"({cfg.model}, hidden={cfg.hidden}): parameter {k} should be {spec}, "
                f"found {got.get(k)}."
            )
    pred = LSTMPredictor(cfg, params)
    pred.checkpoint_meta = meta
    return pred
