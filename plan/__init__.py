"""CPU motion planning: IK of the suction TCP, collision checking on a planning model, OMPL RRT-Connect.

Free of JAX (planning must not pay JAX start-up). Each name is imported from the module that defines it.
"""
