"""The CPU a benchmark names: its model and the vector features that decide which precisions run natively.

Two machines may both call themselves "AMD EPYC" while one has AVX-512 with BF16 and the other only AVX2: OpenVINO's
bf16 is then 0.7x of fp32 on the first and plain fp32 on the second, so a table names both.
"""

from __future__ import annotations

FEATURES = (("avx512f", "AVX-512"), ("avx512_bf16", "AVX-512 BF16"), ("amx_bf16", "AMX"), ("avx2", "AVX2"))


def cpu_name() -> str:
    model, flags = "unknown CPU", set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name") and model == "unknown CPU":
                    model = line.split(":", 1)[1].strip()
                elif line.startswith("flags") and not flags:
                    flags = set(line.split(":", 1)[1].split())
    except OSError:
        return model
    if not flags:
        return model
    present = [name for flag, name in FEATURES if flag in flags]
    if "AVX-512" in present:
        present.remove("AVX2")  # implied
    else:
        present.append("no AVX-512")
    return f"{model} ({', '.join(present)})"
