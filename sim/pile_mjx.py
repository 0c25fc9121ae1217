"""Batched pile generation on MJX: many piles of one class composition simulated in parallel.

The protocol is that of :mod:`sim.pile` (same draws, release schedule, window settle test, bin removal), written
for ONE pile and batched with ``jax.vmap`` at :func:`simulate_batch`. MJX compiles one program per model, and a
model fixes the class composition, so batching pays only for piles that share their classes (e.g. benchmarks or
datasets of fixed composition); mixed-composition piles go through the process pool of :mod:`sim.pile`.
"""

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from ml_collections import ConfigDict
from mujoco import mjx

from rb.version import code_version
from sim import pile as pile_lib
from sim.settle import SettleParams


class PileState(NamedTuple):
    """Per-pile loop state: MJX data, quiet-window counters (n,), last window poses (n, 7), windows run."""

    data: mjx.Data
    quiet: jax.Array
    prev: jax.Array
    windows: jax.Array


def _quat_angle(a: jax.Array, b: jax.Array) -> jax.Array:
    return 2.0 * jnp.arccos(jnp.clip(jnp.abs(jnp.sum(a * b, axis=-1)), -1.0, 1.0))


class MjxPileSimulator:
    """Compiled pile simulation for one class composition.

    Args:
      classes: Class per object (the composition shared by the batch).
      config: Pile config (:func:`sim.pile.default_config`).
      params: Settle test parameters.
    """

    def __init__(self, classes: Sequence[str], config: ConfigDict, params: SettleParams = SettleParams()):
        pile_lib.validate_config(config)
        self.classes = tuple(classes)
        self.config = config
        self.params = params
        self.world = pile_lib.build_pile_world(self.classes, config, with_bin=True, visuals=False)
        self.m_bin = mjx.put_model(self.world.model)
        # MJX fixes the geom set at put_model, so the bin is "removed" by sinking its walls far below the table.
        walls = jnp.asarray(self.world.bin_geoms)
        self.m_open = self.m_bin.replace(geom_pos=self.m_bin.geom_pos.at[walls, 2].add(-10.0))
        n = len(self.classes)
        self.qadr = jnp.asarray(self.world.object_qpos_adr[:, None] + np.arange(7))
        self.vadr = jnp.asarray(self.world.object_dof_adr[:, None] + np.arange(6))
        self.parked = jnp.asarray(pile_lib.parked_poses(n))
        self.release_steps = max(1, round(config.release_interval / config.timestep))
        self.window_steps = max(1, round(params.window / config.timestep))
        self.max_windows = int(np.ceil(config.max_settle_time / params.window))
        self._run = jax.jit(jax.vmap(self._simulate_one))

    def _drop_phase(self, d: mjx.Data, release: jax.Array) -> mjx.Data:
        n = len(self.classes)
        idx = jnp.arange(n)

        def step(d, k):
            current = k // self.release_steps
            fresh = (idx == current) & (k % self.release_steps == 0)
            parked = idx > current
            poses = d.qpos[self.qadr]
            poses = jnp.where(parked[:, None], self.parked, jnp.where(fresh[:, None], release, poses))
            qvel = d.qvel.at[self.vadr].set(jnp.where((parked | fresh)[:, None], 0.0, d.qvel[self.vadr]))
            d = d.replace(qpos=d.qpos.at[self.qadr].set(poses), qvel=qvel)
            return mjx.step(self.m_bin, d), None

        d, _ = jax.lax.scan(step, d, jnp.arange(n * self.release_steps))
        return d

    def _settle_phase(self, m: mjx.Model, d: mjx.Data) -> tuple[mjx.Data, jax.Array]:
        p = self.params

        def window(s: PileState) -> PileState:
            d = jax.lax.fori_loop(0, self.window_steps, lambda _, x: mjx.step(m, x), s.data)
            poses = d.qpos[self.qadr]
            still = (jnp.linalg.norm(poses[:, :3] - s.prev[:, :3], axis=-1) < p.pos_tol) & (
                _quat_angle(poses[:, 3:], s.prev[:, 3:]) < p.rot_tol
            )
            return PileState(d, jnp.where(still, s.quiet + 1, 0), poses, s.windows + 1)

        def busy(s: PileState) -> jax.Array:
            return (s.windows < self.max_windows) & jnp.any(s.quiet < p.n_windows)

        n = len(self.classes)
        s0 = PileState(d, jnp.zeros(n, jnp.int32), d.qpos[self.qadr], jnp.zeros((), jnp.int32))
        s = jax.lax.while_loop(busy, window, s0)
        return s.data, jnp.all(s.quiet >= p.n_windows)

    def _simulate_one(self, d0: mjx.Data, release: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        d = self._drop_phase(d0, release)
        d, settled_bin = self._settle_phase(self.m_bin, d)
        d, settled = self._settle_phase(self.m_open, d)
        return d.qpos[self.qadr], settled & settled_bin, d.time

    def initial_data(self, batch: int) -> mjx.Data:
        """Batched MJX data (batch,) with every object parked."""
        d = mujoco.MjData(self.world.model)
        self.world.set_object_poses(d, pile_lib.parked_poses(len(self.classes)))
        d0 = mjx.put_data(self.world.model, d)
        return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (batch, *x.shape)), d0)

    def simulate_batch(self, seeds: Sequence[int]) -> list[pile_lib.Pile]:
        """Simulates one pile per seed (all with this composition); draws as :func:`sim.pile.draw`, classes fixed."""
        c = self.config
        releases = []
        for s in seeds:
            plan = pile_lib.draw(int(s), c)
            releases.append(plan.release_poses)
        release = jnp.asarray(np.stack(releases))
        d0 = jax.device_put(self.initial_data(len(seeds)))
        poses, settled, t = jax.block_until_ready(self._run(d0, release))
        poses, settled, t = np.asarray(poses), np.asarray(settled), np.asarray(t)
        out = []
        for k, s in enumerate(seeds):
            keep = pile_lib.on_table(poses[k], c)
            out.append(
                pile_lib.Pile(
                    seed=int(s),
                    classes=tuple(cl for cl, f in zip(self.classes, keep, strict=True) if f),
                    poses=poses[k][keep],
                    discarded=tuple(cl for cl, f in zip(self.classes, keep, strict=True) if not f),
                    settled=bool(settled[k]),
                    sim_time=float(t[k]),
                    config=pile_lib.config_dict(c),
                    code_version=code_version(),
                    engine="mjx",
                )
            )
        return out
