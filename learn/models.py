"""The scorer network: a heightmap ConvNet encoded once per scene, and an MLP over (class, poses, grasp).

Flax **Linen**, not NNX: the scorer is used as pure functions ``apply(params, ...)`` whose parameters are a plain
pytree. That fits the rest of the project (functional, ``jit`` left to the caller, Brax-style ``struct.dataclass``
training state), serialises with ``flax.serialization`` into msgpack without any module object, and lets the
planner-side :mod:`learn.scorer` rebuild the network from a JSON spec and check weights against
``jax.eval_shape(init)``. NNX's mutable objects would have to be split back into this form at every boundary.

Architecture (the original work's, with three changes):

- ConvNet: 6 x [conv 3x3, ReLU, max-pool 2x2] on the (128, 128) heightmap -> (2, 2, C6) -> flattened embedding.
- MLP: 3 dense layers (two hidden with ReLU, one output) on [scene embedding, class one-hot, init pose,
  candidate pose, grasp point, grasp axis].
- Changes: rotations enter as the continuous 6-D encoding (first two rotation-matrix columns) instead of raw
  quaternions; positions and heights are normalised by constants kept in :class:`ModelSpec`; the first MLP layer
  is split into a scene part and a candidate part, so :meth:`ScorerNet.encode_scene` runs the ConvNet and the
  scene projection ONCE per scene and :meth:`ScorerNet.score` broadcasts it over any number of candidates.
- Option ``grasp_world`` (on in the default reorientable config, off in the pickable one): also feed the grasp
  point and suction axis in the world frame at the initial and the candidate pose, computed from the inputs, so
  the MLP need not learn to compose a rotation with a point to know where the gripper must go.

Heads: ``pickable``: one logit. ``reorientable``: graspable, placable, reorientable logits and a trajectory
length (rad, >= 0).
"""

import dataclasses
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

from rbcore.errors import ModelError, unknown
from rbcore.world import PILE_CENTER_XY

HEADS: dict[str, tuple[str, ...]] = {
    "pickable": ("pickable",),
    "reorientable": ("graspable", "placable", "reorientable"),
}


@dataclasses.dataclass(frozen=True)
class ModelSpec:
    """Everything that defines the network, JSON-serialisable (kept beside checkpoints and exported weights).

    Attributes:
      kind: ``pickable`` or ``reorientable``.
      num_classes: Length of the class list (one-hot size).
      channels: Output channels of the 6 conv layers.
      mlp_features: Widths of the 2 hidden MLP layers (the third layer is the heads).
      position_center: (3,) world point subtracted from positions (m): the pile centre.
      position_scale: Divisor of centred world positions (m).
      grasp_point_scale: Divisor of object-frame grasp points (m).
      height_scale: Divisor of heightmap values (m).
      length_scale: Scale of predicted trajectory lengths (rad).
      grasp_world: Add the world-frame grasp point and axis at both poses to the candidate inputs (12 features).
    """

    kind: str
    num_classes: int
    channels: tuple[int, ...] = (16, 32, 64, 64, 128, 128)
    mlp_features: tuple[int, ...] = (256, 256)
    position_center: tuple[float, float, float] = (*PILE_CENTER_XY, 0.1)
    position_scale: float = 0.3
    grasp_point_scale: float = 0.1
    height_scale: float = 0.3
    length_scale: float = 3.0
    grasp_world: bool = False

    def __post_init__(self):
        if self.kind not in HEADS:
            raise ModelError(unknown("model kind", self.kind, HEADS))
        if len(self.channels) != 6:
            raise ModelError(f"channels must list 6 conv layers, got {len(self.channels)}")
        if len(self.mlp_features) != 2:
            raise ModelError(f"mlp_features must list 2 hidden layers, got {len(self.mlp_features)}")
        if self.num_classes < 1:
            raise ModelError(f"num_classes must be >= 1, got {self.num_classes}")

    @property
    def heads(self) -> tuple[str, ...]:
        """Names of the validity heads."""
        return HEADS[self.kind]

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "ModelSpec":
        """Inverse of :meth:`to_json`; unknown or missing fields are :class:`ModelError` s."""
        fields = {f.name for f in dataclasses.fields(cls)}
        extra = sorted(set(d) - fields)
        if extra:
            raise ModelError(f"unknown model spec fields {extra}; valid: {', '.join(sorted(fields))}")
        try:
            kwargs: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
            return cls(**kwargs)
        except TypeError as e:
            raise ModelError(f"invalid model spec: {e}") from None


