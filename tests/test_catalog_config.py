import pytest

from mock.catalog import CATEGORIES, CatalogError, load_catalog
from rig.config import ConfigError, load_config


def test_shipped_catalog_meets_the_spec():
    cat = load_catalog()
    assert len(cat) == 50
    assert {o.category for o in cat.values()} == set(CATEGORIES)
    for o in cat.values():
        assert o.width_mm < 77 and o.mass_g < 1000
        assert 0 < o.critical_opening_mm() < o.width_mm
        assert o.weight_n < 2 * o.friction * 40.0     # the 40 N gripper can hold it


@pytest.mark.parametrize("body, message", [
    ("[ball]\ncategory='sphere'\nwidth_mm=50\nmass_g=100\nfriction=0.5\ncolor=[1,2,3]\n", "'ball': missing key 'stiffness_n_per_mm'"),
    ("[ball]\ncategory='blob'\nwidth_mm=50\nmass_g=100\nfriction=0.5\nstiffness_n_per_mm=1\ncolor=[1,2,3]\n", "'ball': key 'category'"),
    ("[ball]\ncategory='sphere'\nwidth_mm='wide'\nmass_g=100\nfriction=0.5\nstiffness_n_per_mm=1\ncolor=[1,2,3]\n", "'ball': key 'width_mm'"),
    ("[ball]\ncategory='sphere'\nwidth_mm=50\nmass_g=100\nfriction=0.5\nstiffness_n_per_mm=1\ncolor=[1,2]\n", "'ball': key 'color'"),
    ("[ball]\ncategory='sphere'\nwidth_mm=50\nmass_g=100\nfriction=0.5\nstiffness_n_per_mm=1\ncolor=[1,2,3]\nfoo=1\n", "'ball': unknown key 'foo'"),
    ("[ball\n", "not valid TOML"),
])
def test_malformed_catalog_names_object_and_key(tmp_path, body, message):
    path = tmp_path / "cat.toml"
    path.write_text(body)
    with pytest.raises(CatalogError, match=message.replace("[", r"\[")):
        load_catalog(path)


def test_any_catalog_in_the_form_works(tmp_path):
    path = tmp_path / "cat.toml"
    path.write_text("[mystery]\ncategory='composite'\nwidth_mm=41.5\nmass_g=333\nfriction=0.7\n"
                    "stiffness_n_per_mm=2.5\ncolor=[10,20,30]\nfriction_jitter=0\n")
    (obj,) = load_catalog(path).values()
    assert obj.name == "mystery" and obj.friction_jitter == 0 and obj.height_mm == 60.0


def test_config_defaults_and_overrides(tmp_path):
    cfg = load_config()
    assert cfg["protocol"]["lift_mm"] == 30.0 and cfg["gripper"]["max_opening_mm"] == 77.0
    path = tmp_path / "rig.toml"
    path.write_text("[protocol]\nlift_mm = 25\n[tactile]\ncontroller_ids = [3, 4]\n")
    cfg = load_config(path)
    assert cfg["protocol"]["lift_mm"] == 25.0 and cfg["tactile"]["controller_ids"] == [3, 4]


@pytest.mark.parametrize("body, message", [
    ("[protocol]\nlift = 30\n", "unknown key 'lift'"),
    ("[protcol]\nlift_mm = 30\n", "unknown section"),
    ("[protocol]\nlift_mm = 'high'\n", "expected a number"),
    ("[tactile]\nid_scheme = 'XR9999'\n", "id_scheme"),
    ("[camera]\ncrop = [0, 0, 2000, 720]\n", "crop"),
    ("[protocol\n", "not valid TOML"),
])
def test_bad_config_is_one_clear_error(tmp_path, body, message):
    path = tmp_path / "rig.toml"
    path.write_text(body)
    with pytest.raises(ConfigError, match=message):
        load_config(path)


def test_missing_config_file_says_how_to_make_one(tmp_path):
    with pytest.raises(ConfigError, match="rig config init"):
        load_config(tmp_path / "nope.toml")
