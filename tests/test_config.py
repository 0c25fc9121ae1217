"""Config files and --config.* overrides."""

import pytest

from rb.config import apply_overrides, load_config, shipped_config, split_overrides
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


def test_the_shipped_configs_are_found_from_any_folder(tmp_path, monkeypatch):
    from rb import bench, cli

    monkeypatch.chdir(tmp_path)
    assert load_config("configs/piles.py").to_dict() == load_config("piles").to_dict()
    out = tmp_path / "X"
    argv = ["generate", "piles", "--n", "1", "--workers", "1", "--out", str(out), "--config.n_objects=1"]
    assert cli.main([*argv, "--config.max_settle_time=0.5"]) == 0
    assert (out / "manifest.json").is_file()
    assert bench.get("scorer").arguments([], [])[0]["config"].kind == "pickable"


def test_a_config_file_in_the_working_folder_wins_over_the_shipped_one(tmp_path, monkeypatch):
    (tmp_path / "configs").mkdir()
    (tmp_path / "configs" / "piles.py").write_text(
        "from sim import pile\n\n\ndef get_config():\n    c = pile.default_config()\n    c.n_objects = 3\n"
        "    return c\n"
    )
    monkeypatch.chdir(tmp_path)
    assert load_config("configs/piles.py").n_objects == 3
    assert load_config(shipped_config("piles")).n_objects == 8


def test_an_installed_wheel_reads_the_configs_it_ships(tmp_path, monkeypatch):
    # pyproject.toml puts configs/ into the wheel as rb/configs; configs_dir() looks there first.
    from rbcore import paths

    (tmp_path / "rb" / "configs").mkdir(parents=True)
    monkeypatch.setattr(paths, "REPO_ROOT", tmp_path)
    assert paths.configs_dir() == tmp_path / "rb" / "configs"
    (tmp_path / "rb" / "configs").rmdir()
    assert paths.configs_dir() == tmp_path / "configs"


def test_the_wheel_holds_every_package_and_the_configs():
    import tomllib

    from rbcore.paths import REPO_ROOT

    tool = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    tree = {
        ".".join(p.parent.relative_to(REPO_ROOT).parts)
        for root in ("rbcore", "sim", "plan", "learn", "rb")
        for p in (REPO_ROOT / root).rglob("__init__.py")
    }
    assert set(tool["packages"]) == tree | {"rb.configs"}, "list a new package in pyproject.toml"
    assert tool["package-dir"] == {"rb.configs": "configs"} and (REPO_ROOT / "configs" / "piles.py").is_file()
