"""Which confidence ships, decided on held-out families of generated clips (docs/experiments.md, confidence-families).

A design that ranks one kind of generated clip well can rank real video badly: the learned head did (issue 53).
So the candidates are judged family by family, each family a different way of making clips, and a learned
design is adopted only where it beats the analytic map (model/analytic_confidence.py) on every one of them,
fitted without the family it is judged on (and the family of the same scenes). Real clips never enter here: they
accept or refuse the choice after.

Per family the shipped network runs its clips closed loop at K; for every pixel of frames 1..N-1 are kept whether
the shown disparity is wrong (KITTI's rule), the head's logit and the analytic map's two terms, and whether it has
ground truth and is seen in both views. The study scores every pixel with ground truth (`pixels="all"`, as real
ground truth does: KITTI's disp_occ, the Aloe protocol), or only those seen in both views (`"visible"`, the
generator's `valid`, which leaves out exactly the occluded and outside pixels the right view cannot confirm).
The same pixels give the taxonomy of the wrong pixels: why they are wrong (outside the right view, occluded in it,
at a depth edge, moving, textureless) and how photometrically visible each kind is.

`python -m recsm.evaluation.confidence_families --out DIR` writes DIR/report.json and DIR/report.md.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from recsm.data.sensor_effects import MATCHED_RIG, CameraSettings, seen_by_rig
from recsm.data.flying import FlyingSettings, generate_flying_clip
from recsm.data.synthetic import DEV_FLYING_SEEDS, DEV_ROAD_SEEDS, StereoClip, generate_clip
from recsm.data.texture_bank import TextureBank
from recsm.evaluation.closed_loop import to_tensor
from recsm.model.analytic_confidence import SCORE_FLOOR, AnalyticConfidenceConfig, analytic_terms
from recsm.model.checkpoint import SHIPPED_CHECKPOINT, load_checkpoint
from recsm.model.network import RecSM
from recsm.training.synthetic_source import training_seeds
from recsm_export.files.json_text import json_text
from recsm_export.files.staging import write_file_atomically
from recsm_export.runtime.left_right import FLOOR as LEFT_RIGHT_FLOOR
from recsm_export.runtime.left_right import left_right_difference
from recsm_export.metrics.sparsification import calibration, d1_ratio, sparsification

FAMILIES = ("flying-photo", "road-procedural", "road-photo", "no-camera", "view-mismatch", "crowded",
            "dead-leaves", "matched-rig", "dead-leaves-matched")
# Families made of generator parts no candidate trained on (confidence-families-unseen-parts): the same scenes as
# the family named, seen by a matched rig, share its dev seeds, so the pair differs by the rig alone.
SAME_SCENES = {"matched-rig": "flying-photo", "dead-leaves-matched": "dead-leaves"}
# Two cameras that differ as much as cheap real rigs do: exposure, colour balance and gamma per view.
MISMATCHED_RIG = CameraSettings(view_gain_spread=0.35, colour_balance=0.2, gamma=(0.7, 1.4))
CROWDED = FlyingSettings(min_objects=22, max_objects=34, max_disparity_fraction=0.34, bar_probability=0.3)
DEAD_LEAVES = FlyingSettings(dead_leaves_probability=1.0)
SEED_OFFSET = 500  # dev seeds from here on: the head's held-out clips use the first ones
PIXEL_SETS = ("all", "visible")
CATEGORIES = ("outside", "occluded", "depth-edge", "moving", "textureless", "other")


@dataclass(frozen=True)
class FamilyStudyConfig:
    out: str = field(default="runs/confidence-families", metadata={"help": "folder for report.json and report.md"})
    checkpoint: str = field(default=str(SHIPPED_CHECKPOINT), metadata={"help": "the network (with its head) under study"})
    texture_bank: str | None = field(default="runs/textures", metadata={"help": "photographs for the photo families; None: procedural"})
    clips: int = 10  # dev clips per family
    calibration_clips: int = 4  # training-seed clips per family, for the fixed scales and Platt scaling
    frames: int = 8
    height: int = 160
    width: int = 384
    k: int = 3
    window: int = 7
    pixels: str = field(default="all", metadata={"help": "which pixels are scored: all (every pixel with ground truth) or visible (seen in both views)"})
    max_fit_pixels: int = 400_000
    threads: int = 2
    seed: int = 53

    def __post_init__(self) -> None:
        if self.clips < 1 or self.calibration_clips < 1 or self.frames < 2:
            raise ValueError("need at least one dev clip and one calibration clip per family, and two frames per clip")
        if self.pixels not in PIXEL_SETS:
            raise ValueError(f"pixels must be one of {', '.join(PIXEL_SETS)}, got {self.pixels!r}")


def family_clip(family: str, seed: int, cfg: FamilyStudyConfig, bank: TextureBank | None) -> StereoClip:
    h, w, n = cfg.height, cfg.width, cfg.frames
    if family == "flying-photo":
        return seen_by_rig(generate_flying_clip(seed, h, w, n, bank))
    if family == "road-procedural":
        return seen_by_rig(generate_clip(seed, h, w, n))
    if family == "road-photo":
        return seen_by_rig(generate_clip(seed, h, w, n, bank=bank, photo_share=1.0))
    if family == "no-camera":
        return generate_flying_clip(seed, h, w, n, bank) if seed % 2 else generate_clip(seed, h, w, n, bank=bank)
    if family == "view-mismatch":
        return seen_by_rig(generate_flying_clip(seed, h, w, n, bank), MISMATCHED_RIG)
    if family == "crowded":
        return seen_by_rig(generate_flying_clip(seed, h, w, n, bank, CROWDED))
    if family == "dead-leaves":
        return seen_by_rig(generate_flying_clip(seed, h, w, n, None, DEAD_LEAVES))
    if family == "matched-rig":
        return seen_by_rig(generate_flying_clip(seed, h, w, n, bank), MATCHED_RIG)
    if family == "dead-leaves-matched":
        return seen_by_rig(generate_flying_clip(seed, h, w, n, None, DEAD_LEAVES), MATCHED_RIG)
    raise ValueError(f"unknown family {family!r}; choose one of {', '.join(FAMILIES)}")


def fit_families(family: str) -> list[str]:
    """The families a learned design judged on `family` is fitted on: every other, less the one of the same scenes
    (SAME_SCENES), whose pixels differ from the family's only by the rig."""
    scenes = SAME_SCENES.get(family, family)
    return [f for f in FAMILIES if SAME_SCENES.get(f, f) != scenes]


