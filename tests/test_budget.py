"""recsm-export --budget-ms: the candidates timed here, the most accurate on generated dev clips within the budget
written, the choice in the manifest; a budget no candidate meets refused in one line, nothing written; recsm-run
warning once when its live rate falls below the rate the budget measured."""

import json
import shutil

import pytest
from typer.testing import CliRunner

from recsm.data.clip_writer import write_clip_folders
from recsm.data.synthetic import generate_clip
from recsm_export.cli.export import app as export_app
from recsm_export.cli.run import app as run_app
from recsm_export.export.budget.candidates import Candidate, default_sizes
from recsm_export.export.budget.choice import BudgetNotMetError, CandidateFigures, choose
from recsm_export.runtime.manifest import BundleSchemaError, load_manifest
from recsm_export.stream.rate_watch import RateWatch

cli = CliRunner()
# The tiny preset at its smallest: one dev clip of two frames, one timing round, the CPU provider.
TINY = ["--random-init", "--preset", "tiny", "--height", "64", "--width", "128", "--frames", "2", "--gate-frames", "2",
        "--skip-profile", "--providers", "cpu", "--budget-clips", "1", "--budget-frames", "2", "--budget-rounds", "1"]


def export(*args):
    return cli.invoke(export_app, [str(a) for a in (*TINY, *args)])


def test_the_default_sizes_keep_the_aspect_down_to_a_quarter_of_the_pixels():
    assert default_sizes(384, 1248, 16) == [(384, 1248), (320, 1040), (256, 832), (192, 624)]


def figures(ms, d1, k=3):
    return CandidateFigures(Candidate(64, 128, k), {"CPUExecutionProvider": ms}, d1)


def test_the_choice_is_the_most_accurate_within_the_budget_and_a_budget_none_meets_is_one_line():
    slow_best, fast_good, faster_worse = figures(50.0, 0.10), figures(20.0, 0.20, k=1), figures(10.0, 0.30, k=2)
    assert choose([slow_best, fast_good, faster_worse], 60.0, (64, 128)) is slow_best
    assert choose([slow_best, fast_good, faster_worse], 25.0, (64, 128)) is fast_good
    with pytest.raises(BudgetNotMetError) as refused:
        choose([slow_best, fast_good, faster_worse], 5.0, (64, 128))
    assert "\n" not in str(refused.value) and "10.0 ms" in str(refused.value) and "nothing written" in str(refused.value)


@pytest.mark.slow
@pytest.mark.parametrize("budget", [["--budget-ms", "0.001"], ["--budget-sgbm", "0.0001"]])
def test_a_budget_no_candidate_meets_is_refused_in_one_line_writing_nothing(tmp_path, budget):
    out = tmp_path / "bundle"
    result = export("--k", "1", "--budget-sizes", "32x64", *budget, "--out", out)
    assert result.exit_code == 1, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and " ".join(budget) in errors[0] and "nothing written" in errors[0]
    assert list(tmp_path.iterdir()) == []  # no bundle, no staging folder left


def test_bad_budget_options_are_one_line_errors_before_any_work(tmp_path):
    for args, message in ((["--budget-ms", "-3"], "positive"), (["--budget-ms", "50", "--dynamic"], "--dynamic"),
                          (["--budget-ms", "50", "--budget-sgbm", "1"], "exclude each other"), (["--budget-sgbm", "0"], "positive"),
                          (["--budget-ms", "50", "--budget-sizes", "128x256"], "larger than the frames"),
                          (["--budget-ms", "50", "--budget-sizes", "30x60"], "multiples")):
        result = export(*args, "--out", tmp_path / "b")
        assert result.exit_code == 1 and message in result.output, result.output
        assert not (tmp_path / "b").exists()


@pytest.fixture(scope="module")
def budget_bundle(tmp_path_factory):
    out = tmp_path_factory.mktemp("budget") / "bundle"
    result = export("--k", "1", "--budget-sizes", "64x128,32x64", "--budget-ms", "10000", "--out", out)
    assert result.exit_code == 0, result.output
    return out


