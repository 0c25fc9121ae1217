"""Constants of the task's world, stated once: where the pile lies and the grid of its heightmap.

World frame: the robot's base at the origin, z up, the table top at z = 0. Config defaults (``sim.pile``,
``sim.raycast``, the pipeline) take their values from here; a config may still move them for an experiment.
"""

PILE_CENTER_XY: tuple[float, float] = (0.5, 0.0)  # m, world: the centre of the bin the pile is dropped into

# The pile heightmap (the learned scorers' input, stored in every dataset): a square grid of HEIGHTMAP_SIZE pixels
# a side, HEIGHTMAP_RESOLUTION apart, centred on HEIGHTMAP_CENTER_XY; row 0 is the +y edge, column 0 the -x edge.
HEIGHTMAP_SIZE = 128
HEIGHTMAP_SHAPE: tuple[int, int] = (HEIGHTMAP_SIZE, HEIGHTMAP_SIZE)
HEIGHTMAP_RESOLUTION = 0.004  # m per pixel
HEIGHTMAP_CENTER_XY: tuple[float, float] = PILE_CENTER_XY
