"""Batched pile generation on MJX: many piles of one class composition simulated in parallel.

The protocol is that of :mod:`sim.pile` (same draws, release schedule, window settle test, bin removal), written
for ONE pile and batched with ``jax.vmap`` at :func:`simulate_batch`. MJX compiles one program per model, and a
model fixes the class composition, so batching pays only for piles that share their classes (e.g. benchmarks or
datasets of fixed composition); mixed-composition piles go through the process pool of :mod:`sim.pile`. Two steps
of the C protocol are not batched here: the containment rule (``keep_box``) and the still test (``still_time``).
"""

import time
from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from ml_collections import ConfigDict

from rbcore.version import code_version
from sim import pile as pile_lib
from sim.mjx_import import mjx
from sim.settle import SettleParams


class PileState(NamedTuple):
    """Per-pile loop state.

    Attributes:
      data: MJX data.
      step: Steps taken.
      phase: 0 dropping, 1 settling in the bin, 2 settling with the bin removed, 3 done.
      quiet: (n,) consecutive quiet windows per object.
      prev: (n, 7) poses at the last window boundary.
      windows: Windows spent in the current settle phase.
      settled: Whether every settle phase so far ended with all objects at rest.
    """

    data: mjx.Data
    step: jax.Array
    phase: jax.Array
    quiet: jax.Array
    prev: jax.Array
    windows: jax.Array
    settled: jax.Array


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
        # A plane table: on MJX, box-mesh contacts let resting objects slide (plane-mesh ones agree with C);
        # leaving the table is judged by its footprint, as for MuJoCo C piles.
        self.world = pile_lib.build_pile_world(self.classes, config, with_bin=True, visuals=False, table_type="plane")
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
        self._compiled: dict[int, Any] = {}

    def compile(self, batch: int) -> float:
        """Compiles the batched program for ``batch`` piles ahead of time; returns the seconds it took."""
        if batch in self._compiled:
            return 0.0
        t = time.perf_counter()
        d0 = jax.device_put(self.initial_data(batch))
        release = jnp.zeros((batch, len(self.classes), 7))
        self._compiled[batch] = self._run.lower(d0, release).compile()
        return time.perf_counter() - t

    def _simulate_one(self, d0: mjx.Data, release: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        # One while loop over settle windows with a phase counter, so mjx.step is traced (and compiled) once.
        n = len(self.classes)
        idx = jnp.arange(n)
        p = self.params
        drop_steps = n * self.release_steps

        def physics_step(k: jax.Array, carry: tuple[mjx.Data, jax.Array, jax.Array]):
            d, step, phase = carry
            current = jnp.where(phase == 0, step // self.release_steps, n)
            fresh = (idx == current) & (step % self.release_steps == 0)
            parked = idx > current
            poses = d.qpos[self.qadr]
            poses = jnp.where(parked[:, None], self.parked, jnp.where(fresh[:, None], release, poses))
            qvel = d.qvel.at[self.vadr].set(jnp.where((parked | fresh)[:, None], 0.0, d.qvel[self.vadr]))
            d = d.replace(qpos=d.qpos.at[self.qadr].set(poses), qvel=qvel)
            m = self.m_bin.replace(geom_pos=jnp.where(phase == 2, self.m_open.geom_pos, self.m_bin.geom_pos))
            return mjx.step(m, d), step + 1, phase

        def window(s: PileState) -> PileState:
            d, step, _ = jax.lax.fori_loop(0, self.window_steps, physics_step, (s.data, s.step, s.phase))
            poses = d.qpos[self.qadr]
            still = (jnp.linalg.norm(poses[:, :3] - s.prev[:, :3], axis=-1) < p.pos_tol) & (
                _quat_angle(poses[:, 3:], s.prev[:, 3:]) < p.rot_tol
            )
            settling = s.phase > 0
            quiet = jnp.where(settling & still, s.quiet + 1, 0)
            windows = s.windows + settling.astype(jnp.int32)
            all_quiet = jnp.all(quiet >= p.n_windows)
            leave = jnp.where(settling, all_quiet | (windows >= self.max_windows), step >= drop_steps)
            settled = s.settled & jnp.where(settling & leave, all_quiet, True)
            return PileState(
                data=d,
                step=step,
                phase=s.phase + leave.astype(jnp.int32),
                quiet=jnp.where(leave, 0, quiet),
                prev=poses,
                windows=jnp.where(leave, 0, windows),
                settled=settled,
            )

        zero = jnp.zeros((), jnp.int32)
        s0 = PileState(d0, zero, zero, jnp.zeros(n, jnp.int32), d0.qpos[self.qadr], zero, jnp.ones((), bool))
        s = jax.lax.while_loop(lambda s: s.phase < 3, window, s0)
        return s.data.qpos[self.qadr], s.settled, s.data.time

    def initial_data(self, batch: int) -> mjx.Data:
        """Batched MJX data (batch,) with every object parked."""
        d = mujoco.MjData(self.world.model)
        self.world.set_object_poses(d, pile_lib.parked_poses(len(self.classes)))
        d0 = mjx.put_data(self.world.model, d)
        return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (batch, *x.shape)), d0)

    def step_throughput(self, batch: int, n_steps: int, seed: int = 0) -> tuple[float, float]:
        """Env-steps/s of the pile model mid-drop: all objects released at once, stacked 0.15 m apart in z.

        Returns:
          (compile seconds, env-steps per second) for ``batch`` piles stepped ``n_steps`` times.
        """
        plan = pile_lib.draw(seed, self.config)
        release = np.repeat(plan.release_poses[None], batch, axis=0)
        release[:, :, 2] = 0.1 + 0.15 * np.arange(len(self.classes))[None, :]
        d0 = self.initial_data(batch)
        d0 = d0.replace(qpos=d0.qpos.at[:, self.qadr].set(jnp.asarray(release)))

        def run(d):
            return jax.lax.scan(
                lambda x, _: (jax.vmap(mjx.step, in_axes=(None, 0))(self.m_bin, x), None), d, None, length=n_steps
            )[0]

        d0 = jax.device_put(d0)
        t = time.perf_counter()
        compiled = jax.jit(run).lower(d0).compile()
        compile_s = time.perf_counter() - t
        jax.block_until_ready(compiled(d0))
        t = time.perf_counter()
        jax.block_until_ready(compiled(d0))
        return compile_s, batch * n_steps / (time.perf_counter() - t)

    def simulate_batch(self, seeds: Sequence[int]) -> list[pile_lib.Pile]:
        """Simulates one pile per seed (all with this composition); draws as :func:`sim.pile.draw`, classes fixed."""
        c = self.config
        releases = []
        for s in seeds:
            plan = pile_lib.draw(int(s), c)
            releases.append(plan.release_poses)
        release = jnp.asarray(np.stack(releases))
        self.compile(len(seeds))
        d0 = jax.device_put(self.initial_data(len(seeds)))
        poses, settled, t = jax.block_until_ready(self._compiled[len(seeds)](d0, release))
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