class Outputs(NamedTuple):
    """Network outputs for candidates of shape (...).

    Attributes:
      logits: (..., H) validity logits, H = ``len(spec.heads)``.
      length: (..., ) predicted trajectory length (rad), or None for ``pickable``.
    """

    logits: jax.Array
    length: jax.Array | None


def rotate(quat: jax.Array, v: jax.Array) -> jax.Array:
    """Vectors (..., 3) rotated by unit quaternions (..., 4) wxyz."""
    w, u = quat[..., :1], quat[..., 1:]
    t = 2.0 * jnp.cross(u, v)
    return v + w * t + jnp.cross(u, t)


def rotation_6d(quat: jax.Array) -> jax.Array:
    """First two columns of the rotation matrix of unit quaternions (..., 4) wxyz, as (..., 6)."""
    w, x, y, z = jnp.moveaxis(quat, -1, 0)
    col0 = jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], -1)
    col1 = jnp.stack([2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)], -1)
    return jnp.concatenate([col0, col1], -1)


class ScorerNet(nn.Module):
    """The scorer network of :class:`ModelSpec` ``spec``; see the module docstring."""

    spec: ModelSpec

    def setup(self):
        s = self.spec
        self.convs = [nn.Conv(c, (3, 3), name=f"conv{i}") for i, c in enumerate(s.channels)]
        self.scene_proj = nn.Dense(s.mlp_features[0], use_bias=False, name="scene_proj")
        self.cand_proj = nn.Dense(s.mlp_features[0], name="cand_proj")
        self.hidden = nn.Dense(s.mlp_features[1], name="hidden")
        n_out = len(s.heads) + (1 if s.kind == "reorientable" else 0)
        self.out = nn.Dense(n_out, name="out")

    def encode_scene(self, heightmap: jax.Array) -> jax.Array:
        """Scene embeddings (..., F0) of heightmaps (..., 128, 128) (m): ConvNet + the scene part of MLP layer 1."""
        return self.scene_proj(self.conv_features(heightmap))

    def conv_features(self, heightmap: jax.Array) -> jax.Array:
        """The ConvNet's flattened output (..., 4 C6) of heightmaps (..., 128, 128) (m), before any dense layer."""
        batch = heightmap.shape[:-2]
        x = (heightmap / self.spec.height_scale).reshape(-1, *heightmap.shape[-2:], 1)
        for conv in self.convs:
            x = nn.max_pool(nn.relu(conv(x)), (2, 2), strides=(2, 2))
        return x.reshape(*batch, -1)

    def score_features(self, features: jax.Array, *candidate: jax.Array) -> Outputs:
        """:meth:`score` from :meth:`conv_features` (the training of the dense layers on a frozen ConvNet)."""
        return self.score(self.scene_proj(features), *candidate)

    def candidate_features(
        self,
        class_id: jax.Array,
        init_pose: jax.Array,
        candidate_pose: jax.Array,
        grasp_point: jax.Array,
        grasp_axis: jax.Array,
    ) -> jax.Array:
        """Normalised inputs (..., K + 24, + 12 with ``grasp_world``): class one-hot, init and candidate pose
        (xyz + 6-D), grasp point, axis (and both in the world frame at the init and the candidate pose)."""
        s = self.spec
        center = jnp.asarray(s.position_center, jnp.float32)
        shape = jnp.broadcast_shapes(
            class_id.shape, init_pose.shape[:-1], candidate_pose.shape[:-1], grasp_point.shape[:-1]
        )

        def split(p):  # position, unit quaternion
            p = jnp.broadcast_to(p, (*shape, 7))
            return p[..., :3], p[..., 3:] / jnp.linalg.norm(p[..., 3:], axis=-1, keepdims=True)

        poses = [split(init_pose), split(candidate_pose)]
        onehot = jax.nn.one_hot(jnp.broadcast_to(class_id, shape), s.num_classes)
        point = jnp.broadcast_to(grasp_point, (*shape, 3))
        axis = jnp.broadcast_to(grasp_axis / jnp.linalg.norm(grasp_axis, axis=-1, keepdims=True), (*shape, 3))
        parts = [onehot]
        for xyz, q in poses:
            parts += [(xyz - center) / s.position_scale, rotation_6d(q)]
        parts += [point / s.grasp_point_scale, axis]
        if s.grasp_world:
            for xyz, q in poses:
                parts += [(xyz + rotate(q, point) - center) / s.position_scale, rotate(q, axis)]
        return jnp.concatenate(parts, -1)

    def score(
        self,
        embedding: jax.Array,
        class_id: jax.Array,
        init_pose: jax.Array,
        candidate_pose: jax.Array,
        grasp_point: jax.Array,
        grasp_axis: jax.Array,
    ) -> Outputs:
        """Outputs for candidates; all arguments broadcast against each other over the leading dims.

        Args:
          embedding: (..., F0) from :meth:`encode_scene` (e.g. (F0,) for one scene and N candidates).
          class_id: (...) int class index.
          init_pose: (..., 7) target initial pose, world.
          candidate_pose: (..., 7) candidate pose, world.
          grasp_point: (..., 3) object frame (m).
          grasp_axis: (..., 3) object frame (need not be unit).
        """
        h = nn.relu(
            embedding
            + self.cand_proj(self.candidate_features(class_id, init_pose, candidate_pose, grasp_point, grasp_axis))
        )
        y = self.out(nn.relu(self.hidden(h)))
        n = len(self.spec.heads)
        length = nn.softplus(y[..., n]) * self.spec.length_scale if self.spec.kind == "reorientable" else None
        return Outputs(logits=y[..., :n], length=length)

    def __call__(self, heightmap, class_id, init_pose, candidate_pose, grasp_point, grasp_axis) -> Outputs:
        """Per-sample scoring: heightmap (..., 128, 128) and candidate inputs of the same leading shape."""
        return self.score(self.encode_scene(heightmap), class_id, init_pose, candidate_pose, grasp_point, grasp_axis)


