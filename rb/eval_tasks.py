"""The tasks of ``rb eval``: task seeds, the evaluation pile and target of each, and the piles' config check.

The run loop reads every pile an evaluation uses through :func:`existing_pile` (and sends it to the workers, which
need no access to its files), so that each is checked against today's pile config the same way; a pile the folder
lacks is simulated by a worker (:func:`task_worker`) and saved by the run loop.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rbcore.errors import ConfigError, SceneError
from sim.pile_dataset import EVAL_SEED_START

N_TASK_SEEDS = 200
FIRST_EVAL_PILE = EVAL_SEED_START  # task seed s uses evaluation pile FIRST_EVAL_PILE + s


@dataclass(frozen=True)
class EvalTask:
    """One task of the evaluation set.

    Attributes:
      task_seed: 0-199.
      face: Goal face.
      pile_seed: The evaluation pile (``1000 + task_seed``).
      target: Index of the target among the pile's objects.
      target_class: Its class.
    """

    task_seed: int
    face: str
    pile_seed: int
    target: int
    target_class: str

    @property
    def name(self) -> str:
        """``SEED:FACE`` with the task seed (not the pile seed)."""
        return f"{self.task_seed}:{self.face}"


def parse_task_seeds(text: str) -> tuple[int, ...]:
    """Task seeds from ``A:B`` (seeds A .. B-1), ``A`` (one seed) or a comma-separated list of both (``0:50,120,133``),
    within 0-199, sorted and each once; raises ConfigError otherwise."""
    seeds: set[int] = set()
    for item in text.split(","):
        parts = item.strip().split(":")
        try:
            if len(parts) == 1:
                lo, hi = int(parts[0]), int(parts[0]) + 1
            elif len(parts) == 2:
                lo, hi = int(parts[0]), int(parts[1])
            else:
                raise ValueError
        except ValueError:
            raise ConfigError(
                f"bad task seeds {text!r}: expected A:B (seeds A..B-1), A, or a comma-separated list of them, "
                "e.g. 0:200 or 3,17,40:45"
            ) from None
        if not 0 <= lo < hi <= N_TASK_SEEDS:
            raise ConfigError(f"task range {item!r} is outside 0:{N_TASK_SEEDS} (task seeds 0-{N_TASK_SEEDS - 1})")
        seeds.update(range(lo, hi))
    return tuple(sorted(seeds))


def describe_task_seeds(seeds: tuple[int, ...]) -> str:
    """Runs of consecutive seeds as ``A-B``, comma-separated (``0-49, 120, 133-134``)."""
    runs: list[list[int]] = []
    for s in seeds:
        if runs and s == runs[-1][1] + 1:
            runs[-1][1] = s
        else:
            runs.append([s, s])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


def _pile_path(folder: Path, seed: int) -> Path:
    return folder / "eval" / f"pile_{seed:06d}.json"


def existing_pile(pile_seed: int, pile_dir: str | None, own_dir: str):
    """A pile from the given pile folder, or from ``own_dir`` if it was saved there; None if neither has it."""
    from sim import pile as pile_lib
    from sim import task

    if pile_dir is not None:
        return _same_pile_config(task.load_or_make_pile(pile_seed, Path(pile_dir)), pile_dir)
    path = _pile_path(Path(own_dir), pile_seed)
    if path.is_file():
        return _same_pile_config(pile_lib.Pile.load(path), own_dir)
    return None


def save_own_pile(p, own_dir: str) -> None:
    """Saves a pile simulated for the evaluation into ``own_dir`` (where :func:`existing_pile` looks)."""
    p.save(_pile_path(Path(own_dir), p.seed))


def load_pile(pile_seed: int, pile_dir: str | None, own_dir: str):
    """A pile from the given pile folder, or from ``own_dir`` (simulated and saved there the first time)."""
    from sim import pile as pile_lib

    p = existing_pile(pile_seed, pile_dir, own_dir)
    if p is None:
        p = pile_lib.simulate_pile(pile_seed)
        save_own_pile(p, own_dir)
    return p


@functools.cache
def pile_config() -> dict[str, Any]:
    """Today's pile config (:func:`sim.pile.default_config`) as plain JSON types: what the piles must be made with."""
    from sim import pile as pile_lib

    return pile_lib.config_dict(pile_lib.default_config())


def _same_pile_config(p, folder: str):
    """The pile, if it was simulated with today's pile config (:func:`pile_config`); else ConfigError."""
    now = pile_config()
    differ = sorted(k for k in now.keys() | p.config.keys() if now.get(k) != p.config.get(k))
    if differ:
        raise ConfigError(
            f"pile {p.seed} in {folder} was simulated with another pile config ({', '.join(differ)} differ); "
            "remake the piles or use another --out"
        )
    return p


def task_worker(seed: int, pile) -> tuple[dict[str, Any], Any]:
    """Target of one task seed in its pile, which the run loop read (``pile``) or this worker simulates (None).

    Returns:
      The task's row, and the pile if it was simulated here (for the run loop to save), else None.
    """
    from sim import pile as pile_lib
    from sim import shelf, task

    pile_seed = FIRST_EVAL_PILE + seed
    simulated = pile is None
    p = pile_lib.simulate_pile(pile_seed) if simulated else pile
    new = p if simulated else None
    try:
        target = task.choose_target(p, task.Task(pile_seed, shelf.FACES[0]))
    except SceneError as e:
        return {"task_seed": seed, "pile_seed": pile_seed, "error": str(e)}, new
    return {"task_seed": seed, "pile_seed": pile_seed, "target": target, "target_class": p.classes[target]}, new
