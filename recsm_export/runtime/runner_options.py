"""How a StreamRunner runs a bundle, written once: recsm-run's options, the fleet's workers, the ROS 2 node and an
application make one of these, validated where it is made, and open the runner with it
(`StreamRunner.open(bundle, options, **overrides)`). Each field carries its help text, from which recsm-run's command
line is generated; a bad value is an `OptionError` naming its field."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

try:
    from . import providers as _providers
except ImportError:  # inside a bundle the runtime's modules sit side by side as recsm_<name>.py
    import recsm_providers as _providers

FITS = ("pad", "scale")  # frames smaller than the bundle: padded, or scaled up to fill it (frame_geometry.py)


class OptionError(ValueError):
    """A bad value of one option: `field` names it (a command line turns it into its flag's usage error)."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


def option(default, help: str, *flags: str, factory=None, **settings):
    """A field of an options dataclass with its help and, where a command line is generated from it
    (recsm_export/cli/config_options.py), its spellings and other settings: the one place an option is written.
    `factory`: a default made afresh for each instance (a list)."""
    metadata = {"help": help, **({"flags": flags} if flags else {}), **settings}
    if factory is not None:
        return field(default_factory=factory, metadata=metadata)
    return field(default=default, metadata=metadata)


@dataclass(frozen=True)
class RunnerOptions:
    providers: tuple[str, ...] | None = option(None, "comma-separated providers to choose from, e.g. openvino,cpu (default: "
                                               "the fastest one the bundle was validated on that is usable here)",
                                               "--providers", comma_list=True)
    k: int | None = option(None, "SCS count (default: the largest in the bundle)", "--k", min=1)
    precision: str | None = option(None, "the bundle's precision variant to run, e.g. int8 or bf16 (default: the fastest "
                                   "validated one usable here)", "--precision")
    # live: a running runner takes a change (its policy's `every`): recsm-ros2's parameter is set on a running node
    keyframe_every: int | None = option(None, "re-seed through the keyframe graph every N frames (default: only when "
                                        "needed)", "--keyframe-every", min=1, live=True)
    threads: int = option(0, "ONNX Runtime intra-op threads (0: default)", "--threads", min=0)
    fit: str = option("pad", "frames smaller than the bundle: 'pad' them, or 'scale' them up to fill it (disparities "
                      "scale too: better for far scenes, worse for near ones)", "--fit", choices=FITS)
    left_right: bool = option(False, "the confidence from a second, mirrored pass of the bundle per frame (left-right "
                              "agreement, left_right.py): about twice the time per frame", "--left-right", panel="Confidence")
    # The keyframe policy's "lost track" thresholds (keyframe_policy.py): an application's, not a command's.
    consistency_ratio: float = option(2.0, "re-seed when the photometric error exceeds its baseline this many times",
                                      cli=False)
    consistency_floor: float = option(6.0, "... and this many grey levels", cli=False)

    # What StreamRunner.restore refuses itself, naming the value the snapshot ran with (a default resolves to the
    # provider, K, precision actually used): a resume point's identity leaves them to it.
    RESTORE_CHECKS = ("providers", "k", "precision", "fit", "left_right")

    def __post_init__(self) -> None:
        if self.fit not in FITS:
            raise OptionError("fit", f"fit must be one of {', '.join(FITS)}, got {self.fit!r}")
        if self.k is not None and self.k < 1:
            raise OptionError("k", f"k must be >= 1, got {self.k}")
        if self.keyframe_every is not None and self.keyframe_every < 1:
            raise OptionError("keyframe_every", f"keyframe_every must be >= 1, got {self.keyframe_every}")
        if self.threads < 0:
            raise OptionError("threads", f"threads must be >= 0, got {self.threads}")
        if self.providers is not None and not isinstance(self.providers, tuple):
            object.__setattr__(self, "providers", tuple(self.providers) or None)
        for name in self.providers or ():  # a name the table does not know is a bad value, not a provider absent here
            try:
                _providers.spec(name)
            except ValueError as error:
                raise OptionError("providers", f"providers: {error}") from None

    def identity(self) -> dict:
        """Plain values naming what shapes the disparities (threads do not): what a --videos job's rerun and a
        resume point compare."""
        values = asdict(self)
        values.pop("threads")
        values["providers"] = list(self.providers) if self.providers else None
        return values