def apply(spec: ModelSpec, params: Any, *args: Any, method: Any = None) -> Any:
    """``ScorerNet(spec).apply({"params": params}, *args, method=method)``, typed: :class:`Outputs` for
    ``__call__`` and :meth:`ScorerNet.score`, an embedding for :meth:`ScorerNet.encode_scene`."""
    return ScorerNet(spec).apply({"params": params}, *args, method=method)


def init_params(spec: ModelSpec, rng: jax.Array) -> Any:
    """Initial parameters of :class:`ScorerNet` (one sample's shapes)."""
    return ScorerNet(spec).init(rng, *example_inputs())["params"]


def example_inputs() -> tuple[jax.Array, ...]:
    """One sample of dummy inputs (heightmap, class_id, init_pose, candidate_pose, grasp_point, grasp_axis)."""
    pose = jnp.array([[0.5, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0]], jnp.float32)
    return (
        jnp.zeros((1, 128, 128), jnp.float32),
        jnp.zeros((1,), jnp.int32),
        pose,
        pose,
        jnp.zeros((1, 3), jnp.float32),
        jnp.array([[0.0, 0.0, 1.0]], jnp.float32),
    )


def param_shapes(spec: ModelSpec) -> Any:
    """Parameter shapes/dtypes (``jax.ShapeDtypeStruct`` pytree) of a spec, without computing anything."""
    return jax.eval_shape(lambda: init_params(spec, jax.random.key(0)))
