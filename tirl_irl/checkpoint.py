"""Checkpoints: weights as a safetensors state dict plus JSON metadata. Loading never unpickles code.

A checkpoint directory holds ``weights.safetensors`` and ``cost.json``. Each file is written to a temporary
file and renamed into place; ``cost.json`` goes last and records the SHA-256 of the weights, so a directory
with a half-written or foreign weights file is refused.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from tirl_envs import same_task
from tirl_envs.demos import atomic_write_bytes
from tirl_envs.version import provenance
from tirl_irl import costs as costs_mod
from tirl_irl.costs import Cost
from tirl_irl.rules import check_settings

FORMAT = "tirl-cost"
FORMAT_VERSION = 2  # 2: tirl 1.0's training record (TrainSettings); 1: tirl 0.x
WEIGHTS = "weights.safetensors"
META = "cost.json"


def save(cost: Cost, directory: str | os.PathLike) -> Path:
    """Write a checkpoint (safetensors weights + JSON metadata) atomically; metadata last."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    blob = st_save({k: v.detach().contiguous().cpu() for k, v in cost.state_dict().items()})
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        **provenance(),
        "cost": cost.name,
        "hyperparameters": cost.hyperparameters(),
        "base_horizon": cost.base_horizon,
        "keypoint_dim": cost.keypoint_dim,
        "env_id": cost.env_id,
        "training": cost.training_info,
        "weights_sha256": hashlib.sha256(blob).hexdigest(),
    }
    atomic_write_bytes(d / WEIGHTS, blob)
    atomic_write_bytes(d / META, json.dumps(meta, indent=2).encode())
    return d


def load_cost(directory: str | os.PathLike, *, env_id: str | None = None) -> Cost:
    """Load a cost saved by ``save``. With ``env_id``, refuse a cost trained on another env."""
    d = Path(directory)
    if not (d / META).is_file():
        raise ValueError(f"{d}: not a tirl cost checkpoint (no {META})")
    try:
        meta = json.loads((d / META).read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{d / META}: corrupt metadata ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(
            f"{d}: not a tirl cost checkpoint (format {meta.get('format') if isinstance(meta, dict) else None!r})"
        )
    if meta.get("format_version") != FORMAT_VERSION:
        hint = (
            ": it was written by tirl 0.x, whose training record 1.0 does not read; retrain it"
            if meta.get("format_version") == 1
            else ""
        )
        raise ValueError(
            f"{d}: checkpoint format version {meta.get('format_version')!r}; this tirl reads {FORMAT_VERSION}{hint}"
        )
    if env_id is not None and meta.get("env_id") is not None and not same_task(meta["env_id"], env_id):
        raise ValueError(f"{d}: this cost was trained on {meta['env_id']!r}, not {env_id!r}")
    if not (d / WEIGHTS).is_file():
        raise ValueError(f"{d}: missing {WEIGHTS}")
    blob = (d / WEIGHTS).read_bytes()
    if hashlib.sha256(blob).hexdigest() != meta.get("weights_sha256"):
        raise ValueError(f"{d / WEIGHTS}: weights do not match the checkpoint's recorded hash (corrupt or replaced)")
    training = meta.get("training") or {}
    if not isinstance(training, dict):
        raise ValueError(f"{d / META}: 'training' must be an object of training settings, got {training!r}")
    if not isinstance(meta.get("hyperparameters", {}), dict):
        raise ValueError(f"{d / META}: 'hyperparameters' must be an object, got {meta.get('hyperparameters')!r}")
    try:
        state = st_load(blob)
    except Exception as e:  # safetensors raises its own SafetensorError for a foreign or damaged file
        raise ValueError(f"{d / WEIGHTS}: not a readable safetensors file ({type(e).__name__}: {e})") from None
    try:
        cost = costs_mod.make(
            meta["cost"],
            keypoint_dim=int(meta["keypoint_dim"]),
            base_horizon=float(meta["base_horizon"]),
            **meta.get("hyperparameters", {}),
        )
        want = cost.state_dict()
        if set(state) != set(want):
            raise ValueError(f"{d / WEIGHTS} holds tensors {sorted(state)}; a {meta['cost']} cost has {sorted(want)}")
        cost.load_state_dict(state, strict=True)
    except (KeyError, TypeError, RuntimeError, ValueError) as e:
        text = " ".join(str(e).split())  # torch's message spans lines; the CLI's error is one
        raise ValueError(f"{d}: checkpoint does not match its cost type ({type(e).__name__}: {text})") from None
    bad = [k for k, v in state.items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if bad:
        raise ValueError(f"{d / WEIGHTS}: weights {bad} contain NaN or inf; the cost cannot be used")
    if training:
        check_settings(training, where=str(d / META))
    cost.env_id = meta.get("env_id")
    cost.training_info = training
    return cost
