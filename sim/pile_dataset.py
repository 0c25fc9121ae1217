"""Pile datasets on disk: ``<out>/train/pile_<seed>.json``, ``<out>/eval/pile_<seed>.json`` and a manifest.

Train seeds are ``0 .. n_train-1``; evaluation seeds start at ``max(1000, n_train)`` so the default 1,200
piles give train seeds 0-999 and evaluation seeds 1000-1199 (disjoint by construction). Reruns are resumable:
piles already on disk (and readable) are kept; a folder holding another config's piles is refused.
"""

import json
import time
from pathlib import Path

from ml_collections import ConfigDict

from rbcore.errors import SceneError
from rbcore.version import code_version
from sim import pile as pile_lib

EVAL_SEED_START = 1000
MANIFEST = "manifest.json"


def split_seeds(n: int, eval_fraction: float) -> dict[str, list[int]]:
    """Disjoint train / eval seeds for ``n`` piles."""
    if n < 1:
        raise SceneError(f"--n must be >= 1, got {n}")
    if not 0.0 <= eval_fraction < 1.0:
        raise SceneError(f"eval fraction must be in [0, 1), got {eval_fraction}")
    n_eval = round(n * eval_fraction)
    n_train = n - n_eval
    start = max(EVAL_SEED_START, n_train)
    return {"train": list(range(n_train)), "eval": list(range(start, start + n_eval))}


def pile_path(out: Path, split: str, seed: int) -> Path:
    """Where the pile of ``seed`` lives."""
    return Path(out) / split / f"pile_{seed:06d}.json"


def _check_manifest(out: Path, config_json: dict) -> None:
    path = out / MANIFEST
    if not path.exists():
        if out.exists() and any(p for p in out.iterdir() if p.name not in ("train", "eval")):
            raise SceneError(f"{out} holds other files and no pile manifest; choose an empty or new folder")
        return
    try:
        old = json.loads(path.read_text())
    except ValueError as e:
        raise SceneError(f"{path} is not a pile manifest ({e}); choose another --out") from e
    if old.get("kind") != "piles" or old.get("config") != config_json:
        raise SceneError(
            f"{out} holds another run's data (different kind or pile config); choose another --out or delete it"
        )


def generate(out: Path, n: int, config: ConfigDict, workers: int | None = None, eval_fraction: float = 1 / 6) -> dict:
    """Generates (or completes) a pile dataset; returns a summary dict (also stored in the manifest)."""
    out = Path(out)
    pile_lib.validate_config(config)
    cj = pile_lib.config_dict(config)
    _check_manifest(out, cj)
    splits = split_seeds(n, eval_fraction)
    out.mkdir(parents=True, exist_ok=True)
    manifest = {
        "kind": "piles",
        "config": cj,
        "splits": {k: [v[0], v[-1] + 1] if v else [] for k, v in splits.items()},
        "code_version": code_version(),
    }
    (out / MANIFEST).write_text(json.dumps(manifest, indent=1))
    todo: list[tuple[int, Path]] = []
    for split, seeds in splits.items():
        for s in seeds:
            p = pile_path(out, split, s)
            try:
                if pile_lib.Pile.load(p).seed == s:
                    continue
            except SceneError:
                pass
            todo.append((s, p))
    t0 = time.perf_counter()
    piles = pile_lib.generate_piles([s for s, _ in todo], config, [p for _, p in todo], workers=workers)
    seconds = time.perf_counter() - t0
    summary = {
        **manifest,
        "generated": len(piles),
        "kept_from_before": n - len(todo),
        "seconds": round(seconds, 2),
        "piles_per_s": round(len(piles) / seconds, 2) if piles else None,
        "unsettled": sum(not p.settled for p in piles),
        "discarded_objects": sum(len(p.discarded) for p in piles),
    }
    (out / MANIFEST).write_text(json.dumps({**manifest, "last_run": summary}, indent=1))
    return summary