def dev_seeds(family: str, count: int) -> list[int]:
    family = SAME_SCENES.get(family, family)
    seeds = DEV_ROAD_SEEDS if family.startswith("road") else DEV_FLYING_SEEDS
    start = SEED_OFFSET + 100 * FAMILIES.index(family)
    return list(seeds[start:start + count])


@dataclass
class PixelTable:
    """Every pixel of a family's frames 1..N-1, one entry each."""

    wrong: np.ndarray  # bool; False without ground truth
    head_logit: np.ndarray
    photometric: np.ndarray  # e, 8-bit levels
    gradient: np.ndarray  # g, pixels
    photometric_frame: np.ndarray  # e / the frame's mean e
    gradient_frame: np.ndarray
    left_right: np.ndarray  # |d_left - d_right(x - d_left)| px, the mirrored pass's (runtime/left_right.py)
    category: np.ndarray  # index into CATEGORIES
    has_truth: np.ndarray  # bool: a ground-truth disparity > 0
    visible: np.ndarray  # bool: seen in both views (the generator's valid)
    frame: np.ndarray  # int32, the frame the pixel is of: unique within a table

    @staticmethod
    def concatenate(tables: list["PixelTable"]) -> "PixelTable":
        offsets = np.cumsum([0] + [int(t.frame.max()) + 1 if t.frame.size else 0 for t in tables[:-1]])
        columns = {f.name: np.concatenate([getattr(t, f.name) for t in tables]) for f in dataclasses.fields(PixelTable) if f.name != "frame"}
        return PixelTable(**columns, frame=np.concatenate([t.frame + o for t, o in zip(tables, offsets)]).astype(np.int32))

    def where(self, keep: np.ndarray) -> "PixelTable":
        return PixelTable(*(getattr(self, f.name)[keep] for f in dataclasses.fields(PixelTable)))

    def scored(self, pixels: str) -> np.ndarray:
        """The pixels a study with this pixel set scores."""
        return self.has_truth & self.visible if pixels == "visible" else self.has_truth


