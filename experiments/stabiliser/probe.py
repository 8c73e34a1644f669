"""Session 30's stabiliser probe (scratch): the rule is in docs/experiments.md ("Stabiliser")."""
import json, sys, time
import numpy as np, torch

from recsm.data.synthetic import generate_clip
from recsm.data.texture_bank import TextureBank
from recsm.evaluation.closed_loop import run_closed_loop, to_tensor
from recsm.evaluation.dev_set import DevSetConfig, dev_clips, paired_difference
from recsm.evaluation.metrics import d1
from recsm.evaluation.stability import noisy_still_frames
from recsm.evaluation.baselines import sgbm_for_width, sgbm_disparity
from recsm.model.checkpoint import load_checkpoint

GREY = np.array([0.299, 0.587, 0.114], np.float32)


def box_mean(x, radius):
    """Mean over a (2r+1)^2 window, edges clamped (the window shrinks at the border)."""
    pad = np.pad(x, radius, mode="edge")
    c = np.cumsum(np.cumsum(pad, 0), 1)
    c = np.pad(c, ((1, 0), (1, 0)))
    n = 2 * radius + 1
    return (c[n:, n:] - c[:-n, n:] - c[n:, :-n] + c[:-n, :-n]) / (n * n)


class Stabiliser:
    def __init__(self, gain=0.3, still=4.0, moving=8.0, jump=3.0, radius=2):
        self.gain, self.still, self.moving, self.jump, self.radius = gain, still, moving, jump, radius
        self.grey = self.shown = None

    def __call__(self, left, x):
        grey = left.astype(np.float32) @ GREY
        if self.shown is None:
            self.grey, self.shown = grey, x.copy()
            return self.shown
        m = box_mean(np.abs(grey - self.grey), self.radius)
        a = self.gain + (1 - self.gain) * np.clip((m - self.still) / (self.moving - self.still), 0, 1)
        a = np.where(np.abs(x - self.shown) > self.jump, 1.0, a)
        self.shown = (self.shown + a * (x - self.shown)).astype(np.float32)
        self.grey = grey
        return self.shown


def stabilised(lefts, preds):
    s = Stabiliser()
    return np.stack([s(l, p) for l, p in zip(lefts, preds)])


def seq_d1(preds, clip):
    return float(np.nanmean([d1(preds[i], clip.disparity[i], clip.valid[i]) for i in range(1, len(clip))]))


@torch.no_grad()
def flicker(model, clip, frame=0, sigma=2.0, frames=20, first=10, seed=0):
    rng = np.random.default_rng(seed)
    lefts = noisy_still_frames(clip.left[frame], frames, sigma, rng)
    rights = noisy_still_frames(clip.right[frame], frames, sigma, rng)
    state, shown = None, []
    for l, r in zip(lefts, rights):
        res = model.step(to_tensor(l), to_tensor(r), state, k=None)
        state = res.state
        shown.append(res.shown[0, 0].numpy())
    shown = np.stack(shown)
    stab = stabilised(lefts, shown)
    m = sgbm_for_width(lefts.shape[2])
    sg = [sgbm_disparity(m, l, r) for l, r in zip(lefts[first - 1:], rights[first - 1:])]
    def p99(seq):
        return float(np.mean([np.percentile(np.abs(seq[i] - seq[i - 1]), 99) for i in range(first, frames)]))
    sgf = np.nanmean([np.percentile(np.abs(sg[i] - sg[i - 1])[(sg[i] > 0) & (sg[i - 1] > 0)], 99) for i in range(1, len(sg))])
    return {"raw": p99(shown), "stabilised": p99(stab), "sgbm": float(sgf)}


if __name__ == "__main__":
    torch.set_num_threads(int(sys.argv[2]) if len(sys.argv) > 2 else 1)
    model = load_checkpoint(sys.argv[1]); model.eval()
    gen = generate_clip(900001, 256, 512, 30)
    print("flicker generated 900001 frame 0:", flicker(model, gen), flush=True)
    bank = TextureBank.load("/work/runs/textures") if hasattr(TextureBank, "load") else TextureBank("/work/runs/textures")
    rows = {"flying": ([], []), "road": ([], [])}
    t0 = time.time()
    for n, (kind, clip) in enumerate(dev_clips(DevSetConfig(), bank)):
        preds = run_closed_loop(model, clip)
        rows[kind][0].append(seq_d1(preds, clip))
        rows[kind][1].append(seq_d1(stabilised(clip.left, preds), clip))
        if n % 20 == 0:
            print(n, kind, f"{time.time() - t0:.0f}s", flush=True)
    out = {}
    for kind, (raw, stab) in rows.items():
        diff = paired_difference(np.array(stab), np.array(raw))
        out[kind] = {"raw": float(np.mean(raw)), "stabilised": float(np.mean(stab)), "diff": diff.__dict__ if diff else None}
        print(kind, out[kind], flush=True)
    json.dump({"dev": out, "raw": rows}, open("/work/runs/stab/dev.json", "w"), indent=1, default=float)
