import os

os.environ.setdefault("WANDB_MODE", "offline")

from torchrl_diffil.runtime import use_recipe_defaults  # noqa: E402

use_recipe_defaults()  # as the recipes run: MUJOCO_GL=egl, LP_NUM_THREADS=0

import pytest  # noqa: E402
import torch  # noqa: E402


@pytest.fixture(autouse=True)
def _seed_and_threads():
    # One thread: on this 2-core machine torch's thread pool slows down >10x as soon as
    # another process is busy.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def data_dir(tmp_path_factory):
    """One dataset cache for the whole session (tiny datasets are built once)."""
    return tmp_path_factory.mktemp("datasets")
