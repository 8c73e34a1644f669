"""Charts drawn with matplotlib (round ticks, labelled axes), written whole as PNG: the speed-accuracy chart of the
benchmarks and the confidence report's sparsification and reliability panels."""

from __future__ import annotations

import io
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no screen: files only
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from recsm_export.files.staging import write_file_atomically  # noqa: E402


def _save(figure, path: str | os.PathLike) -> Path:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    plt.close(figure)
    path = Path(path)
    write_file_atomically(path, buffer.getvalue())
    return path


def speed_accuracy_chart(points: list[tuple[str, float, float | None]], path: str | os.PathLike, title: str) -> Path:
    """ms per frame (x) against Aloe D1 % (y), one labelled point each; a method without a D1 (an untrained
    reference) is a dashed vertical line. StereoSGBM's point is drawn apart."""
    figure, axes = plt.subplots(figsize=(7.5, 4.6))
    for name, ms, d1 in points:
        if d1 is None:
            axes.axvline(ms, color="0.6", linestyle="--", linewidth=1)
            axes.annotate(f"{name} (untrained)", (ms, 1), xycoords=("data", "axes fraction"), xytext=(4, -12),
                          textcoords="offset points", fontsize=8, color="0.4")
            continue
        sgbm = name == "StereoSGBM"
        axes.plot(ms, d1, "s" if sgbm else "o", color="tab:red" if sgbm else "tab:blue", markersize=6)
        axes.annotate(f"{name}\n{ms:.0f} ms, {d1:.1f} %", (ms, d1), xytext=(6, 4), textcoords="offset points", fontsize=8)
    axes.set_xlabel("ms per frame (left is faster)")
    axes.set_ylabel("Aloe D1 % (lower is better)")
    axes.set_xlim(left=0)
    scored = [d1 for _, _, d1 in points if d1 is not None]
    axes.set_ylim(bottom=0, top=1.15 * max(scored) if scored else None)  # room above the highest point for its label
    axes.grid(True, color="0.9")
    axes.set_title(title, fontsize=9)
    return _save(figure, path)


def confidence_chart(name: str, report: dict, path: str | os.PathLike) -> Path:
    """Two panels: the sparsification curves (ours, the oracle, SGBM's point) and the reliability diagram."""
    curve, reliability = report["sparsification"], report["calibration"]
    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    fractions = np.asarray(curve["fractions"])
    left.plot(fractions, 100 * np.asarray(curve["oracle"]), color="0.6", label="oracle")
    left.plot(fractions, 100 * np.asarray(curve["d1"]), color="tab:blue", label="ours")
    if report["sgbm"]["d1"] is not None and np.isfinite(report["sgbm"]["d1"]):
        left.plot(report["sgbm"]["density"], 100 * report["sgbm"]["d1"], "x", color="tab:red", markersize=9, label="StereoSGBM")
    left.set_xlabel("fraction of pixels kept (most confident first)")
    left.set_ylabel("D1 % of the pixels kept")
    left.set_xlim(0, 1)
    left.set_ylim(bottom=0)
    left.set_title(f"{name}: sparsification (AUSE {report['ause']:.4f})", fontsize=9)
    left.legend(fontsize=8)
    left.grid(True, color="0.9")
    edges, observed, counts = (np.asarray(reliability[k]) for k in ("edges", "observed", "counts"))
    filled = (counts > 0) & (observed >= 0)
    right.bar(edges[:-1][filled], observed[filled], width=np.diff(edges)[filled], align="edge", color="tab:blue", edgecolor="white")
    right.plot([0, 1], [0, 1], color="0.6", linewidth=1)
    right.set_xlabel("predicted confidence")
    right.set_ylabel("observed share correct")
    right.set_xlim(0, 1)
    right.set_ylim(0, 1)
    right.set_title(f"reliability (ECE {report['ece']:.3f}, 10 bins)", fontsize=9)
    right.grid(True, color="0.9")
    return _save(figure, path)
