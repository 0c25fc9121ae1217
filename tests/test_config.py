"""Config files and --config.* overrides."""

import pytest

from rb.config import apply_overrides, load_config, split_overrides
from rbcore.errors import ConfigError


def test_load_by_path_or_name():
    a = load_config("configs/piles.py")
    b = load_config("piles")
    assert a.to_dict() == b.to_dict()
    with pytest.raises(ConfigError, match=r"not found; configs/ has: .*piles"):
        load_config("nope")


def test_overrides_parse_types_and_reject_bad_ones():
    c = load_config("piles")
    apply_overrides(c, ["n_objects=5", "drop_height=1", "bin_center=(0.4,0.1)"])
    assert c.n_objects == 5 and c.drop_height == 1.0 and isinstance(c.drop_height, float)
    assert c.bin_center == (0.4, 0.1)
    with pytest.raises(ConfigError, match=r"unknown config field 'n_object'.*n_objects"):
        apply_overrides(c, ["n_object=3"])
    with pytest.raises(ConfigError, match="expected int"):
        apply_overrides(c, ["n_objects=2.5"])
    with pytest.raises(ConfigError, match="key=value"):
        apply_overrides(c, ["n_objects"])


def test_split_overrides():
    rest, ov = split_overrides(["generate", "piles", "--config.n_objects=3", "--config.drop_height", "0.4", "--n", "2"])
    assert rest == ["generate", "piles", "--n", "2"]
    assert ov == ["n_objects=3", "drop_height=0.4"]
