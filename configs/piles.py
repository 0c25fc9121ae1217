"""Pile generation: the original work's protocol (8 objects, 0.4 m bin, released from 0.5 m)."""

from ml_collections import ConfigDict

from sim import pile


def get_config() -> ConfigDict:
    """The default pile config; see sim.pile.default_config for the fields."""
    return pile.default_config()
