"""MJX pile batching against the MuJoCo C protocol (slow: compiling the MJX pile program takes ~1 min on CPU)."""

import numpy as np
import pytest

from sim import pile


@pytest.mark.slow
def test_mjx_piles_follow_the_c_protocol():
    from sim import pile_mjx

    c = pile.default_config()
    c.classes = ("036_wood_block", "003_cracker_box")
    c.n_objects = 2
    classes = pile.draw(0, c).classes
    seeds = [s for s in range(40) if pile.draw(s, c).classes == classes][:2]
    sim = pile_mjx.MjxPileSimulator(classes, c)
    piles = sim.simulate_batch(seeds)
    for p in piles:
        ref = pile.simulate_pile(p.seed, c)
        assert p.engine == "mjx" and p.settled and ref.settled
        assert p.classes == ref.classes
        # Both engines leave the objects resting on the table inside the bin area (chaotic, so not equal).
        assert np.all(np.abs(p.poses[:, :2] - np.asarray(c.bin_center)) < 0.3)
        assert np.all((p.poses[:, 2] > 0.0) & (p.poses[:, 2] < 0.15))
        assert abs(p.sim_time - ref.sim_time) < 2.0
