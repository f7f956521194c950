"""A tiny simulated collection for tests that read trials (the exports): one object, registered with its
analytic critical width (no calibration run), collected through `rig collect --mock --sim-speed max`.

Import explicitly; the session fixture `sim_collection` in conftest.py makes it once for the whole run."""
from __future__ import annotations

from pathlib import Path

from mock.catalog import load_catalog
from rig.cli import main

OBJECT = "can"


def make_sim_collection(data: Path, trials: int = 2, name: str = OBJECT) -> Path:
    """DATA with `trials` completed grasps of `name` (half stable, half slipping), plus any re-queued ones."""
    data.mkdir(parents=True, exist_ok=True)
    spec = load_catalog()[name]
    critical = spec.critical_opening_mm()
    (data / "objects.toml").write_text(
        f'[{name}]\ncategory = "{spec.category}"\nwidth_mm = {spec.width_mm}\nmass_g = {spec.mass_g}\n'
        f'critical_width_mm = {critical}\nnotes = ""\n[{name}.calibration]\nmethod = "test"\n'
        f'bracket = [{critical - 0.1}, {critical + 0.1}]\nattempts = 1\ntolerance = 0.5\nconverged = true\n')
    code = main(["collect", "--mock", "--sim-speed", "max", "--quiet", "--object", name, "--data", str(data),
                 "--trials", str(trials)])
    if code != 0:
        raise RuntimeError(f"rig collect exited {code}")
    return data
