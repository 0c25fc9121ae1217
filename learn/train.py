"""Training and evaluation of the scorers: ``train_and_evaluate(config, workdir)`` (``rb train``).

Workdir layout::

    config.json                      the training config of the run (written once training starts: a start that
                                     fails on its config or data leaves no workdir behind)
    checkpoints/<step>/state/        orbax checkpoint of the TrainState
    checkpoints/<step>/config/       JSON: model spec, class list, kind, gripper, training config, code version
    best.json                        {"step", "metric", "value"}: the best checkpoint by the validation metric
    metrics.jsonl                    one JSON line per evaluation (every epoch)
    curves.png                       learning curves

A run killed at any point restarts from its latest checkpoint: the data order of epoch ``e`` is drawn from
``np.random.default_rng([seed, e])`` and an epoch has a fixed number of steps, so the resumed run skips the
batches already seen and continues exactly where the saved step was.

On several local devices (``devices``), each batch is split over them and the state replicated
(:mod:`learn.data_parallel`); the batch size, the data order and the updates stay those of one device (up to the
order of float sums), and a checkpoint resumes on any device count (it is restored into the new run's placement).
"""

import dataclasses
import functools
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
import orbax.checkpoint as ocp
from flax import struct
from ml_collections import ConfigDict
from tqdm import tqdm

from learn.data_parallel import DataParallel, data_parallel
from learn.metrics import EvalMetrics, HeadMetrics, binary_metrics, plot_curves, read_metrics
from learn.models import HEADS, ModelSpec, Outputs, ScorerNet, apply, init_params
from learn.scorer import LABELS_COLLISION_BEFORE_THE_FIELD, Scorer
from rbcore.dataset import read_manifest
from rbcore.dataset_loader import Batch, ShardDataset
from rbcore.errors import ConfigError, ModelError, unknown
from rbcore.version import code_version

_SPEC_FROM_CONFIG = tuple(f.name for f in dataclasses.fields(ModelSpec) if f.name not in ("kind", "num_classes"))


def default_config() -> ConfigDict:
    """Defaults shared by ``configs/pickable.py`` and ``configs/reorientable.py``.

    Fields:
      kind: ``pickable`` or ``reorientable`` (must match the dataset).
      data_dir: Dataset folder (see :mod:`rbcore.dataset`).
      seed: Seed of parameter initialisation and data order.
      batch_size: Training batch size.
      eval_batch_size: Validation batch size.
      learning_rate: Adam learning rate (the peak of the schedule).
      lr_schedule: ``constant``, or ``cosine``: decays from ``learning_rate`` to 0 over all epochs' steps
        (``num_train_steps`` only cuts a run short; a resume must keep ``num_epochs`` and ``batch_size``).
      weight_decay: Decoupled weight decay (AdamW) if > 0.
      num_epochs: Epochs to train.
      num_train_steps: If > 0, stop at this total step (inside an epoch, after checkpointing); -1: all epochs.
      shuffle_buffer_shards: Shards shuffled together by the loader.
      checkpoint_every_steps: Extra checkpoints inside epochs every so many steps (0: only at epoch ends).
      max_checkpoints: Latest checkpoints kept (the best one is kept besides).
      best_metric: Validation metric that picks the best checkpoint (higher is better); "" for the kind's default
        (``val/<last head>/auroc``).
      length_loss_weight: Weight of the L1 trajectory-length loss (reorientable).
      devices: Local JAX devices each batch is split over (data parallel; ``batch_size`` must be a multiple); 0: all
        of them.
      model: :class:`learn.models.ModelSpec` fields (defaults from there): channels, mlp_features, grasp_world and the
        normalisation constants.
      init_from: An exported scorer folder (``rb export``) whose weights the run starts from instead of a random
        initialisation from ``seed`` ("": none; ``seed`` then sets only the data order); its model spec, gripper and
        class list must be the run's. Keep the folder unchanged until the run ends: a resume reloads it.
      freeze_encoder: Train only the dense layers: the ConvNet keeps ``init_from``'s weights (required), and its
        output is computed once per pile and cached, so a step runs only the MLP (tens of thousands of samples/s on
        two CPU cores: new labels for the same scenes without a GPU; see docs/BENCHMARKS.md).
    """
    c = ConfigDict()
    c.kind = "pickable"
    c.data_dir = "data/pickable"
    c.seed = 0
    c.batch_size = 256
    c.eval_batch_size = 1024
    c.learning_rate = 1e-3
    c.lr_schedule = "constant"
    c.weight_decay = 0.0
    c.num_epochs = 20
    c.num_train_steps = -1
    c.shuffle_buffer_shards = 4
    c.checkpoint_every_steps = 0
    c.max_checkpoints = 2
    c.best_metric = ""
    c.length_loss_weight = 1.0
    c.devices = 0
    defaults = {f.name: f.default for f in dataclasses.fields(ModelSpec)}
    c.model = ConfigDict({k: defaults[k] for k in _SPEC_FROM_CONFIG})
    c.init_from = ""
    c.freeze_encoder = False
    return c


