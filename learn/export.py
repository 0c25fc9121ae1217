"""Export of a training checkpoint to a self-contained scorer folder (``rb export``); see :mod:`learn.scorer`."""

import hashlib
import json
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp
from flax import serialization

from learn.models import ModelSpec
from learn.scorer import (
    FORMAT,
    FORMAT_VERSION,
    LABELS_COLLISION_BEFORE_THE_FIELD,
    META_FILE,
    WEIGHTS_FILE,
    check_params,
)
from learn.train import checkpoint_dir
from rbcore.errors import ModelError
from rbcore.version import code_version


def export(checkpoint: str | Path, out: str | Path) -> Path:
    """Writes ``scorer.json`` and ``weights.msgpack`` of a checkpoint into ``out``.

    Args:
      checkpoint: A step folder ``<workdir>/checkpoints/<step>``, or a workdir (its best checkpoint, else the
        latest), or its ``checkpoints/`` folder (the latest).
      out: Output folder (created; existing scorer files are replaced).

    Returns:
      The step folder exported.
    """
    step_dir = checkpoint_dir(checkpoint)
    info_path = step_dir / "config" / "metadata"
    try:
        info = json.loads(info_path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ModelError(f"cannot read the checkpoint config {info_path}: {e}") from None
    spec = ModelSpec.from_json(info["model"])
    state = ocp.StandardCheckpointer().restore((step_dir / "state").absolute())
    params = jax.tree.map(np.asarray, state["params"])
    check_params(spec, params, str(step_dir))
    blob = serialization.msgpack_serialize(params)
    workdir = step_dir.parent.parent
    metrics = None
    if (workdir / "metrics.jsonl").is_file():
        rows = [json.loads(x) for x in (workdir / "metrics.jsonl").read_text().splitlines() if x.strip()]
        metrics = next((r for r in rows if r["step"] == int(step_dir.name)), None)
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "kind": spec.kind,
        "gripper": info["gripper"],
        "robot_collision": info.get("robot_collision", LABELS_COLLISION_BEFORE_THE_FIELD),
        "classes": info["classes"],
        "model": spec.to_json(),
        "code_version": code_version(),
        "trained_code_version": info.get("code_version"),
        "checkpoint": str(step_dir),
        "step": int(step_dir.name),
        "val_metrics": metrics,
        # The exported scorer a fine-tuning run started from (rb train --config.init_from), else absent.
        **({"init_from": info["init_from"]} if info.get("init_from") else {}),
        "freeze_encoder": bool(info.get("train", {}).get("freeze_encoder", False)),
        "weights": WEIGHTS_FILE,
        "weights_sha256": hashlib.sha256(blob).hexdigest(),
    }
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / WEIGHTS_FILE).write_bytes(blob)
    (out / META_FILE).write_text(json.dumps(meta, indent=1) + "\n")
    return step_dir
