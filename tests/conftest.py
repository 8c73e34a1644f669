import numpy as np
import pytest
import torch

from recsm import RecSM, RecSMConfig
from recsm.data.synthetic import generate_clip
from recsm_export.export.pipeline import ExportOptions, export_bundle

torch.set_num_threads(2)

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
    settings = dict(k=[1, 2, 3], opset=17, height=64, width=128, out=out, frames=3, random_init=True, preset="tiny",
                    profile=False)
    settings.update(overrides)
    return ExportOptions(**settings)


@pytest.fixture(scope="session")
def tiny_bundle(tmp_path_factory):
    out = tmp_path_factory.mktemp("bundles") / "tiny"
    report = export_bundle(tiny_options(out, profile=True, profile_runs=2, providers=["cpu", "cuda"]), log=lambda m: None)
    return report
