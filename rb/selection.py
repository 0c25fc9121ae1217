"""Learned selection of reorientation poses (the paper's Sec. IV-C): the scorers rank the candidates.

1. **Candidates**: the 10 x 8 grid x the 512 Euler orientations over the free reorientation area
   (:mod:`plan.candidates`), one orientation per distinct rotation (208 of the 512).
2. **Pickable**: ``n_goal_grasps`` goal grasps spread over the goal's visible surface (farthest-point order); a
   candidate's score is the mean pickable probability over them; the ``top_pickable`` best are kept. With
   ``use_pickable`` off (an ablation) as many candidates are drawn at random instead.
3. **Reorientable**: the pile grasps the caller found pickable (whether a pile grasp can be picked does not depend
   on the candidate, so it is checked exactly, once, rather than predicted), up to ``n_pick_grasps`` of them, x the
   kept candidates; a pair's validity is graspable x placable x reorientable; a candidate's validity is that of its
   best grasp. The ``top_k`` best candidates (by validity; with ``rank = "joint"``, or ``"widen"`` when none of
   them is valid, by validity x pickability over more candidates) are kept and, with ``use_length``, tried in the
   order of their predicted trajectory length (the paper's rule; the released code left the length head unused
   and tried them by validity).
4. **Regrasp screen** (``screen_regrasp``, beyond the paper): the ``screen_pool`` best candidates by validity are
   returned instead, and the method (:func:`rb.reorient_methods.plan_reorientbot`) settles each in the labels' drop
   world, in that order, keeping it only when one of its best-rated goal grasps passes the regrasp label's test from
   that rest, until ``top_k`` are kept (:func:`trying_order` then orders those); what the pickable scorer got wrong
   is caught before the robot moves.

The model inputs are those of data generation (:mod:`rb.datagen`): the scene heightmap *with* the target, the
target's class and initial pose, the candidate pose, and a grasp as its point and suction axis (the negated surface
normal) in the object frame. Scoring costs grow with candidates x goal grasps, so fewer goal grasps than the
paper's 32, spread over the surface, keep the selection within its latency budget on one CPU core (timings:
docs/BENCHMARKS.md, "Results on the kept tasks (3 run seeds)", scoring time).
"""

from __future__ import annotations

import functools
import time
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np
from ml_collections import ConfigDict

from plan import candidates as cand_lib
from plan.grasps import GraspSet
from rbcore.errors import ConfigError, ModelError
from sim.grippers import GripperSpec

RANKS = ("validity", "joint", "widen")


def default_config() -> ConfigDict:
    """Sizes of the selection (the paper's)."""
    c = ConfigDict()
    c.n_goal_grasps = 8  # the paper's 32 cost several times as much scoring (docs/BENCHMARKS.md, scoring time)
    c.top_pickable = 1000
    # How the kept candidates are ranked: "validity" (the paper's: the reorientable validity of the best pile
    # grasp), "joint" (that validity x the mean pickable probability, over the widen_pickable best by
    # pickability), or "widen" (the paper's, unless no candidate of the top_pickable reaches widen_below validity:
    # then "joint"). Among the top_pickable best by pickability (all near 1 on many tasks) none may be placable
    # with the pile grasps at hand: a box grasped on its top face cannot be put down top face down. "widen" won
    # 9 / 9 tasks and lost none against "validity" on task seeds 0-59 (I / L; docs/BENCHMARKS.md, "Placable").
    c.rank = "widen"
    c.widen_below = 0.1
    c.widen_pickable = 4000
    c.use_pickable = True  # off: top_pickable candidates drawn at random (the ablation of the pickable filter)
    c.n_pick_grasps = 32
    c.top_k = 10
    c.use_length = True
    # Before a pose is planned, its predicted rest (the labels' drop) is screened for a regrasp to the goal with up
    # to screen_goal_grasps of its best-rated goal grasps (plan.labels.regrasp_label): the screen_pool best by
    # validity are screened in that order until top_k pass; off: the paper's rule (the top_k best, unscreened).
    c.screen_regrasp = True
    c.screen_goal_grasps = 8
    c.screen_pool = 96
    # While none of a block of screen_pool has passed, the next block is screened, up to screen_pool_max in all
    # (a class with few regrasp-feasible rests, the drill, has none in its first 96 on many tasks). Off by default
    # (= screen_pool): 480 (the variant reorientbot_wide_screen) turned few fallbacks into successes at more than
    # twice the search time on those tasks (docs/BENCHMARKS.md, "The drill's regrasps").
    c.screen_pool_max = 96
    # When no pose of the pool passes the screen: plan the top_k best by validity unscreened (the paper's rule)
    # rather than give up; the screen's 8 goal grasps and predicted rest are not the regrasp's 20 and real rest.
    c.screen_fallback = True
    # Where the search with the primitives' IK restarts finds no pickable pile grasp, or no pose that passes the
    # regrasp screen and plans, it is repeated with this many (rb.reorient_methods.plan_reorientbot); <= the
    # primitives' ik_restarts: no retry.
    c.retry_restarts = 32
    c.retry_screen_pool = 32  # poses the retry screens (its IK effort makes each screen dearer)
    # Reorientations one task may execute (rb.pipeline.run_task): 1 is the paper's method; with more, a regrasp that
    # does not plan after a reorientation is followed by another reorientation of the object from where it rests
    # (the variant reorientbot_twice), chosen and planned the same way.
    c.max_reorientations = 1
    c.scorers = ""  # folder holding pickable_<gripper>/ and reorientable_<gripper>/; empty: assets/scorers
    return c


