"""Loading exported scorer weights and scoring candidates (no orbax, no training code).

An exported scorer folder (written by :func:`learn.export.export`, ``rb export``)::

    scorer.json        format, kind, gripper, class list, model spec (architecture + normalisation constants),
                       the robot collision model of its labels' scenes, code version, source checkpoint and step,
                       validation metrics, weights file and its SHA-256
    weights.msgpack    the parameters, ``flax.serialization.msgpack_serialize`` of a nested dict of arrays

Usage::

    scorer = Scorer.load("out/pickable_export")          # or Scorer.load(kind="pickable", gripper="i_shape")
    s = scorer.score(heightmap, "003_cracker_box", init_pose, candidate_poses, grasp_points, grasp_axes)
    top = np.argsort(-s.validity)[:1000]
"""

import functools
import hashlib
import json
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization, traverse_util

from learn.models import HEADS, ModelSpec, Outputs, ScorerNet, apply, param_shapes
from rbcore.errors import ModelError, unknown
from rbcore.paths import assets_dir
from rbcore.world import HEIGHTMAP_SHAPE
from sim.grippers import DEFAULT_GRIPPER, GripperSpec, as_gripper

FORMAT = "reorientbot-scorer"
FORMAT_VERSION = 1
META_FILE = "scorer.json"
WEIGHTS_FILE = "weights.msgpack"
# Candidates are scored in chunks of this size (the last one padded), so a scene compiles one shape.
CHUNK = 8192


class Scores(NamedTuple):
    """Scores of N candidates; heads not of the scorer's kind are None.

    Attributes:
      validity: (N,) probability that the candidate works: ``pickable``, or the product graspable x placable x
        reorientable (the heads are trained independently).
      pickable: (N,) probability (kind ``pickable``).
      graspable: (N,) probability (kind ``reorientable``).
      placable: (N,) probability (kind ``reorientable``).
      reorientable: (N,) probability (kind ``reorientable``).
      length: (N,) predicted trajectory length, rad (kind ``reorientable``).
    """

    validity: np.ndarray
    pickable: np.ndarray | None = None
    graspable: np.ndarray | None = None
    placable: np.ndarray | None = None
    reorientable: np.ndarray | None = None
    length: np.ndarray | None = None


def default_dir(kind: str, gripper: GripperSpec) -> Path:
    """Where shipped weights of a kind and gripper live: ``assets/scorers/<kind>_<gripper>/``."""
    return assets_dir() / "scorers" / f"{kind}_{gripper.name}"


def check_params(spec: ModelSpec, params: Any, source: str) -> None:
    """Raises :class:`ModelError` unless ``params`` has exactly the names and shapes the spec's network needs, all
    finite."""
    if not isinstance(params, dict):
        raise ModelError(f"{source}: weights are a {type(params).__name__}, not a dict of arrays")
    want = {"/".join(k): v.shape for k, v in traverse_util.flatten_dict(param_shapes(spec)).items()}
    got = {"/".join(k): np.shape(v) for k, v in traverse_util.flatten_dict(params).items()}
    missing, extra = sorted(set(want) - set(got)), sorted(set(got) - set(want))
    wrong = [f"{k}: {got[k]} (expected {want[k]})" for k in sorted(set(want) & set(got)) if got[k] != want[k]]
    if missing or extra or wrong:
        parts = [f"missing {missing}" if missing else "", f"unexpected {extra}" if extra else "", "; ".join(wrong)]
        raise ModelError(f"{source}: weights do not fit the architecture: " + "; ".join(p for p in parts if p))
    # A diverged run exports NaN weights that load, benchmark and score NaN everywhere; refuse them here.
    for name, v in traverse_util.flatten_dict(params).items():
        bad = int(np.size(v) - np.count_nonzero(np.isfinite(v)))
        if bad:
            raise ModelError(
                f"{source}: parameter {'/'.join(name)}: {bad} of {np.size(v)} values are NaN or Inf; "
                "the training run diverged or the file was damaged: export another checkpoint (`rb export`)"
            )


def _check_finite(name: str, x: np.ndarray) -> None:
    """Raises ModelError on NaN or Inf in a scoring input (an all-NaN heightmap would score like an empty table)."""
    finite = np.isfinite(x)
    if not finite.all():
        bad = np.argwhere(~finite)[0]
        where = f" (first at index {tuple(int(i) for i in bad)})" if x.ndim else ""
        raise ModelError(
            f"{name}: {int(x.size - np.count_nonzero(finite))} of {x.size} values are NaN or Inf{where}; "
            "scoring needs finite inputs"
        )


