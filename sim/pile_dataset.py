"""Pile datasets on disk: ``<out>/train/pile_<seed>.json``, ``<out>/eval/pile_<seed>.json`` and a manifest.

Train seeds are ``0 .. n_train-1``; evaluation seeds start at ``max(1000, n_train)`` so the default 1,200
piles give train seeds 0-999 and evaluation seeds 1000-1199 (disjoint by construction). Reruns are resumable:
piles already on disk (and readable) are kept; a folder holding another config's piles is refused.
"""

import json
import re
import time
from collections.abc import Iterable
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


_PILE_RE = re.compile(r"^pile_(\d+)\.json$")


def find(pile_dir: Path, seed: int) -> Path | None:
    """The file of the pile of ``seed`` in a pile folder (any split), or None."""
    hits = sorted(Path(pile_dir).glob(f"*/pile_{seed:06d}.json"))
    return hits[0] if hits else None


def seeds_on_disk(pile_dir: Path) -> set[int]:
    """The seeds of the pile files in a pile folder (any split); one directory listing per split."""
    return {int(m.group(1)) for p in Path(pile_dir).glob("*/pile_*.json") if (m := _PILE_RE.match(p.name)) is not None}


def seed_ranges(seeds: Iterable[int], most: int = 12) -> str:
    """Seeds as sorted ranges, e.g. ``"0-49, 52, 1000-1049"``; past ``most`` ranges, a count of the rest."""
    runs: list[list[int]] = []
    for s in sorted(set(seeds)):
        if runs and s == runs[-1][1] + 1:
            runs[-1][1] = s
        else:
            runs.append([s, s])
    text = ", ".join(f"{a}-{b}" if b > a else str(a) for a, b in runs[:most])
    return text + (f", ... ({len(runs) - most} more ranges)" if len(runs) > most else "")


def covering_arguments(seeds: Iterable[int]) -> str:
    """``--n N --eval-fraction F`` of ``rb generate piles`` whose splits (:func:`split_seeds`) hold every seed.

    Seeds below :data:`EVAL_SEED_START` become train piles and the others evaluation piles, as in a default
    folder, so that a rerun on that folder keeps the piles already there (should the printed fraction round
    to other splits, all become train piles).
    """
    seeds = sorted(set(seeds))
    low = [s for s in seeds if s < EVAL_SEED_START]
    high = [s for s in seeds if s >= EVAL_SEED_START]
    n_train = low[-1] + 1 if low else 1
    n_eval = high[-1] - EVAL_SEED_START + 1 if high else 0
    n = n_train + n_eval
    fraction = f"{n_eval / n:.6g}"
    got = split_seeds(n, float(fraction))
    if set(seeds) <= set(got["train"]) | set(got["eval"]):
        return f"--n {n} --eval-fraction {fraction}"
    return f"--n {seeds[-1] + 1} --eval-fraction 0"


def require(pile_dir: Path, seeds: Iterable[int], alternative: str = "") -> None:
    """Raises :class:`SceneError` unless a pile folder holds every one of ``seeds``: before any work, not when a
    worker first needs a missing pile.

    The message lists the missing seeds (as ranges) and the ``rb generate piles`` command that adds them;
    ``alternative`` (e.g. "or ...") is appended to it.
    """
    seeds = sorted(set(int(s) for s in seeds))
    pile_dir = Path(pile_dir)
    missing = sorted(set(seeds) - seeds_on_disk(pile_dir)) if pile_dir.is_dir() else seeds
    if not missing:
        return
    where = f"{pile_dir}" if pile_dir.is_dir() else f"{pile_dir} (no such folder)"
    raise SceneError(
        f"{len(missing)} of the {len(seeds)} piles needed are missing from {where}: seeds {seed_ranges(missing)}; "
        f"generate them with `rb generate piles --out {pile_dir} {covering_arguments(missing)}` and the pile "
        f"config of the piles there (those already there are kept){', ' + alternative if alternative else ''}"
    )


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
