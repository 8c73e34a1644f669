"""recsm-compare --reuse: a checkpoint's figures from an earlier report, only for the same file, dev set and bank, and
only once the first clips score the same again."""

import dataclasses
import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from recsm import RecSM
from recsm.cli.compare import app
from recsm.data.texture_bank import TextureBank
from recsm.evaluation.dev_set import DevSetConfig, score_checkpoints
from recsm.evaluation.stored_scores import StoredReport, StoredScoresError, confirm_stored, load_stored_report
from recsm.model.checkpoint import save_checkpoint

ROAD_ONLY = ["--flying-clips", "0", "--road-clips", "3", "--frames", "2", "--height", "64", "--width", "128"]


def tiny(tiny_cfg, seed: int) -> RecSM:
    torch.manual_seed(seed)
    return RecSM(tiny_cfg).eval()


@pytest.mark.slow
def test_stored_figures_are_taken_only_when_the_first_clips_score_the_same_again(tiny_cfg):
    rng = np.random.default_rng(0)
    bank = TextureBank([rng.integers(0, 256, (96, 160, 3), dtype=np.uint8) for _ in range(2)])
    cfg = DevSetConfig(flying_clips=2, road_clips=2, frames=3, height=64, width=128, stability_clips=1)
    models = {"a": tiny(tiny_cfg, 0), "b": tiny(tiny_cfg, 1)}
    stored = {s.name: s for s in score_checkpoints(models, cfg, bank)}

    confirmed, refused = confirm_stored(models, stored, cfg, bank)
    assert set(confirmed) == {"a", "b"} and not refused

    # A model that no longer gives the stored figures (as after a code change) is refused, naming the figure.
    changed = dataclasses.replace(stored["b"], still_p99=stored["b"].still_p99 + 0.5)
    confirmed, refused = confirm_stored(models, {"a": stored["a"], "b": changed}, cfg, bank)
    assert set(confirmed) == {"a"} and "still_p99" in refused["b"]

    report = StoredReport(dev_set=dataclasses.asdict(cfg), bank_sha256="x", scores={"sha-a": stored["a"]})
    assert set(report.matching(cfg, "x", {"first.safetensors": "sha-a", "other": "sha-c"})) == {"first.safetensors"}
    assert report.matching(dataclasses.replace(cfg, frames=4), "x", {"first.safetensors": "sha-a"}) == {}
    assert report.matching(cfg, "another bank", {"first.safetensors": "sha-a"}) == {}


@pytest.mark.slow
def test_recsm_compare_reuse_takes_a_reports_figures_and_checks_them(tmp_path, tiny_cfg):
    paths = [str(save_checkpoint(tiny(tiny_cfg, seed), tmp_path / f"m{seed}.safetensors")) for seed in (0, 1)]
    first = tmp_path / "first.json"
    assert CliRunner().invoke(app, [*paths, *ROAD_ONLY, "--out", str(first)]).exit_code == 0
    stored = json.loads(first.read_text())

    # A later clip's figure marked in the stored report comes back: it was taken, not scored again.
    marked = json.loads(first.read_text())
    marked["checkpoints"][0]["road_d1"][2] = 0.999
    (tmp_path / "marked.json").write_text(json.dumps(marked))
    again = tmp_path / "again.json"
    result = CliRunner().invoke(app, [*paths, *ROAD_ONLY, "--reuse", str(tmp_path / "marked.json"), "--out", str(again)])
    assert result.exit_code == 0, result.output
    report = json.loads(again.read_text())
    assert report["checkpoints"][0]["road_d1"][2] == 0.999
    assert report["checkpoints"][1]["road_d1"] == stored["checkpoints"][1]["road_d1"]
    assert set(report["reused_from"]) == set(paths)

    # A first clip's figure that the checkpoint no longer gives: scored again, and the true figures come back.
    wrong = json.loads(first.read_text())
    wrong["checkpoints"][0]["road_d1"][0] += 0.1
    wrong["checkpoints"][0]["road_d1"][2] = 0.999
    (tmp_path / "wrong.json").write_text(json.dumps(wrong))
    result = CliRunner().invoke(app, [*paths, *ROAD_ONLY, "--reuse", str(tmp_path / "wrong.json"), "--out", str(again)])
    assert result.exit_code == 0 and "scored again" in result.output
    assert json.loads(again.read_text())["checkpoints"][0]["road_d1"] == stored["checkpoints"][0]["road_d1"]

    # Another dev set: nothing taken, said in one line.
    other = [*ROAD_ONLY[:-4], "--height", "64", "--width", "192"]
    result = CliRunner().invoke(app, [*paths, *other, "--reuse", str(first)])
    assert result.exit_code == 0 and "holds none of these files" in " ".join(result.output.split())

    not_json = tmp_path / "notes.txt"
    not_json.write_text("not a report")
    for bad, message in ((not_json, "not a JSON file"), (tmp_path / "absent.json", "no such file")):
        result = CliRunner().invoke(app, [*paths, *ROAD_ONLY, "--reuse", str(bad)])
        assert result.exit_code == 1 and message in " ".join(result.output.split())
    (tmp_path / "other.json").write_text(json.dumps({"checkpoints": []}))
    with pytest.raises(StoredScoresError, match="not a report written by recsm-compare"):
        load_stored_report(tmp_path / "other.json")
