import torch.nn.functional as F
from recsm import RecSM
from recsm.model.network import StepResult
from recsm.model.resample import upsample_disparity, downsample_disparity

class HalfSize(RecSM):
    def step(self, left, right, prev_disp=None, k=None, tiled_correlation=True):
        small = lambda x: F.avg_pool2d(x, 2)
        r = super().step(small(left), small(right), None if prev_disp is None else downsample_disparity(prev_disp, 2), k, tiled_correlation)
        # The state by nearest neighbour: pooling it again next frame gives it back exactly.
        state = 2.0 * r.state.repeat_interleave(2, dim=2).repeat_interleave(2, dim=3)
        return StepResult(state, upsample_disparity(r.shown, 2))

