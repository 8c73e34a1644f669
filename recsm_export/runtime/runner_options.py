"""How a StreamRunner runs a bundle, written once: recsm-run's options, the fleet's workers and an application
make one of these, validated where it is made, and open the runner with it."""

from __future__ import annotations

from dataclasses import asdict, dataclass

try:
    from . import providers as _providers
except ImportError:  # inside a bundle the runtime's modules sit side by side as recsm_<name>.py
    import recsm_providers as _providers

FITS = ("pad", "scale")  # frames smaller than the bundle: padded, or scaled up to fill it (frame_geometry.py)


@dataclass(frozen=True)
class RunnerOptions:
    providers: tuple[str, ...] | None = None  # to choose from, in the user's order (None: the bundle's fastest usable)
    k: int | None = None  # SCS count (None: the largest in the bundle)
    precision: str | None = None  # the bundle's variant (None: its fastest usable one)
    keyframe_every: int | None = None  # re-seed through the keyframe graph every N frames
    threads: int = 0  # ONNX Runtime intra-op threads (0: its default)
    fit: str = "pad"
    left_right: bool = False  # the confidence from a second, mirrored pass per frame (left_right.py): twice the cost

    def __post_init__(self) -> None:
        if self.fit not in FITS:
            raise ValueError(f"fit must be one of {', '.join(FITS)}, got {self.fit!r}")
        if self.k is not None and self.k < 1:
            raise ValueError(f"k must be >= 1, got {self.k}")
        if self.keyframe_every is not None and self.keyframe_every < 1:
            raise ValueError(f"keyframe_every must be >= 1, got {self.keyframe_every}")
        if self.threads < 0:
            raise ValueError(f"threads must be >= 0, got {self.threads}")
        if self.providers is not None and not isinstance(self.providers, tuple):
            object.__setattr__(self, "providers", tuple(self.providers))
        for name in self.providers or ():  # a name the table does not know is a bad value, not a provider absent here
            try:
                _providers.spec(name)
            except ValueError as error:
                raise ValueError(f"providers: {error}") from None

    def open_arguments(self) -> dict:
        """StreamRunner.open's keyword arguments."""
        values = asdict(self)
        values["providers"] = list(self.providers) if self.providers else None
        return values
