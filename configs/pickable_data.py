"""The pickable dataset: 1,000 training piles split 900 / 100 into train / val by pile, 50 test piles."""

from ml_collections import ConfigDict

from rb import datagen


def get_config() -> ConfigDict:
    """The default pickable-data config; see rb.datagen.default_pickable_config for the fields."""
    return datagen.default_pickable_config()