def model_spec(config: ConfigDict, num_classes: int) -> ModelSpec:
    """The :class:`ModelSpec` of a training config and a class count."""
    return ModelSpec(kind=config.kind, num_classes=num_classes, **{k: config.model[k] for k in _SPEC_FROM_CONFIG})


@struct.dataclass
class TrainState:
    """Training state (a pytree): step (), params, Adam state."""

    step: jax.Array
    params: Any
    opt_state: Any


class TrainResult(NamedTuple):
    """What a call of :func:`train_and_evaluate` did.

    Attributes:
      start_step: Step it started at (> 0 when it resumed).
      step: Step it ended at.
      best_step: Step of the best checkpoint (-1 if none was evaluated).
      best_value: Its ``best_metric`` value.
      history: Evaluations of this call.
    """

    start_step: int
    step: int
    best_step: int
    best_value: float
    history: list[EvalMetrics]


def batch_inputs(batch: Batch) -> tuple[np.ndarray, ...]:
    """Network inputs of a batch, in :class:`ScorerNet` argument order."""
    return (batch.heightmap, batch.class_id, batch.init_pose, batch.candidate_pose, batch.grasp_point, batch.grasp_axis)


def batch_targets(batch: Batch, kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(labels (B, H) float32, length (B,) float32, length mask (B,) float32) of a batch."""
    labels = np.stack([np.asarray(getattr(batch, h), np.float32) for h in HEADS[kind]], -1)
    if kind == "reorientable":
        assert batch.length is not None and batch.reorientable is not None
        return labels, batch.length.astype(np.float32), batch.reorientable.astype(np.float32)
    zeros = np.zeros(len(labels), np.float32)
    return labels, zeros, zeros


def _loss(spec: ModelSpec, length_weight: float, frozen: bool, params, inputs, targets) -> jax.Array:
    labels, length, mask = targets
    out: Outputs = _outputs(spec, frozen, params, inputs)
    loss = optax.sigmoid_binary_cross_entropy(out.logits, labels).mean()
    if out.length is not None:
        loss = loss + length_weight * jnp.sum(jnp.abs(out.length - length) * mask) / jnp.maximum(mask.sum(), 1.0)
    return loss


def _outputs(spec: ModelSpec, frozen: bool, params, inputs) -> Outputs:
    """The network on a batch's inputs: heightmaps first, or with ``frozen`` the ConvNet's cached features."""
    return apply(spec, params, *inputs, method=ScorerNet.score_features if frozen else None)


def _frozen_labels(params: Any) -> Any:
    """``"frozen"`` for the ConvNet's parameters, ``"train"`` for the dense layers' (optax.multi_transform)."""
    return {k: jax.tree.map(lambda _, k=k: "frozen" if k.startswith("conv") else "train", v) for k, v in params.items()}


class SceneFeatures:
    """The frozen ConvNet's output per pile, computed once for each ``pile_seed`` a batch brings and cached (within
    one dataset folder a pile's heightmap is fixed by its seed: use one instance per folder), and the network
    inputs of a batch with it in place of the heightmap."""

    def __init__(self, spec: ModelSpec, params: Any):
        self._params = jax.tree.map(lambda x: jax.device_put(np.asarray(x)), params)
        self._conv = jax.jit(functools.partial(apply, spec, method=ScorerNet.conv_features))
        self._cache: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self._cache)

    def inputs(self, batch: Batch) -> tuple[np.ndarray, ...]:
        """:func:`batch_inputs` with the heightmaps' ConvNet features (B, F) first."""
        seeds = [int(x) for x in batch.pile_seed]
        first = {seed: i for i, seed in reversed(list(enumerate(seeds))) if seed not in self._cache}
        if first:
            maps = batch.heightmap[list(first.values())]
            n = 1 << (len(maps) - 1).bit_length()  # padded to a power of two: a few compilations, not one per count
            padded = np.concatenate([maps, np.zeros((n - len(maps), *maps.shape[1:]), maps.dtype)])
            rows = np.asarray(self._conv(self._params, jnp.asarray(padded)))[: len(maps)]
            self._cache.update(zip(first, rows, strict=True))
        return (np.stack([self._cache[seed] for seed in seeds]), *batch_inputs(batch)[1:])


LR_SCHEDULES = ("constant", "cosine")


def learning_rate_schedule(learning_rate: float, schedule: str, decay_steps: int) -> float | optax.Schedule:
    """A config's ``lr_schedule``: the constant rate itself, or a step -> rate function."""
    if schedule == "constant":
        return learning_rate
    if schedule == "cosine":
        return optax.cosine_decay_schedule(learning_rate, max(1, decay_steps))
    raise ConfigError(unknown("lr_schedule", schedule, LR_SCHEDULES))


@functools.cache
def make_steps(
    spec: ModelSpec,
    learning_rate: float,
    length_weight: float,
    schedule: str = "constant",
    decay_steps: int = 0,
    weight_decay: float = 0.0,
    frozen: bool = False,
):
    """(optimizer, jitted train step, jitted eval step) of a spec; cached so repeated runs reuse compilations.
    With ``frozen``, the steps take :class:`SceneFeatures` inputs and the optimizer leaves the ConvNet as it is."""
    lr = learning_rate_schedule(learning_rate, schedule, decay_steps)
    tx = optax.adamw(lr, weight_decay=weight_decay) if weight_decay > 0 else optax.adam(lr)
    if frozen:
        tx = optax.multi_transform({"train": tx, "frozen": optax.set_to_zero()}, _frozen_labels)
    loss = functools.partial(_loss, spec, length_weight, frozen)

    @functools.partial(jax.jit, donate_argnums=0)
    def train_step(state: TrainState, inputs, targets) -> tuple[TrainState, jax.Array]:
        value, grads = jax.value_and_grad(loss)(state.params, inputs, targets)
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        return TrainState(step=state.step + 1, params=params, opt_state=opt_state), value

    @jax.jit
    def eval_step(params, inputs, targets):
        out: Outputs = _outputs(spec, frozen, params, inputs)
        return jax.nn.sigmoid(out.logits), out.length, loss(params, inputs, targets)

    return tx, train_step, eval_step


def evaluate(
    spec: ModelSpec,
    params,
    data: ShardDataset,
    eval_step,
    parallel: DataParallel | None = None,
    inputs_of: Callable[[Batch], tuple[np.ndarray, ...]] = batch_inputs,
) -> tuple[float, dict[str, HeadMetrics], float | None]:
    """(mean loss, per-head metrics, length L1 on reorientable positives) over a split; with ``parallel``, each
    batch placed on its mesh (``params`` replicated there); ``inputs_of`` makes a batch's network inputs (those
    of a frozen-encoder step: :meth:`SceneFeatures.inputs`)."""
    probs, labels, lengths, pred_lengths, masks, losses, sizes = [], [], [], [], [], [], []
    for batch in data:
        targets = batch_targets(batch, spec.kind)
        inputs = inputs_of(batch)
        if parallel is not None:
            inputs, targets = parallel.put_eval_batch((inputs, targets), len(targets[0]))
        p, pl, l = eval_step(params, inputs, targets)
        probs.append(np.asarray(p))
        labels.append(np.asarray(targets[0]))
        lengths.append(np.asarray(targets[1]))
        masks.append(np.asarray(targets[2]))
        pred_lengths.append(np.asarray(pl) if pl is not None else lengths[-1])
        losses.append(float(l))
        sizes.append(len(targets[0]))
    if not sizes:
        raise ConfigError(f"validation split of {data.root} is empty")
    P, Y = np.concatenate(probs), np.concatenate(labels)
    heads = {h: binary_metrics(Y[:, i] > 0.5, P[:, i]) for i, h in enumerate(spec.heads)}
    length_l1 = None
    if spec.kind == "reorientable":
        m = np.concatenate(masks) > 0
        err = np.abs(np.concatenate(pred_lengths) - np.concatenate(lengths))[m]
        length_l1 = float(err.mean()) if len(err) else float("nan")
    return float(np.average(losses, weights=sizes)), heads, length_l1


def _checkpoint_config(
    config: ConfigDict, spec: ModelSpec, manifest: dict[str, Any], step: int, init_from: dict[str, Any] | None
) -> dict[str, Any]:
    return {
        "kind": spec.kind,
        "gripper": manifest["gripper"],
        "robot_collision": manifest["config"].get("robot_collision", LABELS_COLLISION_BEFORE_THE_FIELD),
        "classes": list(manifest["classes"]),
        "model": spec.to_json(),
        "train": json.loads(config.to_json()),
        "code_version": code_version(),
        "step": step,
        "init_from": init_from,
    }


class _Checkpoints:
    """Orbax checkpoints under ``<workdir>/checkpoints/<step>/`` and the ``best.json`` pointer."""

    def __init__(self, workdir: Path, keep: int):
        self.workdir = workdir
        self.keep = max(1, keep)
        self.manager = ocp.CheckpointManager(
            (workdir / "checkpoints").absolute(),
            options=ocp.CheckpointManagerOptions(max_to_keep=None, enable_async_checkpointing=False, create=True),
        )

    def best(self) -> dict[str, Any] | None:
        path = self.workdir / "best.json"
        return json.loads(path.read_text()) if path.exists() else None

    def save(self, state: TrainState, info: dict[str, Any]) -> None:
        step = int(state.step)
        if step in self.manager.all_steps():
            return
        self.manager.save(
            step, args=ocp.args.Composite(state=ocp.args.StandardSave(state), config=ocp.args.JsonSave(info))
        )
        self.manager.wait_until_finished()
        best = self.best()
        keep = set(sorted(self.manager.all_steps())[-self.keep :]) | ({best["step"]} if best else set())
        for s in self.manager.all_steps():
            if s not in keep:
                self.manager.delete(s)

    def set_best(self, step: int, metric: str, value: float) -> None:
        tmp = self.workdir / "best.json.tmp"
        tmp.write_text(json.dumps({"step": step, "metric": metric, "value": value}) + "\n")
        tmp.replace(self.workdir / "best.json")

    def restore_latest(self, template: TrainState) -> TrainState | None:
        step = self.manager.latest_step()
        if step is None:
            return None
        restored = self.manager.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(template)))
        return restored.state


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested config dict keyed by dotted names (``model.channels``)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        out |= _flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {prefix + k: v}
    return out