@functools.cache
def _fns(spec: ModelSpec):
    @jax.jit
    def encode(params, heightmap):
        return apply(spec, params, heightmap, method=ScorerNet.encode_scene)

    @jax.jit
    def score(params, embedding, class_id, init_pose, candidate_pose, grasp_point, grasp_axis):
        args = (embedding, class_id, init_pose, candidate_pose, grasp_point, grasp_axis)
        out: Outputs = apply(spec, params, *args, method=ScorerNet.score)
        return jax.nn.sigmoid(out.logits), out.length

    return encode, score


def _padded(n: int) -> int:
    """Candidate count rounded up: to a power of two (>= 256) below CHUNK, else to a multiple of CHUNK."""
    if n <= CHUNK:
        return max(256, 1 << max(0, n - 1).bit_length())
    return -(-n // CHUNK) * CHUNK


LABELS_COLLISION_BEFORE_THE_FIELD = "capsules"


class Scorer:
    """A trained scorer: a :class:`ModelSpec`, its parameters and the class list they were trained with."""

    def __init__(self, spec: ModelSpec, params: Any, classes: tuple[str, ...], gripper: str, meta: dict[str, Any]):
        check_params(spec, params, "Scorer")
        if len(classes) != spec.num_classes:
            raise ModelError(f"{len(classes)} classes given for a model of {spec.num_classes}")
        self.spec = spec
        self.kind = spec.kind
        self.classes = classes
        self.gripper = gripper
        self.meta = meta
        # The robot collision model (sim.collision_models) its training labels were planned with; scorers exported
        # before the field existed were all labelled with the capsules.
        self.robot_collision: str = meta.get("robot_collision", LABELS_COLLISION_BEFORE_THE_FIELD)
        self.params = jax.device_put(jax.tree.map(jnp.asarray, params))

    @classmethod
    def load(
        cls, path: str | Path | None = None, *, kind: str | None = None, gripper: GripperSpec | str | None = None
    ) -> "Scorer":
        """Loads an exported scorer folder.

        Args:
          path: Folder with ``scorer.json`` and ``weights.msgpack``; None for the shipped default of ``kind`` and
            ``gripper`` under ``assets/scorers/``.
          kind: Expected kind (``pickable`` / ``reorientable``); a folder of another kind is an error. Required
            when ``path`` is None.
          gripper: Gripper (a spec or a registry name) of the default weights (default: the project's default
            gripper); with ``path``, if given, checked against the folder's.

        Raises:
          AssetError: An unknown gripper name.
          ModelError: Missing, corrupt or mismatched files, or weights with NaN or Inf (named by parameter).
        """
        if kind is not None and kind not in HEADS:
            raise ModelError(unknown("scorer kind", kind, HEADS))
        g = None if gripper is None else as_gripper(gripper)
        if path is None:
            if kind is None:
                raise ModelError(f"Scorer.load() without a path needs kind= ({', '.join(HEADS)})")
            if g is None:
                g = as_gripper(DEFAULT_GRIPPER)
            folder = default_dir(kind, g)
            if not (folder / META_FILE).is_file():
                raise ModelError(
                    f"default {kind} scorer weights for the {g.name} gripper are not shipped yet (looked in "
                    f"{folder}); train them with `rb train --config configs/{kind}.py --workdir W`, export with "
                    f"`rb export W --out {folder}`, or pass a folder to Scorer.load()"
                )
        else:
            folder = Path(path)
        meta_path = folder / META_FILE
        if not meta_path.is_file():
            raise ModelError(f"{folder} is not an exported scorer: no {META_FILE} (write one with `rb export`)")
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ModelError(f"{meta_path} is not valid JSON: {e}") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise ModelError(f"{meta_path} is not a {FORMAT} file")
        if meta.get("format_version") != FORMAT_VERSION:
            raise ModelError(
                f"{meta_path}: format_version {meta.get('format_version')}; this code reads {FORMAT_VERSION}"
            )
        missing = [k for k in ("kind", "gripper", "classes", "model", "weights", "weights_sha256") if k not in meta]
        if missing:
            raise ModelError(f"{meta_path} lacks fields: {', '.join(missing)}")
        spec = ModelSpec.from_json(meta["model"])
        if spec.kind != meta["kind"]:
            raise ModelError(f"{meta_path}: kind {meta['kind']!r} but the model spec is {spec.kind!r}")
        if kind is not None and spec.kind != kind:
            raise ModelError(f"{folder} holds a {spec.kind!r} scorer, not {kind!r}")
        if g is not None and meta["gripper"] != g.name:
            raise ModelError(f"{folder} was trained for the {meta['gripper']!r} gripper, not {g.name!r}")
        weights_path = folder / meta["weights"]
        if not weights_path.is_file():
            raise ModelError(f"weights file missing: {weights_path}")
        blob = weights_path.read_bytes()
        if hashlib.sha256(blob).hexdigest() != meta["weights_sha256"]:
            raise ModelError(f"{weights_path} is corrupt or was replaced: its SHA-256 differs from {META_FILE}'s")
        try:
            params = serialization.msgpack_restore(blob)
        except Exception as e:  # msgpack raises several unrelated types on bad input
            raise ModelError(f"{weights_path} is not flax msgpack: {type(e).__name__}: {e}") from None
        check_params(spec, params, str(weights_path))
        return cls(spec, params, tuple(meta["classes"]), meta["gripper"], meta)

    def class_index(self, class_id: int | str) -> int:
        """Index of a class name (or a checked index) in the scorer's class list."""
        if isinstance(class_id, str):
            if class_id not in self.classes:
                raise ModelError(unknown("class", class_id, self.classes))
            return self.classes.index(class_id)
        if not 0 <= int(class_id) < len(self.classes):
            raise ModelError(
                f"class_id {class_id} out of range; {len(self.classes)} classes: {', '.join(self.classes)}"
            )
        return int(class_id)

    def encode_scene(self, heightmap: np.ndarray) -> jax.Array:
        """Scene embedding (F0,) of a (128, 128) heightmap (m); the ConvNet pass, once per scene."""
        hm = np.asarray(heightmap, np.float32)
        if hm.shape != HEIGHTMAP_SHAPE:
            raise ModelError(f"heightmap must be {HEIGHTMAP_SHAPE}, got {hm.shape}")
        _check_finite("heightmap", hm)
        encode, _ = _fns(self.spec)
        return encode(self.params, jnp.asarray(hm))

    def score(
        self,
        heightmap: np.ndarray | jax.Array,
        class_id: int | str,
        init_pose: np.ndarray,
        candidate_poses: np.ndarray,
        grasp_points: np.ndarray,
        grasp_axes: np.ndarray,
    ) -> Scores:
        """Scores N candidates of one scene and target.

        Args:
          heightmap: (128, 128) heightmap (m), or an embedding (F0,) from :meth:`encode_scene`.
          class_id: Target class (index or name).
          init_pose: (7,) target initial pose, world.
          candidate_poses: (N, 7) candidate poses, world.
          grasp_points: (N, 3) (or (3,), broadcast) suction points, object frame.
          grasp_axes: (N, 3) (or (3,)) suction axes, object frame.

        Raises:
          ModelError: An unknown class, a wrong shape, or NaN or Inf in any input (the network would score it
            like valid data).
        """
        if np.ndim(heightmap) == 2:
            emb = self.encode_scene(np.asarray(heightmap))
        else:
            emb = jnp.asarray(heightmap)
            _check_finite("scene embedding", np.asarray(emb))
        cand = np.asarray(candidate_poses, np.float32).reshape(-1, 7)
        n = len(cand)
        gp = np.broadcast_to(np.asarray(grasp_points, np.float32), (n, 3))
        ga = np.broadcast_to(np.asarray(grasp_axes, np.float32), (n, 3))
        init = np.asarray(init_pose, np.float32)
        if init.shape != (7,):
            raise ModelError(f"init_pose must be (7,), got {init.shape}")
        for name, x in (("init_pose", init), ("candidate_poses", cand), ("grasp_points", gp), ("grasp_axes", ga)):
            _check_finite(name, x)
        cid = jnp.asarray(self.class_index(class_id), jnp.int32)
        m = _padded(n)
        pad = np.zeros((m - n, 7), np.float32)
        pad[:, 3] = 1.0
        cand = np.concatenate([cand, pad])
        gp = np.concatenate([gp, np.zeros((m - n, 3), np.float32)])
        ga = np.concatenate([ga, np.tile(np.array([0, 0, 1], np.float32), (m - n, 1))])
        _, score = _fns(self.spec)
        size = min(m, CHUNK)
        probs, lengths = [], []
        for i in range(0, m, size):
            p, length = score(self.params, emb, cid, init, cand[i : i + size], gp[i : i + size], ga[i : i + size])
            probs.append(p)
            lengths.append(length)
        P = np.asarray(jnp.concatenate(probs))[:n]
        heads = {h: P[:, i] for i, h in enumerate(self.spec.heads)}
        length = np.asarray(jnp.concatenate(lengths))[:n] if self.kind == "reorientable" else None
        return Scores(validity=np.prod(P, axis=-1), length=length, **heads)