@dataclass(frozen=True)
class Selection:
    """The chosen candidates, in the order they are tried (with the regrasp screen: the pool, by validity).

    Attributes:
      poses: (K, 7) candidate poses.
      pick_order: (K, G) pile-grasp indices per candidate, best validity first.
      goal_order: (K, H) goal-grasp indices per candidate, best pickable probability first.
      pickable: (K,) mean pickable probability.
      validity: (K,) best graspable x placable x reorientable probability.
      length: (K,) predicted trajectory length (rad) of the best grasp.
      all_poses: (N, 7) every candidate scored.
      all_pickable: (N,) their mean pickable probability (for pictures of the selection).
      scoring_time: Wall-clock seconds of the two scorers.
      widened: Whether the candidates were ranked jointly over ``widen_pickable`` (``rank`` "joint", or "widen"
        after none of the ``top_pickable`` reached ``widen_below``).
    """

    poses: np.ndarray
    pick_order: np.ndarray
    goal_order: np.ndarray
    pickable: np.ndarray
    validity: np.ndarray
    length: np.ndarray
    all_poses: np.ndarray
    all_pickable: np.ndarray
    scoring_time: float
    widened: bool = False

    def take(self, rows: Sequence[int]) -> Selection:
        """The selection of these rows only (e.g. in the order they were tried), every candidate kept."""
        r = np.asarray(rows, dtype=int)
        return replace(
            self,
            poses=self.poses[r],
            pick_order=self.pick_order[r],
            goal_order=self.goal_order[r],
            pickable=self.pickable[r],
            validity=self.validity[r],
            length=self.length[r],
        )


def scorer_dir(kind: str, gripper: GripperSpec, folder: str = "") -> Path:
    """Where the ``kind`` scorer of a gripper is read from: ``folder/<kind>_<gripper>``, or the shipped default
    (:func:`learn.scorer.default_dir`) when ``folder`` is empty."""
    from learn.scorer import default_dir

    return Path(folder) / f"{kind}_{gripper.name}" if folder else default_dir(kind, gripper)


@functools.lru_cache(maxsize=8)
def load_scorers(gripper: GripperSpec, folder: str = ""):
    """(pickable, reorientable) :class:`learn.scorer.Scorer` of a gripper, from ``folder`` or the shipped defaults.

    Raises ModelError naming the kind and gripper of a folder that holds another (see ``Scorer.load``), and, for a
    folder without one of the two scorers, the commands that make it.
    """
    from learn.scorer import META_FILE, Scorer

    if not folder:
        return Scorer.load(kind="pickable", gripper=gripper), Scorer.load(kind="reorientable", gripper=gripper)
    root = Path(folder)
    out = []
    for kind in ("pickable", "reorientable"):
        path = scorer_dir(kind, gripper, folder)
        if not (path / META_FILE).is_file():
            raise ModelError(
                f"no {kind} scorer for the {gripper.name} gripper in {root} (looked for {path / META_FILE}); make it "
                f"with `rb train --config configs/{kind}.py --workdir W` and `rb export W --out {path}`"
            )
        out.append(Scorer.load(path, kind=kind, gripper=gripper))
    return tuple(out)