@pytest.mark.slow
def test_a_met_budget_writes_the_chosen_bundle_and_its_manifest_records_the_choice(budget_bundle):
    manifest = load_manifest(budget_bundle)  # the runtime's reader takes the budget table
    budget = manifest.budget
    assert budget["budget_ms"] == 10000 and budget["frame_size"] == [64, 128]
    assert [(c["height"], c["width"], c["k"]) for c in budget["candidates"]] == [(64, 128, 1), (32, 64, 1)]
    assert all(c["within_budget"] and c["step_ms"] > 0 and c["dev_d1_percent"] is not None for c in budget["candidates"])
    chosen = budget["chosen"]
    best = min(budget["candidates"], key=lambda c: (c["dev_d1_percent"], c["step_ms"]))  # the rule, on the recorded figures
    assert (chosen["height"], chosen["width"], chosen["k"]) == (best["height"], best["width"], best["k"])
    assert (manifest.input.height, manifest.input.width) == (chosen["height"], chosen["width"])
    assert sorted(manifest.step_graphs) == [chosen["k"]]
    assert budget["dev_clips"]["clips"] == 1 and budget["dev_clips"]["kind"] == "road"
    assert manifest.budget_step_ms("CPUExecutionProvider") == chosen["step_ms"]
    assert "Chosen by a frame budget" in (budget_bundle / "README.md").read_text()


def edited_bundle(bundle, folder, change):
    copy = folder / "edited"
    shutil.copytree(bundle, copy)
    data = json.loads((copy / "manifest.json").read_text())
    change(data["budget"])
    (copy / "manifest.json").write_text(json.dumps(data))
    return copy


@pytest.mark.slow
def test_a_malformed_budget_table_is_refused_by_the_reader(budget_bundle, tmp_path):
    broken = edited_bundle(budget_bundle, tmp_path, lambda b: b["chosen"].update(step_ms="fast"))
    with pytest.raises(BundleSchemaError, match="budget"):
        load_manifest(broken)


def test_the_rate_watch_warns_once_after_the_first_frames_when_the_live_rate_is_below_the_measured():
    watch = RateWatch(measured_ms=10.0, budget_ms=12.0)  # 100 frames/s measured
    said = [watch.frame(0.05 * i) for i in range(40)]  # 20 frames/s live
    assert sum(message is not None for message in said) == 1 and said.index(watch.warning) == watch.settle + watch.window
    assert "20.0 frames/s" in watch.warning and "100.0" in watch.warning and "12 ms budget" in watch.warning
    steady = RateWatch(measured_ms=50.0)
    assert not any(steady.frame(0.05 * i) for i in range(40))


@pytest.mark.slow
def test_recsm_run_warns_once_when_the_live_rate_falls_below_the_bundles_measured_one(budget_bundle, tmp_path):
    clip = generate_clip(900_021, 64, 128, 16)
    write_clip_folders(clip, tmp_path / "frames")

    def impossible(budget):  # a step measured at 1 us: no machine keeps up
        budget["chosen"].update(step_ms=0.001, step_ms_per_provider={"CPUExecutionProvider": 0.001})

    bundle = edited_bundle(budget_bundle, tmp_path, impossible)
    result = cli.invoke(run_app, [str(bundle), "--video", str(tmp_path / "frames"), "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert result.output.count("is below the") == 1 and "frames/s" in result.output
    stats = json.loads((tmp_path / "out" / "stats.json").read_text())
    assert stats["rate"]["measured_step_ms"] == 0.001 and "below" in stats["rate"]["warning"]
    result = cli.invoke(run_app, [str(budget_bundle), "--video", str(tmp_path / "frames"), "--out", str(tmp_path / "out2")])
    stats = json.loads((tmp_path / "out2" / "stats.json").read_text())
    assert result.exit_code == 0 and stats["rate"]["measured_step_ms"] > 0  # the real figure: a warning only if this run is slower
