"""Per-clip dev figures from an earlier `recsm-compare --out` report, taken instead of scoring a checkpoint again.

Every comparison scores its reference (usually the shipped file) from scratch: on two cores that is half of a
half-hour run, with figures that cannot have changed. A stored figure is taken only for the same file (sha256), on
the same dev set (every DevSetConfig field) and texture bank (bank.json's sha256). Code can change between the two
runs, so the checkpoint is scored again on the first flying clip (with its still-frame and seed figures) and the first
road clip: only when those match the stored ones to 1e-9 is the rest taken from the report. A different torch
thread count can move a figure by a float rounding; the check then fails and the checkpoint is scored in full.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from recsm.model.network import RecSM

from .dev_set import CheckpointScore, DevSetConfig, score_checkpoints

FIGURES = ("flying_d1", "road_d1", "still_p99", "seed_p99")


class StoredScoresError(ValueError):
    """A file that is not a recsm-compare report; the message names it and the problem."""


@dataclasses.dataclass(frozen=True)
class StoredReport:
    dev_set: dict
    bank_sha256: str | None
    scores: dict[str, CheckpointScore]  # by the checkpoint file's sha256

    def matching(self, cfg: DevSetConfig, bank_sha256: str | None, sha256_by_name: dict[str, str]) -> dict[str, CheckpointScore]:
        """Stored figures (renamed to the names given) of the checkpoints measured on this dev set and bank."""
        if self.dev_set != dataclasses.asdict(cfg) or self.bank_sha256 != bank_sha256:
            return {}
        return {name: dataclasses.replace(self.scores[sha], name=name) for name, sha in sha256_by_name.items() if sha in self.scores}


def load_stored_report(path: str | Path) -> StoredReport:
    path = Path(path)
    try:
        report = json.loads(path.read_text())
        sha256_by_name = report["checkpoint_sha256"]
        bank = report["texture_bank"]
        scores = {}
        for entry in report["checkpoints"]:
            figures = [np.asarray(entry[key], np.float64) for key in FIGURES]
            scores[sha256_by_name[entry["name"]]] = CheckpointScore(entry["name"], *figures)
        return StoredReport(dict(report["dev_set"]), None if bank is None else bank["bank_json_sha256"], scores)
    except FileNotFoundError:
        raise StoredScoresError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise StoredScoresError(f"{path}: not a JSON file ({error})") from None
    except (KeyError, TypeError, ValueError) as error:
        raise StoredScoresError(f"{path}: not a report written by recsm-compare --out (no {error})") from None


def probe_config(cfg: DevSetConfig) -> DevSetConfig:
    """The first flying clip (a stability clip when the dev set has any) and the first road clip of the dev set."""
    return dataclasses.replace(cfg, flying_clips=min(1, cfg.flying_clips), road_clips=min(1, cfg.road_clips),
                               stability_clips=min(1, cfg.stability_clips))


def confirm_stored(models: dict[str, RecSM], stored: dict[str, CheckpointScore], cfg: DevSetConfig, bank) -> tuple[
        dict[str, CheckpointScore], dict[str, str]]:
    """Scores each model with stored figures on the probe clips -> (the stored scores confirmed, why the others were not)."""
    candidates = {name: models[name] for name in stored}
    if not candidates:
        return {}, {}
    confirmed, refused = {}, {}
    for probe in score_checkpoints(candidates, probe_config(cfg), bank):
        kept = stored[probe.name]
        for key in FIGURES:
            now, before = getattr(probe, key), getattr(kept, key)[: len(getattr(probe, key))]
            if len(before) != len(now) or not all(math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12) for a, b in zip(now, before)):
                refused[probe.name] = f"{key} of the first clip is {list(map(float, now))}, stored {list(map(float, before))}"
                break
        else:
            confirmed[probe.name] = kept
    return confirmed, refused