def scorer_world_mismatch(gripper: GripperSpec, folder: str, robot_collision: str) -> str | None:
    """What is off, in one sentence, when the scorers of a gripper (``folder`` or the shipped ones) were trained on
    labels planned with another robot collision model than ``robot_collision``; None when they agree. Such scores
    describe another robot's reach: the method runs, but its labels no longer predict this world's execution."""
    off = [s for s in load_scorers(gripper, folder) if s.robot_collision != robot_collision]
    if not off:
        return None
    kinds = " and ".join(s.kind for s in off)
    return (
        f"the {kinds} scorer{'s' if len(off) > 1 else ''} of the {gripper.name} gripper "
        f"({folder or 'shipped'}) {'were' if len(off) > 1 else 'was'} trained on labels planned with the "
        f"{off[0].robot_collision!r} robot collision model, and this run plans with {robot_collision!r}; retrain "
        f"on data generated with --config.robot_collision={robot_collision} "
        f"(scripts/train_default_scorers.sh with GEN_ARGS=--config.robot_collision={robot_collision})"
    )


def warn_scorer_world(gripper: GripperSpec, config: ConfigDict) -> None:
    """Warns (not an error: the scores still rank) when the learned method's scorers of a pipeline ``config``
    (:func:`rb.pipeline.default_config`) were labelled in another robot's world (:func:`scorer_world_mismatch`)."""
    import warnings

    off = scorer_world_mismatch(gripper, str(config.methods.reorientbot.scorers), config.robot_collision)
    if off:
        warnings.warn(off, stacklevel=3)


def select(
    gripper: GripperSpec,
    class_name: str,
    scene_heightmap: np.ndarray,
    pile_heightmap: np.ndarray,
    T_world_obj: np.ndarray,
    goal: GraspSet,
    picks: GraspSet,
    rng: np.random.Generator,
    config: ConfigDict | None = None,
    pickable_picks: Sequence[int] | None = None,
) -> Selection | None:
    """Scores the reorientation candidates of a task and returns the ``top_k`` (None without candidates or grasps).

    Args:
      gripper: Gripper (picks the scorers).
      class_name: Target class.
      scene_heightmap: (128, 128) heightmap of the pile with the target (the models' input).
      pile_heightmap: (128, 128) heightmap without the target (the free reorientation area).
      T_world_obj: (7,) the target's pose in the pile.
      goal: Goal grasps (object frame).
      picks: Grasps on the target in the pile (object frame).
      rng: Draws the grasp subsets when there are more than the config's counts.
      config: :func:`default_config`.
      pickable_picks: Indices of the pile grasps that can be picked (None: all of them); only these are scored.
    """
    c = config or default_config()
    cands = cand_lib.reorientation_candidates(class_name, pile_heightmap, distinct=True)
    usable = np.arange(len(picks)) if pickable_picks is None else np.asarray(pickable_picks, dtype=int)
    if not len(cands) or not len(goal) or not len(usable):
        return None
    pickable, reorientable = load_scorers(gripper, str(c.scorers))
    t0 = time.perf_counter()
    gsel = spread_subset(goal.points, int(c.n_goal_grasps), rng)
    emb_p = pickable.encode_scene(scene_heightmap)
    n_c, n_g = len(cands.poses), len(gsel)
    P = np.asarray(
        pickable.score(
            emb_p,
            class_name,
            T_world_obj,
            np.repeat(cands.poses, n_g, axis=0),
            np.tile(goal.points[gsel], (n_c, 1)),
            np.tile(-goal.normals[gsel], (n_c, 1)),
        ).validity
    ).reshape(n_c, n_g)
    mean_p = P.mean(axis=1)
    by_pickable = np.argsort(-mean_p, kind="stable")
    n_keep = int(c.top_pickable)
    keep = by_pickable[:n_keep] if c.use_pickable else np.sort(rng.permutation(n_c)[:n_keep])
    wide = by_pickable[: int(c.widen_pickable)]  # what "joint" ranks, and "widen" when the kept have no valid one
    psel = usable[_subset(len(usable), int(c.n_pick_grasps), rng)]
    emb_r = reorientable.encode_scene(scene_heightmap)
    m = len(psel)

    def validity(keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n, m) validity and predicted length of the kept candidates x the pile grasps."""
        n = len(keep)
        s = reorientable.score(
            emb_r,
            class_name,
            T_world_obj,
            np.repeat(cands.poses[keep], m, axis=0),
            np.tile(picks.points[psel], (n, 1)),
            np.tile(-picks.normals[psel], (n, 1)),
        )
        return np.asarray(s.validity).reshape(n, m), np.asarray(s.length).reshape(n, m)

    joint = c.rank == "joint"
    if joint:
        keep = wide
    V, L = validity(keep)
    if c.rank == "widen" and c.use_pickable and V.max() < c.widen_below and len(keep) < n_c:
        joint, keep = True, wide
        V, L = validity(keep)
    best = V.argmax(axis=1)
    v_best = V[np.arange(len(keep)), best]
    rank = v_best * mean_p[keep] if joint else v_best
    top = np.argsort(-rank, kind="stable")[: int(c.screen_pool_max if c.screen_regrasp else c.top_k)]
    scoring = time.perf_counter() - t0
    rows = keep[top]
    sel = Selection(
        poses=cands.poses[rows],
        pick_order=psel[np.argsort(-V[top], axis=1, kind="stable")],
        goal_order=gsel[np.argsort(-P[rows], axis=1, kind="stable")],
        pickable=mean_p[rows],
        validity=v_best[top],
        length=L[top, best[top]],
        all_poses=cands.poses,
        all_pickable=mean_p,
        scoring_time=scoring,
        widened=joint,
    )
    # Unscreened, the top_k are planned in the paper's order; screened, the method orders what passes.
    return sel if c.screen_regrasp else sel.take(trying_order(sel, range(len(top)), bool(c.use_length)))


def trying_order(sel: Selection, rows: Sequence[int], use_length: bool) -> list[int]:
    """Rows of a selection (e.g. those that passed the regrasp screen, in validity order) in the order they are
    planned: by predicted trajectory length with ``use_length``, else as given."""
    rows = [int(r) for r in rows]
    return sorted(rows, key=lambda r: float(sel.length[r])) if use_length else rows


def spread_subset(points: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of ``k`` of the points (all if fewer) spread over them: a random first one, then each next the
    farthest from those chosen (farthest-point sampling), in that order."""
    n = len(points)
    if n <= k:
        return np.arange(n)
    chosen = [int(rng.integers(n))]
    dist = np.linalg.norm(points - points[chosen[0]], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(dist))
        chosen.append(i)
        dist = np.minimum(dist, np.linalg.norm(points - points[i], axis=1))
    return np.asarray(chosen)


