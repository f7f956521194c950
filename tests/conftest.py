"""Shared fixtures. python-can must never pick up a user's ~/can.conf or CAN_* variables in tests."""
import os

import pytest
import torch

from tests.sim_collection import make_sim_collection

for var in [v for v in os.environ if v.startswith("CAN_")]:
    os.environ.pop(var)

# Four unseen objects for the acquisition acceptance checks: light, heavy, slippery, soft.
ACCEPTANCE_CATALOG = """
[light_box]
category = "prism"
width_mm = 48.0
height_mm = 70.0
mass_g = 40.0
friction = 0.8
stiffness_n_per_mm = 0.06
color = [200, 60, 60]
friction_jitter = 0.0

[heavy_jar]
category = "cylinder"
width_mm = 68.0
height_mm = 110.0
mass_g = 800.0
friction = 0.7
stiffness_n_per_mm = 2.2
color = [60, 60, 200]
friction_jitter = 0.0

[slippery_ball]
category = "sphere"
width_mm = 58.0
height_mm = 58.0
mass_g = 160.0
friction = 0.22
stiffness_n_per_mm = 1.1
color = [230, 230, 240]
friction_jitter = 0.0

[soft_toy]
category = "composite"
width_mm = 66.0
height_mm = 90.0
mass_g = 70.0
friction = 0.9
stiffness_n_per_mm = 0.035
color = [220, 170, 90]
friction_jitter = 0.0
"""


@pytest.fixture(scope="session")
def acceptance_catalog(tmp_path_factory):
    path = tmp_path_factory.mktemp("catalog") / "unseen.toml"
    path.write_text(ACCEPTANCE_CATALOG)
    return path


@pytest.fixture(scope="session")
def sim_collection(tmp_path_factory):
    """A tiny simulated collection (tests/sim_collection.py: 2 grasps of one object), made once; read only."""
    return make_sim_collection(tmp_path_factory.mktemp("sim_collection") / "data")


@pytest.fixture(scope="module")
def one_torch_thread():
    """Small models on a shared 2-core machine: a second intra-op thread mostly waits for a core."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