def network_digest(model: RecSM) -> str:
    """What a pixel table depends on: every tensor and the network's configuration. The analytic map's constants are
    left out (a table holds the map's raw terms), so a checkpoint refitted with new constants keeps its tables."""
    digest = hashlib.sha256()
    cfg = dataclasses.replace(model.cfg, analytic=AnalyticConfidenceConfig(), confidence_map="head")
    digest.update(json.dumps(dataclasses.asdict(cfg), sort_keys=True, default=str).encode())
    for name, tensor in sorted(model.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:12]


def clips_digest(cfg: FamilyStudyConfig) -> str:
    """What the families' clips depend on besides their sizes: the seed of the calibration split, the texture bank (its
    manifest names every photograph by hash) and the families' own settings."""
    settings = repr((MISMATCHED_RIG, MATCHED_RIG, CROWDED, DEAD_LEAVES))
    digest = hashlib.sha256(json.dumps([cfg.seed, FAMILIES, SAME_SCENES, settings]).encode())
    manifest = Path(cfg.texture_bank) / "bank.json" if cfg.texture_bank else None
    digest.update(manifest.read_bytes() if manifest is not None and manifest.is_file() else str(cfg.texture_bank).encode())
    return digest.hexdigest()[:8]


def cached_table(path: Path, compute) -> PixelTable:
    """A family's pixel table, computed once per configuration and checkpoint (a rerun reads it back)."""
    if path.exists():
        with np.load(path) as data:
            return PixelTable(*(data[f.name] for f in dataclasses.fields(PixelTable)))
    table = PixelTable.concatenate(compute())
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.npz")
    np.savez(tmp, **{f.name: getattr(table, f.name) for f in dataclasses.fields(PixelTable)})
    tmp.replace(path)
    return table


def _box_max(x: np.ndarray, radius: int) -> np.ndarray:
    t = torch.from_numpy(np.ascontiguousarray(x, np.float32))[None, None]
    return F.max_pool2d(t, 2 * radius + 1, 1, radius)[0, 0].numpy()


def right_view_occlusion(gt: np.ndarray) -> np.ndarray:
    """Pixels of the left view hidden in the right one: another pixel of the row lands on the same right column
    with a larger disparity (a z-buffer of the ground truth, forward-mapped)."""
    h, w = gt.shape
    column = np.rint(np.arange(w)[None, :] - gt).astype(np.int64)
    inside = (column >= 0) & (column < w)
    flat = (np.arange(h)[:, None] * w + np.clip(column, 0, w - 1))
    nearest = np.full(h * w, -np.inf)
    np.maximum.at(nearest, flat[inside], gt[inside])
    return inside & (nearest[flat] > gt + 1.0)


def wrong_pixel_categories(left: np.ndarray, gt: np.ndarray, previous_gt: np.ndarray) -> np.ndarray:
    """[H, W] index into CATEGORIES, the first that applies."""
    h, w = gt.shape
    category = np.full((h, w), CATEGORIES.index("other"), np.int8)
    grey = left.astype(np.float32).mean(axis=2)
    local = torch.from_numpy(grey)[None, None]
    mean = F.avg_pool2d(local, 7, 1, 3, count_include_pad=False)
    std = torch.sqrt((F.avg_pool2d(local ** 2, 7, 1, 3, count_include_pad=False) - mean ** 2).clamp_min(0))[0, 0].numpy()
    gy, gx = np.gradient(gt)
    rules = [("textureless", std < 3.0), ("moving", np.abs(gt - previous_gt) > 3.0),
             ("depth-edge", _box_max(np.abs(gx) + np.abs(gy), 2) > 2.0),
             ("occluded", right_view_occlusion(gt)), ("outside", np.arange(w)[None, :] - gt < 0)]
    for name, where in rules:  # later rules win: outside > occluded > depth edge > moving > textureless
        category[where] = CATEGORIES.index(name)
    return category


