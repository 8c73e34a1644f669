"""Precision variants as data: what `recsm-export --precision` can build, which graph files each
uses, what each asks of a provider, and on which providers it is offered.

A variant is a set of step graphs (the keyframe graph stays fp32: it runs once per stream and at
scene cuts, and it seeds the recursion) plus the compute precision asked of the provider:

- fp32: the graphs as exported.
- bf16: the fp32 graphs, OpenVINO asked to compute in bf16 (AMX / AVX-512 BF16 CPUs). bf16 holds 8
  bits of mantissa, so a disparity of 100 px is carried to about 0.5 px, where the matching itself
  needs ~0.1 px: whether that costs accuracy is the gate's to say, not this table's.
- int8: QDQ graphs (`quantize.py`): the learned feature and aggregation convolutions in int8,
  everything that carries a disparity (context pooling, residual heads, warping, upsampling) in
  fp32. OpenVINO runs the QDQ pairs as int8 kernels, the CPU provider as its int8 convolutions.
- fp16: fp16 graphs with fp32 inputs and outputs, for GPU providers; validated numerically and
  gated on the CPU provider too, which runs fp16 graphs (slowly), so a bundle made without a GPU
  still proves them.

The bundle's manifest carries, per validated session, the files and the hint it needs, so the
runner never reads this table.
"""

from __future__ import annotations

from dataclasses import dataclass

from recsm_export.runtime.providers import CPU, PROVIDERS
from recsm_export.runtime.providers import spec as provider_spec


@dataclass(frozen=True)
class PrecisionSpec:
    name: str  # what --precision takes
    graphs: str  # which step-graph files: "fp32" (as exported), "int8" or "fp16"
    hint: str  # compute precision asked of the provider (providers.SessionSettings.precision)
    providers: tuple[str, ...]  # ONNX Runtime providers it is offered on
    # Numerical validation against torch fp32 (validate.py): the open-loop p99 bound, px. fp32 uses the
    # export's --atol; a reduced precision's bound only catches a broken graph (NaN, a bias, a
    # compounding drift) and the accuracy gate against ground truth decides whether it is good enough.
    p99_px: float | None
    gpu_hint: str = ""  # asked instead of `hint` on a GPU provider that offers it (TensorRT builds fp16 engines when told)

    def hint_on(self, provider: str) -> str:
        offered = provider_spec(provider)
        return self.gpu_hint if offered.device == "gpu" and self.gpu_hint in offered.precisions else self.hint

    def file_for(self, fp32_file: str) -> str:
        """recsm_k3.onnx -> recsm_k3.int8.onnx; fp32 graphs keep their name."""
        if self.graphs == "fp32":
            return fp32_file
        stem = fp32_file[: -len(".onnx")] if fp32_file.endswith(".onnx") else fp32_file
        return f"{stem}.{self.graphs}.onnx"


OPENVINO = provider_spec("openvino").name
# Read from the provider table, so a provider added there is offered fp32 (and fp16 on a GPU) here too.
GPU_PROVIDERS = tuple(p.name for p in PROVIDERS if p.device == "gpu")
ALL_PROVIDERS = tuple(p.name for p in PROVIDERS)

PRECISIONS: tuple[PrecisionSpec, ...] = (
    PrecisionSpec("fp32", "fp32", "fp32", ALL_PROVIDERS, p99_px=None),
    PrecisionSpec("bf16", "fp32", "bf16", (OPENVINO,), p99_px=8.0),
    PrecisionSpec("int8", "int8", "fp32", (OPENVINO, CPU), p99_px=8.0),
    # On the CPU provider only to be proven numerically where no GPU is: it runs fp16 graphs, slowly.
    PrecisionSpec("fp16", "fp16", "fp32", GPU_PROVIDERS + (CPU,), p99_px=1.0, gpu_hint="fp16"),
)
# How far a variant's closed-loop D1 may rise above fp32's, in points, on each gate clip set.
ACCURACY_MARGIN_POINTS = 0.3
# How far a variant's confidence AUSE may rise above fp32's on each gate clip set (the shipped head's Aloe AUSE
# is about 0.01: a variant may lose a tenth of what separates it from the oracle, no more).
CONFIDENCE_MARGIN_AUSE = 0.001


def spec(name: str) -> PrecisionSpec:
    for precision in PRECISIONS:
        if precision.name == name.lower():
            return precision
    raise ValueError(f"unknown precision {name!r}; the toolkit builds {', '.join(p.name for p in PRECISIONS)}")


def names() -> list[str]:
    return [p.name for p in PRECISIONS]