def _differences(old: dict[str, Any], new: dict[str, Any], fields: list[str]) -> list[str]:
    """``field: old -> new`` of each dotted field whose values differ; a field the old config lacks has its default."""
    old = {**_flat(json.loads(default_config().to_json())), **_flat(old)}
    new = _flat(new)
    return [f"{f}: {json.dumps(old.get(f))} -> {json.dumps(new[f])}" for f in fields if old.get(f) != new[f]]


def _refuse_another_run(workdir: Path, config: ConfigDict, scheduled: bool) -> None:
    """Raises ModelError if ``workdir`` holds checkpoints that ``config`` cannot resume (another model, or another
    optimizer, whose state would not restore), naming each field that differs. Without a checkpoint there is
    nothing to resume, so any config may start there."""
    path = workdir / "config.json"
    root = workdir / "checkpoints"
    if not path.is_file() or not (root.is_dir() and any(p.name.isdigit() for p in root.iterdir())):
        return
    old, new = json.loads(path.read_text()), json.loads(config.to_json())
    model = _differences(old, new, ["kind", *(f for f in _flat(new) if f.startswith("model."))])
    if model:
        raise ModelError(f"{workdir} holds a run of another model ({'; '.join(model)}); use a new workdir")
    schedule = ["num_epochs", "batch_size"] if scheduled else []  # the length of a scheduled rate
    optimizer = _differences(old, new, ["lr_schedule", "weight_decay", "init_from", "freeze_encoder", *schedule])
    if optimizer:
        raise ModelError(
            f"{workdir} holds a run of another optimizer ({'; '.join(optimizer)}), whose checkpoints cannot resume "
            "with this one; use a new workdir"
        )