@torch.no_grad()
def clip_table(model, clip: StereoClip, cfg: FamilyStudyConfig) -> PixelTable:
    tables, state, mirrored_state = [], None, None
    for index, (left, right) in enumerate(zip(clip.left, clip.right)):
        l, r = to_tensor(left), to_tensor(right)
        result = model.step(l, r, state, k=None if state is None else cfg.k)
        # The left-right mode's second pass: the views mirrored and swapped, with a state of its own.
        mirrored = model.step(r.flip(-1), l.flip(-1), mirrored_state, k=None if mirrored_state is None else cfg.k)
        state, mirrored_state = result.state, mirrored.state
        if index == 0:
            continue
        difference = left_right_difference(result.shown[0, 0].numpy(), mirrored.shown[0, 0].flip(-1).numpy())
        e, g = (t[0, 0].numpy() for t in analytic_terms(l, r, result.shown, cfg.window))
        gt = clip.disparity[index]
        has_truth = gt > 0
        shown = result.shown[0, 0].numpy()
        p = result.confidence[0, 0].double().clamp(1e-7, 1 - 1e-7).numpy()
        logit = np.log(p / (1 - p))
        category = wrong_pixel_categories(left, gt, clip.disparity[index - 1])
        columns = [logit, e, g, e / max(e.mean(), 1e-3), g / max(g.mean(), 1e-3), difference]
        wrong = has_truth & (d1_ratio(shown, np.where(has_truth, gt, 1.0)) > 1.0)
        tables.append(PixelTable(wrong.ravel(), *(c.ravel().astype(np.float32) for c in columns), category.ravel(), has_truth.ravel(),
                                 (clip.valid[index] & has_truth).ravel(), np.full(gt.size, index - 1, np.int32)))
    return PixelTable.concatenate(tables)


def _ause(score: np.ndarray, wrong: np.ndarray) -> float:
    # A wrong pixel as error 100 px on a true 100, a correct one exact: the D1 rule sees exactly `wrong`.
    return sparsification(score, np.where(wrong, 200.0, 100.0), np.full(wrong.size, 100.0)).ause


def _subsample(n: int, limit: int, seed: int) -> np.ndarray:
    return np.arange(n) if n <= limit else np.random.default_rng(seed).choice(n, limit, replace=False)


def fit_logistic(features: np.ndarray, correct: np.ndarray, steps: int = 100) -> np.ndarray:
    """Weights (bias last) of P(correct) = sigmoid(features @ w[:-1] + w[-1]) by L-BFGS on the cross-entropy."""
    x = torch.from_numpy(np.concatenate([features, np.ones((features.shape[0], 1))], axis=1))
    y = torch.from_numpy(correct.astype(np.float64))
    w = torch.zeros(x.shape[1], dtype=torch.float64, requires_grad=True)
    optimiser = torch.optim.LBFGS([w], lr=0.5, max_iter=steps, line_search_fn="strong_wolfe")

    def closure():
        optimiser.zero_grad()
        loss = F.binary_cross_entropy_with_logits(x @ w, y)
        loss.backward()
        return loss

    optimiser.step(closure)
    return w.detach().numpy()


def log_score(table: PixelTable, normalise: str, scales: tuple[float, float]) -> np.ndarray:
    """log(floor + score) of the analytic map: its logit is an affine function of this."""
    if normalise == "frame":
        score = table.photometric_frame + table.gradient_frame
    else:
        score = table.photometric / scales[0] + table.gradient / scales[1]
    return np.log(SCORE_FLOOR + score)


