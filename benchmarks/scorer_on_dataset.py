"""How well an exported scorer predicts the labels of a dataset split: per-head AUROC, F1 and positive rate, over
the split and per object class.

Made to answer one question without a GPU: how far the shipped scorers, trained on earlier labels, rank the labels
of a remade dataset (e.g. the pickable label's regrasp test against the approach test the shipped pickable models
learned). It runs the training code's jitted evaluation step on JAX's default device (batches of ``--batch``; on 2 CPU
cores ~500 samples/s, so a 12 k-sample validation split takes about 25 s).

Usage: ``python benchmarks/scorer_on_dataset.py DATA [--scorer DIR] [--split val|test] [--batch N] [--json FILE]``
(``--scorer`` defaults to the shipped scorer of the dataset's kind and gripper under ``assets/scorers/``).
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

from learn import metrics
from learn.scorer import Scorer
from learn.train import batch_inputs, batch_targets, make_steps
from rbcore.dataset import SPLITS
from rbcore.dataset_loader import ShardDataset
from rbcore.errors import RbError


def score_split(scorer: Scorer, data: ShardDataset) -> dict:
    """Per-head metrics of ``scorer`` on every sample of ``data``, over all and per class."""
    if data.kind != scorer.kind:
        raise SystemExit(f"{data.root} is a {data.kind!r} dataset, the scorer a {scorer.kind!r} one")
    if tuple(data.classes) != tuple(scorer.classes):
        raise SystemExit(f"class lists differ: dataset {list(data.classes)}, scorer {list(scorer.classes)}")
    _, _, eval_step = make_steps(scorer.spec, 1e-3, 0.0)
    probs, labels, classes = [], [], []
    for batch in data:
        targets = batch_targets(batch, scorer.kind)
        p, _, _ = eval_step(scorer.params, batch_inputs(batch), targets)
        probs.append(np.asarray(p))
        labels.append(np.asarray(targets[0]) > 0.5)
        classes.append(np.asarray(batch.class_id))
    if not probs:
        raise SystemExit(f"the {data.split} split of {data.root} is empty")
    P, Y, C = np.concatenate(probs), np.concatenate(labels), np.concatenate(classes)
    heads = scorer.spec.heads

    def table(mask: np.ndarray) -> dict:
        return {h: metrics.binary_metrics(Y[mask, i], P[mask, i])._asdict() for i, h in enumerate(heads)}

    return {
        "samples": len(Y),
        "heads": table(np.ones(len(Y), bool)),
        "per_class": {
            name: {"samples": int(mask.sum()), **table(mask)}
            for name, mask in ((name, np.equal(C, k)) for k, name in enumerate(scorer.classes))
            if mask.any()
        },
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("data", help="dataset folder (rb generate pickable|reorientable)")
    p.add_argument("--scorer", default=None, help="exported scorer folder (default: the shipped one)")
    p.add_argument("--split", default="val", choices=SPLITS)
    p.add_argument("--batch", type=int, default=512)
    p.add_argument("--json", default=None, help="also write the result here")
    a = p.parse_args(argv)
    if a.batch < 1:
        p.error("--batch must be >= 1")
    try:
        data = ShardDataset(a.data, a.split, a.batch)
        data.check()
        gripper = data.manifest["gripper"]
        scorer = Scorer.load(a.scorer, kind=data.kind, gripper=gripper)
    except RbError as e:
        raise SystemExit(f"error: {e}") from None
    t0 = time.perf_counter()
    out = score_split(scorer, data)
    out = {
        "benchmark": "scorer_on_dataset",
        "data": str(Path(a.data)),
        "data_code_version": data.manifest.get("code_version"),
        "split": a.split,
        "scorer": a.scorer or f"assets/scorers/{data.kind}_{gripper}",
        "scorer_meta": {k: scorer.meta.get(k) for k in ("code_version", "trained_code_version", "step")},
        "seconds": round(time.perf_counter() - t0, 1),
        **out,
    }
    text = json.dumps(out, indent=1)
    print(text)
    if a.json:
        Path(a.json).write_text(text + "\n")


if __name__ == "__main__":
    main()
