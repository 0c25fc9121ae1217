"""The sensitivity variants of the pick diagnosis: what each changes in a motion context, undone on exit."""

from __future__ import annotations

import mujoco
import numpy as np

from diagnosis.contacts import SKIP_SELF

VARIANTS = (
    "base",
    "a_final_ignore_pile",
    "a_approach_ignore_pile",
    "b_margin0",
    "b_margin0_thin",
    "c_restarts32",
    "no_self_collision",
    "static",
    "abc",
)
THIN = 0.01  # m taken off the Panda link capsules' radii in b_margin0_thin


class Variant:
    """Temporarily changes a context (config, checker margin, robot capsule radii) for a variant."""

    def __init__(self, ctx, name: str):
        self.ctx, self.name = ctx, name

    def __enter__(self):
        from rb import pipeline

        ctx, n = self.ctx, self.name
        self.saved = (ctx.config, ctx.checker.margin)
        self.sizes = None
        self.unpatch = False
        if n in ("c_restarts32", "abc"):
            ctx.config = pipeline._with_restarts(ctx.config, 32)
        if n == "static":
            ctx.config = ctx.config.copy_and_resolve_references()
            ctx.config.pick_checks = "static"
        if n in ("b_margin0", "b_margin0_thin", "abc"):
            ctx.checker.margin = 0.0
        if n == "b_margin0_thin":
            m = ctx.checker.model
            ids = [i for i, nm in enumerate(ctx.checker._names) if nm.startswith("panda/link")]
            self.sizes = (ids, m.geom_size[ids, 0].copy())
            m.geom_size[ids, 0] = np.maximum(m.geom_size[ids, 0] - THIN, 0.01)
        if n == "no_self_collision":
            # The checker's contact count with robot-robot contacts left out (explicit pairs cannot be switched off
            # by their margin: MuJoCo's capsule collider reports contacts beyond a negative margin).
            ch = ctx.checker
            robot = np.array([nm.startswith(("panda/", "gripper/")) for nm in ch._names])

            def collide(q, margin, ch=ch, robot=robot):
                used = ch.margin if margin is None else margin
                ch._apply_margin(used)
                d = ch.data
                d.qpos[ch._qadr] = q
                mujoco.mj_kinematics(ch.model, d)
                mujoco.mj_collision(ch.model, d)
                ch.n_checks += 1
                g = d.contact.geom[: d.ncon]
                keep = ~(robot[g[:, 0]] & robot[g[:, 1]])
                return int(np.count_nonzero((d.contact.dist[: d.ncon] < used) & keep))

            ch._collide = collide
            self.unpatch = True
            SKIP_SELF[0] = True
        return {
            "ignore_pile_final": n in ("a_final_ignore_pile", "abc"),
            "ignore_pile_approach": n == "a_approach_ignore_pile",
        }

    def __exit__(self, *exc):
        self.ctx.config, self.ctx.checker.margin = self.saved
        if self.sizes is not None:
            ids, r = self.sizes
            self.ctx.checker.model.geom_size[ids, 0] = r
        if self.unpatch:
            del self.ctx.checker._collide
            SKIP_SELF[0] = False
        self.ctx.checker.ignore_pile(False)
