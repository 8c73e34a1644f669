"""Which (provider, precision variant) a runner runs a bundle with, and why when it is not the bundle's first choice."""

from __future__ import annotations

from dataclasses import dataclass

try:
    from . import manifest as _manifest
    from . import providers as _providers
except ImportError:  # inside a bundle the runtime's modules sit side by side as recsm_<name>.py
    import recsm_manifest as _manifest
    import recsm_providers as _providers

# Without a "sessions" list in the manifest (bundles from before it), the providers a bundle may
# run on: every graph was validated on the CPU provider, and the GPU ones compute in fp32 too.
_UNLISTED_PREFERENCE = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")


@dataclass(frozen=True)
class SessionChoice:
    """What the runner runs a bundle with."""
    settings: _providers.SessionSettings  # provider and the compute precision asked of it
    precision: str  # the variant: fp32, bf16, int8, fp16
    files: dict  # graph name -> the file this variant runs ({}: the graphs' own)
    note: str  # why this is not the bundle's first choice ("" when it is)


def choose_session(manifest: _manifest.Manifest, requested=None, threads: int = 0, precision: str | None = None) -> SessionChoice:
    """What the runner runs the bundle with, and why when that is not the bundle's first choice.

    The manifest's "sessions" lists the validated (provider, precision variant) pairs, fastest
    first; the first whose provider is usable here wins. `requested` (provider names or aliases)
    restricts the choice to those, in the user's order, and `precision` to that variant; either
    raises ValueError when nothing listed matches or nothing matching is usable."""
    listed_by_bundle = bool(manifest.sessions)  # an old bundle's guesses are not fallbacks
    listed = manifest.sessions or [_manifest.Session(p, "fp32") for p in _UNLISTED_PREFERENCE]
    skipped = []
    candidates = listed
    if requested:
        names = [_providers.canonical(p) for p in requested]
        candidates = [entry for name in names for entry in listed if entry.provider == name]
        if not candidates:
            raise ValueError(f"the bundle was not validated on {', '.join(names)} (it lists {', '.join(dict.fromkeys(e.provider for e in listed))})")
    if precision:
        offered = sorted({e.precision for e in candidates})
        candidates = [e for e in candidates if e.precision == precision]
        if not candidates:
            raise ValueError(f"the bundle has no validated {precision!r} session{' on those providers' if requested else ''} "
                             f"(it lists {', '.join(offered)})")
    for entry in candidates:
        state = _providers.status(entry.provider)
        precision_reason = _providers.precision_unavailable_reason(state, entry.hint or entry.precision) if state.available else ""
        if precision_reason:  # a variant validated on another CPU, which this one would run as something else
            skipped.append(f"{entry.provider} ({entry.precision}) not here: {precision_reason}")
            continue
        if state.available:
            note = "" if not (skipped and listed_by_bundle) else "; ".join(skipped) + f"; running on {entry.provider} ({entry.precision})"
            settings = _providers.SessionSettings(entry.provider, entry.hint or entry.precision, threads, stop_spinning=True)
            return SessionChoice(settings, entry.precision, dict(entry.files), note)
        skipped.append(f"{entry.provider} ({entry.precision}) absent: {state.reason}")
    raise ValueError("no provider this bundle was validated on is usable here: " + "; ".join(skipped))
