import fcntl
import os
import pickle

import numpy as np
import pytest
import torch

from recsm import RecSM, RecSMConfig
from recsm.data.synthetic import generate_clip
from recsm_export.export.pipeline import ExportOptions, export_bundle

# One torch thread per pytest-xdist worker, two workers on CI's two cores: more would only make the threads of the
# two workers wait on each other (spinning threads on an oversubscribed core run at a fraction of their speed).
torch.set_num_threads(1 if "PYTEST_XDIST_WORKER" in os.environ else 2)

# Fixtures that export a bundle (tens of seconds each on a 2-core machine): every test that needs one is slow.
EXPORTING_FIXTURES = {"tiny_bundle", "badly_calibrated", "shipped_bundle"}


def pytest_collection_modifyitems(items):
    """`pytest -m "not slow"` is the quick inner loop: it leaves out what exports, trains or evaluates at length."""
    for item in items:
        if EXPORTING_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def tiny_cfg() -> RecSMConfig:
    return RecSMConfig.preset("tiny")


@pytest.fixture()
def tiny_model(tiny_cfg) -> RecSM:
    torch.manual_seed(0)
    return RecSM(tiny_cfg).eval()


@pytest.fixture(scope="session")
def small_clip():
    """A generated 64x128 clip of 4 frames, shared by tests that only read it."""
    return generate_clip(seed=11, height=64, width=128, frames=4)


def stereo_batch(clip, index: int = 0):
    def t(img):
        return torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).unsqueeze(0).float()

    disp = torch.from_numpy(clip.disparity[index]).view(1, 1, *clip.disparity.shape[1:])
    return t(clip.left[index]), t(clip.right[index]), disp


def tiny_options(out, **overrides) -> ExportOptions:
    # gate_frames=2: the accuracy gate's synthetic clips at their shortest; only the precision-variant tests judge by it.
    settings = dict(k=[1, 2, 3], opset=17, height=64, width=128, out=out, frames=3, gate_frames=2, random_init=True,
                    preset="tiny", profile=False)
    settings.update(overrides)
    return ExportOptions(**settings)


@pytest.fixture(scope="session")
def tiny_bundle(tmp_path_factory):
    """Exported once per test run. Under pytest-xdist the workers share it: the first to ask exports it while the
    others wait on a lock (a second export at once would only halve the cores each gets), then read its report."""
    def export(root):
        return export_bundle(tiny_options(root / "tiny", profile=True, profile_runs=2, providers=["cpu", "cuda"]), log=lambda m: None)

    if "PYTEST_XDIST_WORKER" not in os.environ:
        return export(tmp_path_factory.mktemp("bundles"))
    shared = tmp_path_factory.getbasetemp().parent / "shared-bundles"  # this run's, common to its workers
    shared.mkdir(exist_ok=True)
    with open(shared / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        saved = shared / "tiny-report.pickle"  # written by this run's own fixture, nobody else's
        if saved.exists():
            return pickle.loads(saved.read_bytes())
        report = export(shared)
        saved.write_bytes(pickle.dumps(report))
        return report