def _subset(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """All of range(n) if n <= k, else k of them drawn without replacement (sorted)."""
    if n <= k:
        return np.arange(n)
    return np.sort(rng.choice(n, size=k, replace=False))


def position_scores(poses: np.ndarray, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct candidate positions (M, 2) (x, y) of poses (N, 7) and the best of ``scores`` (N,) at each (M,)
    (the orientations of a grid position share it)."""
    cells, inverse = np.unique(np.round(poses[:, :2], 6), axis=0, return_inverse=True)
    best = np.full(len(cells), -np.inf)
    np.maximum.at(best, inverse.ravel(), scores)
    return cells, best


def write_picture(sel: Selection, heightmap: np.ndarray, path: Path, tried: int | None = None) -> Path:
    """A picture of a selection: the pile heightmap, every candidate position coloured by its best mean pickable
    probability, and the chosen poses numbered in the order they are tried (the first ``tried`` were planned; the
    last of them, circled, is the one that planned).

    Args:
      sel: The selection.
      heightmap: (128, 128) pile heightmap without the target (image convention of :mod:`sim.raycast`).
      path: PNG file to write.
      tried: How many chosen poses were planned (None: not run).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sim import raycast

    hc = raycast.heightmap_config()
    xs, ys = raycast.heightmap_grid(hc)
    half = hc.resolution / 2
    cells, best = position_scores(sel.all_poses, sel.all_pickable)
    fig, ax = plt.subplots(figsize=(7, 6))
    x0, x1 = min(xs[0], cells[:, 0].min()) - 0.05, max(xs[-1], cells[:, 0].max()) + 0.05
    y0, y1 = min(ys[-1], cells[:, 1].min()) - 0.05, max(ys[0], cells[:, 1].max()) + 0.05
    ax.imshow(heightmap, cmap="Greys", extent=(xs[0] - half, xs[-1] + half, ys[-1] - half, ys[0] + half))
    pts = ax.scatter(cells[:, 0], cells[:, 1], c=best, cmap="viridis", vmin=0.0, vmax=1.0, s=60, marker="s")
    fig.colorbar(pts, ax=ax, label="best mean pickable probability at the position")
    for k, p in enumerate(sel.poses):
        ax.annotate(str(k + 1), p[:2], color="red", fontsize=9, ha="center", va="center", weight="bold")
    if tried:
        chosen = sel.poses[tried - 1]
        ax.scatter([chosen[0]], [chosen[1]], s=400, facecolors="none", edgecolors="red", linewidths=2)
    ax.set(xlim=(x0, x1), ylim=(y0, y1), xlabel="x (m)", ylabel="y (m)", aspect="equal")
    ax.set_title(
        f"learned selection: top {len(sel.poses)} poses in trying order"
        + (f"; #{tried} planned" if tried else "")
        + f" (scoring {sel.scoring_time:.2f} s)"
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


DATA_FILE = "selection.npz"


@dataclass(frozen=True)
class SelectionRecord:
    """A run's selection as data, written beside its picture (:data:`DATA_FILE`, ``rb run --out DIR``) for viewers.

    The file is an ``.npz`` (no pickles) with one array per attribute, of the same name, shape and meaning (``task``
    and ``gripper`` as 0-d str arrays, ``tried`` as a 0-d int array).

    Attributes:
      task: The task it was selected for, ``SEED:FACE:INDEX`` (the target resolved).
      gripper: Gripper name.
      candidate_poses: (N, 7) every candidate scored.
      candidate_scores: (N,) their mean pickable probability (what ``selection.png`` colours them by).
      poses: (K, 7) the chosen poses in the order they were tried.
      validity: (K,) their best graspable x placable x reorientable probability.
      pickable: (K,) their mean pickable probability.
      length: (K,) their predicted trajectory length (rad).
      tried: How many of ``poses`` were planned; the last of them, ``poses[tried - 1]``, is the one that planned.
      chosen: (7,) the pose the object was put down at.
    """

    task: str
    gripper: str
    candidate_poses: np.ndarray
    candidate_scores: np.ndarray
    poses: np.ndarray
    validity: np.ndarray
    pickable: np.ndarray
    length: np.ndarray
    tried: int
    chosen: np.ndarray

    @staticmethod
    def of(sel: Selection, task: str, gripper: str, tried: int, chosen: np.ndarray) -> SelectionRecord:
        """The record of a selection whose ``tried``-th pose (1-based) planned and was put down at ``chosen``."""
        return SelectionRecord(
            task=task,
            gripper=gripper,
            candidate_poses=sel.all_poses,
            candidate_scores=sel.all_pickable,
            poses=sel.poses,
            validity=sel.validity,
            pickable=sel.pickable,
            length=sel.length,
            tried=int(tried),
            chosen=np.asarray(chosen, dtype=float),
        )

    def save(self, path: Path) -> Path:
        """Writes the record to an ``.npz`` file; returns its path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {f.name: np.asarray(getattr(self, f.name)) for f in fields(self)}
        np.savez_compressed(path, **arrays)  # type: ignore[arg-type]  # numpy's stub types the first keyword
        return path

    @staticmethod
    def load(path: Path) -> SelectionRecord:
        """Reads a record; raises ConfigError naming the file when it is unreadable or lacks an array."""
        names = [f.name for f in fields(SelectionRecord)]
        try:
            with np.load(path, allow_pickle=False) as z:
                missing = [n for n in names if n not in z.files]
                if missing:
                    raise ConfigError(f"{path} is not a selection record: it lacks {', '.join(missing)}")
                raw = {n: z[n] for n in names}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
            raise ConfigError(f"{path} cannot be read as a selection record: {type(e).__name__}: {e}") from None
        return SelectionRecord(
            task=str(raw["task"]),
            gripper=str(raw["gripper"]),
            candidate_poses=raw["candidate_poses"].reshape(-1, 7),
            candidate_scores=raw["candidate_scores"].reshape(-1),
            poses=raw["poses"].reshape(-1, 7),
            validity=raw["validity"].reshape(-1),
            pickable=raw["pickable"].reshape(-1),
            length=raw["length"].reshape(-1),
            tried=int(raw["tried"]),
            chosen=raw["chosen"].reshape(7),
        )