def frame_mean(values: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """Each pixel's frame's mean of `values` (over all the frame's pixels, as the graph's ReduceMean takes it)."""
    counts = np.maximum(np.bincount(frame), 1)  # frame numbers a table does not hold count nothing
    return (np.bincount(frame, weights=values) / counts)[frame]


def analytic_ause(table: PixelTable, normalise: str, scales: tuple[float, float]) -> float:
    """The analytic map's AUSE: a larger score is a less confident pixel."""
    return _ause(-log_score(table, normalise, scales), table.wrong)


def learned_features(table: PixelTable, scales: tuple[float, float]) -> np.ndarray:
    return np.stack([table.head_logit, np.log(SCORE_FLOOR + table.photometric / scales[0]),
                     np.log(SCORE_FLOOR + table.gradient / scales[1]), log_score(table, "fixed", scales)], axis=1)


def taxonomy(table: PixelTable) -> dict:
    wrong = table.wrong
    rows = {}
    for index, name in enumerate(CATEGORIES):
        here = table.category == index
        rows[name] = {"share_of_pixels": float(here.mean()), "share_of_wrong": float((here & wrong).sum() / max(1, wrong.sum())),
                      "d1": float(wrong[here].mean()) if here.any() else None,
                      "photometric_wrong": float(table.photometric[here & wrong].mean()) if (here & wrong).any() else None}
    rows["all"] = {"d1": float(wrong.mean()), "photometric_wrong": float(table.photometric[wrong].mean()) if wrong.any() else None,
                   "photometric_correct": float(table.photometric[~wrong].mean()) if (~wrong).any() else None}
    return rows


def run_study(cfg: FamilyStudyConfig, log=print) -> dict:
    torch.set_num_threads(cfg.threads)
    network = load_checkpoint(cfg.checkpoint)
    if network.confidence_head is None:
        raise ValueError(f"{cfg.checkpoint}: the study compares the learned head with the analytic map, and this network has no head")
    model = RecSM(dataclasses.replace(network.cfg, confidence_map="head"))  # the head's output, whatever the checkpoint ships
    model.load_state_dict(network.state_dict())
    model.eval()
    bank = TextureBank.load(cfg.texture_bank) if cfg.texture_bank else None
    calibration_seeds = iter(training_seeds(cfg.calibration_clips * len(FAMILIES), cfg.seed))
    out = Path(cfg.out)
    cache = out / "cache" / (f"{network_digest(model)}_{clips_digest(cfg)}_{cfg.clips}x{cfg.calibration_clips}x{cfg.frames}"
                             f"_{cfg.height}x{cfg.width}_k{cfg.k}_w{cfg.window}_every-pixel")
    dev_all, held_all = {}, {}
    for family in FAMILIES:
        seeds = [next(calibration_seeds) for _ in range(cfg.calibration_clips)]
        dev_all[family] = cached_table(cache / f"{family}-dev.npz", lambda: [clip_table(model, family_clip(family, s, cfg, bank), cfg)
                                                                          for s in dev_seeds(family, cfg.clips)])
        held_all[family] = cached_table(cache / f"{family}-calibration.npz", lambda: [clip_table(model, family_clip(family, s, cfg, bank), cfg)
                                                                                   for s in seeds])
        scored = dev_all[family].scored(cfg.pixels)
        log(f"{family}: {int(scored.sum())} dev pixels scored, D1 {100 * dev_all[family].wrong[scored].mean():.2f} %")
    calib_all = PixelTable.concatenate(list(held_all.values()))
    dev = {f: t.where(t.scored(cfg.pixels)) for f, t in dev_all.items()}
    calib = calib_all.where(calib_all.scored(cfg.pixels))
    scales = (float(np.median(calib.photometric)), float(np.median(calib.gradient)))
    report = {"config": dataclasses.asdict(cfg), "scales": {"photometric": scales[0], "gradient": scales[1]}, "families": {}}

    # The analytic variants: Platt-scaled on the calibration clips, AUSE per family.
    analytic = {}
    for normalise in ("fixed", "frame"):
        sub = _subsample(calib.wrong.size, cfg.max_fit_pixels, cfg.seed)
        w = fit_logistic(log_score(calib, normalise, scales)[sub, None], ~calib.wrong[sub])
        analytic[normalise] = {"logit_scale": float(w[0]), "logit_offset": float(w[1]),
                               "ause": {f: analytic_ause(dev[f], normalise, scales) for f in FAMILIES}}
        analytic[normalise]["mean_ause"] = float(np.mean(list(analytic[normalise]["ause"].values())))
    normalise = min(analytic, key=lambda n: analytic[n]["mean_ause"])

    def frame_rate(table_all: PixelTable) -> np.ndarray:
        """The frame's mean log score at each scored pixel, over every pixel of the frame (the graph's mean)."""
        return frame_mean(log_score(table_all, normalise, scales), table_all.frame)[table_all.scored(cfg.pixels)]

    rates = {f: frame_rate(t) for f, t in dev_all.items()}
    calib_rate = frame_rate(calib_all)

    # The calibration forms: Platt on the log score, or with the frame's mean log score beside it.
    sub = _subsample(calib.wrong.size, cfg.max_fit_pixels, cfg.seed)
    w = fit_logistic(np.stack([log_score(calib, normalise, scales), calib_rate], axis=1)[sub], ~calib.wrong[sub])
    forms = {"platt": (analytic[normalise]["logit_scale"], 0.0, analytic[normalise]["logit_offset"]),
             "platt+frame": (float(w[0]), float(w[1]), float(w[2]))}

    def form_logit(form: str, table: PixelTable, rate: np.ndarray) -> np.ndarray:
        scale, frame_scale, offset = forms[form]
        return offset + scale * log_score(table, normalise, scales) + frame_scale * rate

    calibrations = {}
    for form in forms:
        logits = {f: form_logit(form, dev[f], rates[f]) for f in FAMILIES}
        ece = {f: calibration(1 / (1 + np.exp(-logits[f])), ~dev[f].wrong).ece for f in FAMILIES}
        ause = {f: _ause(logits[f], dev[f].wrong) for f in FAMILIES}
        calibrations[form] = {"weights": forms[form], "ece": ece, "max_ece": max(ece.values()), "ause": ause,
                              "mean_ause": float(np.mean(list(ause.values())))}
    platt, with_frame = calibrations["platt"], calibrations["platt+frame"]
    form = "platt+frame" if (with_frame["max_ece"] < platt["max_ece"] and with_frame["mean_ause"] <= platt["mean_ause"] + 0.001) else "platt"
    chosen = calibrations[form]
    scale, frame_scale, offset = forms[form]
    analytic_cfg = AnalyticConfidenceConfig(window=cfg.window, normalise=normalise, photometric_scale=scales[0], gradient_scale=scales[1],
                                            logit_scale=scale, logit_offset=offset, frame_logit_scale=frame_scale)

    def left_right_features(table: PixelTable, rate: np.ndarray) -> np.ndarray:
        return np.stack([form_logit(form, table, rate), np.log(LEFT_RIGHT_FLOOR + table.left_right)], axis=1)

    left_right_weights = fit_logistic(left_right_features(calib, calib_rate)[sub], ~calib.wrong[sub])
    analytic_cfg = dataclasses.replace(analytic_cfg, left_right=tuple(float(v) for v in left_right_weights))

    # The map the checkpoint ships, with its own constants: how its probability holds family by family (reported only)
    shipped = network.cfg.analytic if network.cfg.confidence_map == "analytic" else None

    def shipped_ece(table_all: PixelTable) -> float | None:
        if shipped is None:
            return None
        score = log_score(table_all, shipped.normalise, (shipped.photometric_scale, shipped.gradient_scale))
        logit = shipped.logit_offset + shipped.logit_scale * score + shipped.frame_logit_scale * frame_mean(score, table_all.frame)
        keep = table_all.scored(cfg.pixels)
        return calibration(1 / (1 + np.exp(-logit[keep])), ~table_all.wrong[keep]).ece

    learned = {"head": {}, "head+analytic": {}}
    for family in FAMILIES:
        table = dev[family]
        learned["head"][family] = _ause(table.head_logit, table.wrong)
        others = PixelTable.concatenate([dev[f] for f in fit_families(family)])
        fit = _subsample(others.wrong.size, cfg.max_fit_pixels, cfg.seed)
        w = fit_logistic(learned_features(others, scales)[fit], ~others.wrong[fit])
        learned["head+analytic"][family] = _ause(learned_features(table, scales) @ w[:-1], table.wrong)
        left_right_logit = left_right_features(table, rates[family]) @ left_right_weights[:-1] + left_right_weights[-1]
        report["families"][family] = {
            "pixels": int(table.wrong.size), "d1": float(table.wrong.mean()), "ece": chosen["ece"][family],
            "ece_platt": platt["ece"][family], "ece_platt_frame": with_frame["ece"][family], "ece_shipped": shipped_ece(dev_all[family]),
            "ece_left_right": calibration(1 / (1 + np.exp(-left_right_logit)), ~table.wrong).ece,
            "ause": {"analytic-fixed": analytic["fixed"]["ause"][family], "analytic-frame": analytic["frame"]["ause"][family],
                     "analytic": chosen["ause"][family], "head": learned["head"][family], "head+analytic": learned["head+analytic"][family],
                     "left-right": _ause(left_right_logit, table.wrong)},
            "taxonomy": taxonomy(table)}
    beats = {name: all(values[f] < chosen["ause"][f] for f in FAMILIES) for name, values in learned.items()}
    winners = [name for name, ok in beats.items() if ok]
    report["analytic"] = {"variants": analytic, "calibrations": calibrations, "calibration": form,
                          "chosen": dataclasses.asdict(analytic_cfg)}  # left-right: opt-in, never the choice
    report["learned_beats_analytic_on_every_family"] = beats
    report["choice"] = min(winners, key=lambda n: np.mean(list(learned[n].values()))) if winners else "analytic"
    out.mkdir(parents=True, exist_ok=True)
    write_file_atomically(out / "report.json", json_text(report, indent=1).encode())
    write_file_atomically(out / "report.md", render_report(report).encode())
    log(f"choice: {report['choice']} (report in {out})")
    return report


def render_report(report: dict) -> str:
    names = ("analytic-fixed", "analytic-frame", "analytic", "head", "head+analytic", "left-right")
    lines = ["# Confidence by held-out family of generated clips", "",
             f"Rule: docs/experiments.md, confidence-families (-all-pixels, -unseen-parts). Pixels scored: {report['config']['pixels']}. "
             f"Choice: **{report['choice']}**; the analytic map normalised {report['analytic']['chosen']['normalise']!r}, "
             f"calibrated by {report['analytic']['calibration']!r} (analytic: the map with the scales and the calibration this study fits).", "",
             "| family | pixels | D1 % | " + " | ".join(f"AUSE {n}" for n in names)
             + " | ECE platt | ECE platt+frame | ECE left-right | ECE of the checkpoint's map |",
             "|---|---:|---:|" + "---:|" * len(names) + "---:|---:|---:|---:|"]
    for family, row in report["families"].items():
        shipped = "-" if row.get("ece_shipped") is None else f"{row['ece_shipped']:.4f}"
        lines.append(f"| {family} | {row['pixels']} | {100 * row['d1']:.2f} | " + " | ".join(f"{row['ause'][n]:.4f}" for n in names)
                     + f" | {row['ece_platt']:.4f} | {row['ece_platt_frame']:.4f} | {row['ece_left_right']:.4f} | {shipped} |")
    lines += ["", "## Why the wrong pixels are wrong (share of the wrong pixels; their mean photometric error e, 8-bit levels)", "",
              "| family | " + " | ".join(CATEGORIES) + " | e of wrong / e of correct |", "|---|" + "---:|" * (len(CATEGORIES) + 1)]
    for family, row in report["families"].items():
        t = row["taxonomy"]
        cells = [f"{100 * t[c]['share_of_wrong']:.0f} % (e {t[c]['photometric_wrong']:.1f})" if t[c]["photometric_wrong"] is not None
                 else f"{100 * t[c]['share_of_wrong']:.0f} %" for c in CATEGORIES]
        ratio = (t["all"]["photometric_wrong"] or math.nan) / (t["all"]["photometric_correct"] or math.nan)
        lines.append(f"| {family} | " + " | ".join(cells) + f" | {ratio:.2f} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    import typer

    from recsm_export.cli.config_options import config_command

    app = typer.Typer(add_completion=False, help=__doc__)
    config_command(app, FamilyStudyConfig, run_study)
    app()


if __name__ == "__main__":
    main()
