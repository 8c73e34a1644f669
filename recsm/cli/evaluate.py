"""recsm-eval: closed-loop evaluation of a checkpoint on held-out generated clips and on the
real Aloe clip, beside StereoSGBM and copy-previous, with the recursion's stability and a
picture per clip."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from recsm.data.aloe import aloe_clip, find_aloe
from recsm.data.synthetic import EVAL_SEEDS, generate_clip
from recsm.evaluation.closed_loop import evaluate_clips, real_clip_report
from recsm.model.checkpoint import SHIPPED_CHECKPOINT, CheckpointError, load_checkpoint
from recsm_export.files.json_text import json_text
from recsm_export.files.staging import write_file_atomically

app = typer.Typer(add_completion=False, help=__doc__)
console = Console()


def _parse_ints(text: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise typer.BadParameter(f"expected comma-separated integers, got {text!r}")


def render_table(report: dict) -> Table:
    table = Table(title="closed-loop evaluation (means over frames 1..N-1)")
    for column in ("method", "EPE", "D1 %", "bad-3 %", "TEPE", "density %", "drift (D1 last10/first10, worst clip)"):
        table.add_column(column, justify="right")
    for name, row in report["summary"].items():
        table.add_row(name, f"{row['epe']:.3f}", f"{100 * row['d1']:.2f}", f"{100 * row['bad3']:.2f}", f"{row['tepe']:.3f}",
                      f"{100 * row['density']:.1f}", f"{row['drift_d1_last10_over_first10_max']:.2f}")
    return table


def render_real_table(name: str, report: dict) -> Table:
    table = Table(title=f"{name} clip, closed loop (means over all frames, holes count as errors)")
    for column in ("method", "EPE", "D1 %", "bad-3 %", "TEPE", "density %", "D1 first10 %", "D1 last10 %", "drift"):
        table.add_column(column, justify="right")
    for method, row in report["summary"].items():
        table.add_row(method, f"{row['epe']:.3f}", f"{100 * row['d1']:.2f}", f"{100 * row['bad3']:.2f}", f"{row['tepe']:.3f}",
                      f"{100 * row['density']:.1f}", f"{100 * row['d1_first10']:.2f}", f"{100 * row['d1_last10']:.2f}",
                      f"{row['drift_d1_last10_over_first10']:.2f}")
    return table


def render_confidence_table(reports: dict) -> Table:
    table = Table(title="confidence: D1 of the most confident pixels (closed loop, frames 1..N-1 pooled, pixels with ground truth)")
    for column in ("clip", "D1 all %", "SGBM density %", "SGBM D1 %", "ours at SGBM's density %", "oracle %", "ours at 85 % %",
                   "oracle %", "top 10 % kept %", "top 25 % kept %", "AUSE", "ECE"):
        table.add_column(column, justify="right")
    for name, r in reports.items():
        table.add_row(name, f"{100 * r['d1_all']:.2f}", f"{100 * r['sgbm']['density']:.1f}", f"{100 * r['sgbm']['d1']:.2f}",
                      f"{100 * r['d1_at_sgbm_density']:.2f}", f"{100 * r['oracle_at_sgbm_density']:.2f}", f"{100 * r['d1_at_85']:.2f}",
                      f"{100 * r['oracle_at_85']:.2f}", f"{100 * r['d1_top_10']:.2f}", f"{100 * r['d1_top_25']:.2f}", f"{r['ause']:.4f}",
                      f"{r['ece']:.3f}")
    return table


def confidence_reports(model, named_clips: list, k: int, figures_dir: Path | None, left_right: bool = False) -> dict:
    """recsm/evaluation/confidence_report.py per clip, and for the generated clips pooled (their calibration); with
    `left_right`, each clip's left-right mode too (its row named "<clip> (left-right)")."""
    import numpy as np

    from recsm.data.synthetic import StereoClip
    from recsm.evaluation.baselines import sgbm_disparity, sgbm_for_width, sgbm_matcher
    from recsm.evaluation.closed_loop import run_closed_loop_left_right, run_closed_loop_with_confidence
    from recsm.evaluation.confidence_report import confidence_clip_report, confidence_figure

    reports, pooled = {}, []
    for name, clip, real in named_clips:
        predictions, confidences = run_closed_loop_with_confidence(model, clip, k=k)
        matcher = sgbm_for_width(clip.left.shape[2]) if real else sgbm_matcher(float(clip.disparity.max()))
        sgbm = np.stack([sgbm_disparity(matcher, left, right) for left, right in zip(clip.left, clip.right)])
        reports[name] = confidence_clip_report(predictions, confidences, clip, sgbm)
        if not real:
            pooled.append((predictions[1:], confidences[1:], sgbm[1:], clip))
        if figures_dir:
            path = confidence_figure(name, reports[name], figures_dir / f"eval-confidence-{name.replace(' ', '-')}.png")
            console.print(f"picture written to {path}")
        if left_right:
            predictions, confidences = run_closed_loop_left_right(model, clip, model.cfg.analytic.left_right, k=k)
            reports[f"{name} (left-right)"] = confidence_clip_report(predictions, confidences, clip, sgbm)
    if len(pooled) > 1:
        clip = StereoClip(np.concatenate([p[3].left[1:] for p in pooled]), np.concatenate([p[3].right[1:] for p in pooled]),
                          np.concatenate([p[3].disparity[1:] for p in pooled]), np.concatenate([p[3].valid[1:] for p in pooled]), 0, {})
        reports["generated, pooled"] = confidence_clip_report(np.concatenate([p[0] for p in pooled]), np.concatenate([p[1] for p in pooled]),
                                                              clip, np.concatenate([p[2] for p in pooled]), first_frame=0)
    return reports


