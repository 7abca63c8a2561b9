"""Checkpoints of trained predictors: flax msgpack for the parameters, JSON for the rest.

A checkpoint is a directory holding ``params.msgpack`` (``flax.serialization.to_bytes``)
and ``predictor.json`` (format version, cpjax version, model config, the SHA-256 of the
parameters file, training log). No pickle anywhere. Both files are written atomically,
the JSON last, so a killed save never leaves a pair that loads as a different model;
parameters holding NaN or inf are refused. Loading rebuilds the model from its config,
restores the parameters into a template of the same structure and checks every leaf's
shape and dtype, so a checkpoint that does not match the model fails with a message
naming the first mismatch.
"""

from __future__ import annotations

import hashlib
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
    from cpjax.io import atomic_write_bytes, atomic_write_json, check_dir_target

    d = check_dir_target(directory, "checkpoint directory")
    leaves = jax.tree_util.tree_leaves(predictor.params)
    if not all(np.isfinite(np.asarray(v)).all() for v in leaves):
        raise ValueError(
            f"refusing to write checkpoint {d}: the parameters hold NaN or inf (training "
            "diverged; lower the learning rate)."
        )
    d.mkdir(parents=True, exist_ok=True)
    blob = serialization.to_bytes(predictor.params)
    atomic_write_bytes(d / "params.msgpack", blob)
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "cpjax_version": __version__,
        "model_config": predictor.cfg.to_dict(),
        "params_sha256": hashlib.sha256(blob).hexdigest(),
        "extra": extra or {},
    }
    atomic_write_json(d / "predictor.json", meta)  # last: it vouches for the params file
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
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{meta_path} is not valid JSON ({e}).") from e
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(f"{meta_path} is not a cpjax predictor checkpoint.")
    if int(meta.get("format_version", 0)) > FORMAT_VERSION:
        raise ValueError(
            f"{d} was written by a newer cpjax (format {meta['format_version']}); upgrade."
        )
    try:
        cfg = LSTMConfig(**meta["model_config"])
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{meta_path}: bad model config ({e}).") from e
    template = LSTMPredictor.init_params(cfg, jax.random.key(0), num_agents)
    blob = params_path.read_bytes()
    want_sha = meta.get("params_sha256")
    if want_sha is not None and hashlib.sha256(blob).hexdigest() != want_sha:
        raise ValueError(
            f"{params_path} does not match {meta_path.name} (its SHA-256 differs from the "
            "one recorded at save time): the checkpoint is corrupt or from two different "
            "saves. Retrain or restore it."
        )
    try:
        params = serialization.from_bytes(template, blob)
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
