"""Validation metrics of the scorers and their record: the metric types, AUROC and F1, the rows of ``metrics.jsonl``
and the learning-curve plot.

This is numpy (and matplotlib) only: :mod:`learn.train` computes the predictions with JAX and hands them here, so the
metrics can be checked, and a run's record read back, without building a model.
"""

import json
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np


class HeadMetrics(NamedTuple):
    """Validation metrics of one validity head (threshold 0.5 for accuracy and F1)."""

    accuracy: float
    f1: float
    auroc: float
    positive_rate: float


class EvalMetrics(NamedTuple):
    """Validation metrics at one step.

    Attributes:
      step: Training step.
      epoch: Epochs completed.
      train_loss: Mean training loss over the epoch's steps (this process's steps).
      val_loss: Mean validation loss.
      heads: Head name -> metrics.
      length_l1: Mean |predicted - true| length (rad) over reorientable positives (None for pickable).
    """

    step: int
    epoch: int
    train_loss: float
    val_loss: float
    heads: dict[str, HeadMetrics]
    length_l1: float | None

    def flat(self) -> dict[str, float | int | None]:
        """``{"step", "epoch", "train/loss", "val/loss", "val/<head>/<metric>", "val/length_l1"}``."""
        out: dict[str, float | int | None] = {
            "step": self.step,
            "epoch": self.epoch,
            "train/loss": self.train_loss,
            "val/loss": self.val_loss,
        }
        for h, m in self.heads.items():
            out.update({f"val/{h}/{k}": v for k, v in m._asdict().items()})
        if self.length_l1 is not None:
            out["val/length_l1"] = self.length_l1
        return out


def auroc(labels: np.ndarray, scores: np.ndarray) -> float:
    """Area under the ROC curve (Mann-Whitney U with mid-ranks for ties); NaN if one class is absent."""
    labels = np.asarray(labels, bool).reshape(-1)
    scores = np.asarray(scores, float).reshape(-1)
    n_pos, n_neg = int(labels.sum()), int((~labels).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    order = np.argsort(scores, kind="mergesort")
    sorted_scores = scores[order]
    ranks = np.empty(len(scores))
    ranks[order] = np.arange(1, len(scores) + 1)
    # Ties share the mean of their ranks.
    _, start, counts = np.unique(sorted_scores, return_index=True, return_counts=True)
    for s, c in zip(start, counts, strict=True):
        if c > 1:
            ranks[order[s : s + c]] = s + (c + 1) / 2
    return float((ranks[labels].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def binary_metrics(labels: np.ndarray, probs: np.ndarray) -> HeadMetrics:
    """Accuracy, F1 (0 when there are no predicted or true positives), AUROC and the positive rate."""
    labels = np.asarray(labels, bool)
    pred = np.asarray(probs) >= 0.5
    tp = int((pred & labels).sum())
    denom = int(pred.sum() + labels.sum())
    return HeadMetrics(
        accuracy=float((pred == labels).mean()) if len(labels) else float("nan"),
        f1=2 * tp / denom if denom else 0.0,
        auroc=auroc(labels, probs),
        positive_rate=float(labels.mean()) if len(labels) else float("nan"),
    )


def read_metrics(path: Path, upto_step: int) -> list[dict[str, Any]]:
    """The rows of a ``metrics.jsonl`` up to and including step ``upto_step`` (none if the file is missing)."""
    if not path.exists():
        return []
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [r for r in rows if r["step"] <= upto_step]


def plot_curves(rows: list[dict[str, Any]], path: Path) -> None:
    """Learning curves (losses; AUROC per head) from metrics rows to a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [r["step"] for r in rows]
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 4))
    for key in ("train/loss", "val/loss"):
        ax0.plot(steps, [r[key] for r in rows], marker="o", label=key)
    ax0.set_xlabel("step")
    ax0.set_ylabel("loss")
    ax0.legend()
    for key in sorted(k for k in rows[-1] if k.endswith("/auroc")):
        ax1.plot(steps, [r[key] for r in rows], marker="o", label=key)
    ax1.set_xlabel("step")
    ax1.set_ylabel("validation AUROC")
    ax1.set_ylim(0.0, 1.0)
    ax1.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