def render_stability_table(stability: dict) -> Table:
    table = Table(title="stability of the recursion (largest K)")
    for column in ("clip", "seed +-0.01 px: p99 gap at last frame", "max gap", "static: p99 |d10 - d9|", "D1 step 1 %", "D1 step 10 %",
                   "noisy still: p99 flicker RecSM px", "on its confident pixels (SGBM's density)", "StereoSGBM px"):
        table.add_column(column, justify="right")
    for clip, row in stability.items():
        g, c, n = row["perturbation"], row["static"], row["noisy_still"]
        confident = n.get("recsm_confident_p99_mean")
        table.add_row(clip, f"{g['p99_last']:.4f}", f"{g['max_last']:.3f}", f"{c['change_p99_last']:.4f}",
                      f"{100 * c['d1_first']:.2f}", f"{100 * c['d1_last']:.2f}", f"{n['recsm_p99_mean']:.3f}",
                      "-" if confident is None else f"{confident:.3f}", f"{n['sgbm_p99_mean']:.3f}")
    return table


@app.command()
def run(
    checkpoint: Optional[Path] = typer.Option(None, help=f"weights to evaluate (default: the shipped artifacts/{SHIPPED_CHECKPOINT.name})"),
    seeds: str = typer.Option(",".join(map(str, EVAL_SEEDS[:4])), help="clip seeds (default: the reserved evaluation seeds)"),
    frames: int = typer.Option(30),
    height: int = typer.Option(256),
    width: int = typer.Option(512),
    k: Optional[str] = typer.Option(None, help="comma-separated K values (default 1..num_scs)"),
    out: Optional[Path] = typer.Option(None, help="write the JSON report here (and the pictures beside it)"),
    threads: int = typer.Option(0, help="torch threads (0: default)"),
    left_right: bool = typer.Option(False, "--left-right", help="also the confidence of the left-right mode (a second, mirrored "
                                                                "pass per frame; needs its weights in the checkpoint's analytic config)"),
    aloe: Optional[Path] = typer.Option(None, help="folder with aloeL.jpg, aloeR.jpg, aloeGT.png (default: OpenCV's sample data, opencv-doc)"),
    real: bool = typer.Option(True, help="evaluate the real Aloe clip too (skipped with a note when it is not installed)"),
    stability: bool = typer.Option(True, help="measure perturbation growth, static-scene convergence and the flicker of a still "
                                              "frame under sensor noise (sigma 2, 20 frames, frames 10-19)"),
) -> None:
    import torch

    from recsm.evaluation.figures import comparison_figure
    from recsm.evaluation.stability import noisy_still_flicker, perturbation_growth, static_convergence

    if threads:
        torch.set_num_threads(threads)
    checkpoint = checkpoint or SHIPPED_CHECKPOINT
    try:
        model = load_checkpoint(checkpoint)
    except CheckpointError as error:
        console.print(f"[red]error:[/red] {escape(str(error))}")
        raise typer.Exit(1)
    ks = _parse_ints(k) if k else list(range(1, model.cfg.num_scs + 1))
    bad = [v for v in ks if not 1 <= v <= model.cfg.num_scs]
    if bad:
        raise typer.BadParameter(f"K {bad[0]} is outside 1..{model.cfg.num_scs} for this checkpoint")
    real_clips = {}
    if real:
        try:
            real_clips["aloe"] = aloe_clip(find_aloe(aloe))
        except (FileNotFoundError, ValueError) as error:
            if aloe is not None:
                console.print(f"[red]error:[/red] {escape(str(error))}")
                raise typer.Exit(1)
            console.print(f"note: real clip skipped: {error}")
    clips = [generate_clip(s, height, width, frames) for s in _parse_ints(seeds)]
    report = evaluate_clips(model, clips, ks)
    first_clip = report.pop("first_clip_predictions")
    report["checkpoint"] = str(checkpoint)
    console.print(render_table(report))
    figures_dir = out.parent if out else None
    report["real"] = {}
    for name, clip in real_clips.items():
        result = real_clip_report(model, clip, ks)
        report["real"][name] = {"frames": len(clip), "height": clip.left.shape[1], "width": clip.left.shape[2], "summary": result["summary"]}
        console.print(render_real_table(name, result))
        if figures_dir:
            best = f"recsm_k{ks[-1]}"
            scores = {"recsm": result["summary"][best]["d1_per_frame"], "sgbm": result["summary"]["sgbm"]["d1_per_frame"]}
            path = comparison_figure(clip, result["predictions"][best], result["predictions"]["sgbm"],
                                     figures_dir / f"eval-{name}.png", recsm_name=f"RecSM K={ks[-1]}", scores=scores)
            console.print(f"picture written to {path}")
    if figures_dir and clips:
        clip, best = clips[0], f"recsm_k{ks[-1]}"
        path = comparison_figure(clip, first_clip[best], first_clip["sgbm"], figures_dir / f"eval-synthetic-{clip.seed}.png",
                                 recsm_name=f"RecSM K={ks[-1]}")
        console.print(f"picture written to {path}")
    if model.has_confidence:
        named = [(name, clip, True) for name, clip in real_clips.items()] + [(f"synthetic {c.seed}", c, False) for c in clips]
        if left_right and model.cfg.analytic.left_right is None:
            raise typer.BadParameter("this checkpoint records no left-right weights (its analytic config's left_right)", param_hint="--left-right")
        report["confidence"] = confidence_reports(model, named, ks[-1], figures_dir, left_right)
        console.print(render_confidence_table(report["confidence"]))
    if stability:
        report["stability"] = {}
        for name, clip in [*real_clips.items(), (f"synthetic {clips[0].seed}", clips[0])]:
            report["stability"][name] = {"perturbation": perturbation_growth(model, clip, k=ks[-1]),
                                         "static": static_convergence(model, clip, k=ks[-1]),
                                         "noisy_still": noisy_still_flicker(model, clip, k=ks[-1])}
        console.print(render_stability_table(report["stability"]))
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        write_file_atomically(out, json_text(report, indent=1).encode())
        console.print(f"report written to {out}")


def main() -> None:
    app()
