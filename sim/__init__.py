"""The simulated world: robot, grippers, objects, scenes, perception stand-ins and settle simulation."""
