"""Precision variants in a bundle: which (precision, provider) pairs an export tries, the graph files
each one runs, and the files the reduced-precision ones need built.

A candidate is accepted into the bundle's sessions when every graph passes numerical validation and
every step graph passes the accuracy gate; its verdict, with the figures, goes into the manifest
either way (`Verdict`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from recsm_export.export.graphs import GraphSpec
from recsm_export.runtime.providers import CPU, ProviderStatus, SessionSettings

from .half_precision import convert_step_graph
from .quantize import calibration_feeds, quantize_step_graph
from .table import PrecisionSpec
from .table import spec as precision_spec


@dataclass(frozen=True)
class Candidate:
    precision: PrecisionSpec
    provider: str

    @property
    def key(self) -> str:
        return f"{self.provider} ({self.precision.name})"

    @property
    def is_reference(self) -> bool:
        """The CPU provider on the fp32 graphs: what every bundle must pass and every variant is compared with."""
        return self.provider == CPU and self.precision.name == "fp32"

    def settings(self, threads: int = 0) -> SessionSettings:
        return SessionSettings(self.provider, self.precision.hint_on(self.provider), threads)

    def file(self, spec: GraphSpec) -> str:
        """The keyframe graph stays fp32 in every variant; step graphs are the variant's own."""
        return spec.file if spec.is_keyframe else self.precision.file_for(spec.file)


def candidates(precisions: list[str], providers: list[ProviderStatus]) -> list[Candidate]:
    """The CPU fp32 reference first, then every asked-for precision on every usable provider it is offered on."""
    chosen = [precision_spec(name) for name in dict.fromkeys(precisions)]
    out = [Candidate(precision_spec("fp32"), CPU)]
    for precision in chosen:
        for provider in providers:
            candidate = Candidate(precision, provider.name)
            if provider.available and provider.name in precision.providers and not candidate.is_reference:
                out.append(candidate)
    return out


@dataclass
class Verdict:
    """What the export found of one candidate."""
    candidate: Candidate
    validation_failure: str = ""  # the first numerical failure, "" when every graph passed
    gate_failure: str = ""  # the accuracy gate's refusal with its figures, "" when it passed
    accuracy: dict = field(default_factory=dict)  # per step graph file: AccuracyFigures.to_dict()
    error: str = ""  # the session could not be made or run

    @property
    def accepted(self) -> bool:
        return not (self.validation_failure or self.gate_failure or self.error)

    @property
    def reason(self) -> str:
        return "; ".join(r for r in (self.error, self.validation_failure, self.gate_failure) if r)


def build_variant_graphs(precisions: set[str], step_specs: list[GraphSpec], staging: Path, height: int, width: int,
                         calibration: str, log) -> dict[str, object]:
    """Write the int8 and fp16 step graphs next to the fp32 ones; -> per file, its build result."""
    built: dict[str, object] = {}
    feeds = None
    for name in sorted(precisions):
        precision = precision_spec(name)
        for spec in step_specs:
            target = staging / precision.file_for(spec.file)
            if precision.graphs == "int8":
                if feeds is None:
                    feeds = calibration_feeds(height, width, calibration)
                log(f"quantize {spec.file} -> {target.name} (int8 QDQ, calibrated on {len(feeds)} {calibration} frames)")
                built[target.name] = quantize_step_graph(staging / spec.file, target, feeds, calibration)
            elif precision.graphs == "fp16":
                log(f"convert {spec.file} -> {target.name} (fp16)")
                built[target.name] = convert_step_graph(staging / spec.file, target)
    return built