def train_and_evaluate(config: ConfigDict, workdir: str | Path, log=print) -> TrainResult:
    """Trains a scorer on ``config.data_dir``, evaluating on its validation split every epoch; resumes a killed run.

    Args:
      config: A config of :func:`default_config` fields (e.g. ``configs/pickable.py``).
      workdir: Output folder (see the module docstring); a folder of an earlier run of the same model resumes it.
      log: Progress printer.

    Returns:
      What this call did (:class:`TrainResult`).
    """
    workdir = Path(workdir)
    data_dir = Path(config.data_dir)
    manifest = read_manifest(data_dir)
    if manifest["kind"] != config.kind:
        raise ConfigError(f"config.kind is {config.kind!r} but {data_dir} is a {manifest['kind']!r} dataset")
    if config.lr_schedule not in LR_SCHEDULES:
        raise ConfigError(unknown("lr_schedule", config.lr_schedule, LR_SCHEDULES))
    scheduled = config.lr_schedule != "constant"  # its length is all epochs' steps
    spec = model_spec(config, len(manifest["classes"]))
    metric = config.best_metric or f"val/{spec.heads[-1]}/auroc"
    _refuse_another_run(workdir, config, scheduled)
    parallel = data_parallel(config.devices, config.batch_size)

    def make_train(epoch: int) -> ShardDataset:
        return ShardDataset(
            data_dir,
            "train",
            config.batch_size,
            rng=np.random.default_rng([config.seed, epoch]),
            buffer_shards=config.shuffle_buffer_shards,
            drop_remainder=True,
        )

    first = make_train(0)
    val = ShardDataset(data_dir, "val", config.eval_batch_size)
    first.check()
    val.check()
    steps_per_epoch = first.num_batches()
    if steps_per_epoch == 0:
        raise ConfigError(f"the train split of {data_dir} has fewer samples than batch_size={config.batch_size}")
    if val.num_samples == 0:
        raise ConfigError(f"the validation split of {data_dir} is empty")
    total = steps_per_epoch * config.num_epochs
    if config.num_train_steps > 0:
        total = min(total, config.num_train_steps)
    tx, train_step, eval_step = make_steps(
        spec,
        float(config.learning_rate),
        float(config.length_loss_weight),
        config.lr_schedule,
        steps_per_epoch * config.num_epochs if scheduled else 0,
        float(config.weight_decay),
        bool(config.freeze_encoder),
    )
    params, start = _initial_params(config, spec, manifest)
    # Replicated on the mesh: also the template a checkpoint is restored into, whatever mesh wrote it.
    state = parallel.put_state(TrainState(step=jnp.array(0, jnp.int32), params=params, opt_state=tx.init(params)))
    # Training starts: only now is the workdir written, so that a start that failed leaves nothing to refuse.
    workdir.mkdir(parents=True, exist_ok=True)
    (workdir / "config.json").write_text(config.to_json(indent=1) + "\n")
    ckpt = _Checkpoints(workdir, config.max_checkpoints)
    restored = ckpt.restore_latest(state)
    if restored is not None:
        state = restored
    start_step = int(state.step)
    if start_step:
        log(f"resumed from {workdir / 'checkpoints' / str(start_step)}")
    inputs_of = SceneFeatures(spec, state.params).inputs if config.freeze_encoder else batch_inputs
    if parallel.size > 1:
        log(
            f"data parallel on {parallel.size} devices ({parallel.mesh.devices.flat[0].platform}): "
            f"{config.batch_size // parallel.size} samples each of every batch of {config.batch_size}"
        )
    metrics_path = workdir / "metrics.jsonl"
    rows = read_metrics(metrics_path, start_step)
    metrics_path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    best = ckpt.best()
    best_step, best_value = (best["step"], best["value"]) if best and best["step"] <= start_step else (-1, -math.inf)
    history: list[EvalMetrics] = []

    # Host loop: data loading, evaluation, logging and checkpoints; the jitted step does the arithmetic.
    step = start_step
    losses: list[jax.Array] = []
    train_s = 0.0  # seconds of the epoch's steps after its first, checkpoints left out
    while True:
        if step > 0 and step % steps_per_epoch == 0 and not (rows and rows[-1]["step"] == step):
            # An epoch ended (in this call, or in a killed one before its evaluation was logged).
            train_loss = float(np.mean([float(x) for x in losses])) if losses else float("nan")
            val_loss, heads, length_l1 = evaluate(spec, state.params, val, eval_step, parallel, inputs_of)
            m = EvalMetrics(step, step // steps_per_epoch, train_loss, val_loss, heads, length_l1)
            history.append(m)
            row = m.flat()
            ckpt.save(state, _checkpoint_config(config, spec, manifest, step, start))
            value = row.get(metric)
            if value is None:
                raise ConfigError(f"best_metric {metric!r} unknown; known: {', '.join(k for k in row if '/' in k)}")
            if isinstance(value, float) and value > best_value:
                best_step, best_value = step, value
                ckpt.set_best(step, metric, value)
            rows.append(row)
            with metrics_path.open("a") as f:
                f.write(json.dumps(row) + "\n")
            plot_curves(rows, workdir / "curves.png")
            # Without the first step (it compiles on a first epoch), evaluation and checkpoints: on tiny data they
            # took nearly all of the time, and the rate read 2 samples/s.
            rate = f" ({(len(losses) - 1) * config.batch_size / train_s:.0f} samples/s)" if len(losses) > 1 else ""
            log(
                f"epoch {m.epoch} step {step}: train loss {train_loss:.4f} val loss {val_loss:.4f} "
                f"{metric} {value:.4f}{rate}"
            )
        if step >= total:
            break
        epoch, skip = divmod(step, steps_per_epoch)
        losses = []
        bar = tqdm(total=steps_per_epoch, initial=skip, desc=f"epoch {epoch + 1}", unit="step", leave=False)
        for i, batch in enumerate(make_train(epoch)):
            if i < skip:
                continue
            inputs, targets = parallel.put_batch((inputs_of(batch), batch_targets(batch, spec.kind)))
            state, loss = train_step(state, inputs, targets)
            losses.append(loss)
            if len(losses) == 1:  # the rate's clock starts when the first step is done
                jax.block_until_ready(loss)
                t0 = time.perf_counter()
            bar.update()
            step += 1
            every = config.checkpoint_every_steps
            if (every > 0 and step % every == 0) or step == total:
                jax.block_until_ready(loss)
                t_save = time.perf_counter()
                ckpt.save(state, _checkpoint_config(config, spec, manifest, step, start))
                t0 += time.perf_counter() - t_save  # the rate leaves checkpoints out
            if step >= total:
                break
        bar.close()
        jax.block_until_ready(losses)
        train_s = time.perf_counter() - t0
    return TrainResult(start_step, step, best_step, best_value, history)


def _initial_params(config: ConfigDict, spec: ModelSpec, manifest: dict[str, Any]) -> tuple[Any, dict[str, Any] | None]:
    """(parameters to start from, ``{"path", "weights_sha256"}`` of ``init_from`` or None): a random
    initialisation from ``seed``, or the weights of the exported scorer ``init_from`` (checked against the run's
    model spec, gripper and class list)."""
    if not config.init_from:
        if config.freeze_encoder:
            raise ConfigError("freeze_encoder keeps a trained ConvNet: it needs init_from (an exported scorer folder)")
        return init_params(spec, jax.random.key(config.seed)), None
    scorer = Scorer.load(config.init_from, kind=spec.kind)
    old, new = (json.loads(json.dumps(x.to_json())) for x in (scorer.spec, spec))  # tuples and lists alike
    if old != new:
        diff = "; ".join(f"{k}: {json.dumps(old[k])} -> {json.dumps(new[k])}" for k in new if old.get(k) != new[k])
        raise ConfigError(f"init_from {config.init_from} holds another model than the config's ({diff})")
    if scorer.gripper != manifest["gripper"]:
        raise ConfigError(
            f"init_from {config.init_from} was trained for the {scorer.gripper!r} gripper, the dataset is of the "
            f"{manifest['gripper']!r} gripper"
        )
    if list(scorer.classes) != list(manifest["classes"]):
        raise ConfigError(
            f"init_from {config.init_from} was trained on the classes {list(scorer.classes)}, the dataset has "
            f"{list(manifest['classes'])}"
        )
    params = jax.tree.map(lambda x: jnp.asarray(x).copy(), scorer.params)
    return params, {"path": str(Path(config.init_from).resolve()), "weights_sha256": scorer.meta["weights_sha256"]}


def checkpoint_dir(path: str | Path) -> Path:
    """A step folder from a step folder, a ``checkpoints/`` folder (latest) or a workdir (best, else latest)."""
    p = Path(path)
    if (p / "state").is_dir() and (p / "config").is_dir():
        return p
    best = p / "best.json"
    if best.is_file():
        step_dir = p / "checkpoints" / str(json.loads(best.read_text())["step"])
        if step_dir.is_dir():
            return step_dir
    root = p / "checkpoints" if (p / "checkpoints").is_dir() else p
    steps = sorted(int(x.name) for x in root.iterdir() if x.name.isdigit()) if root.is_dir() else []
    if not steps:
        raise ModelError(f"no checkpoint in {p} (expected <workdir>, <workdir>/checkpoints or a step folder)")
    return root / str(steps[-1])
