"""The live rate against the rate a bundle was chosen for: a bundle written by `recsm-export --budget-ms` records
the step time it measured on the export machine, and a run that delivers frames more slowly than that (another
machine, cores shared with other work, outputs that cost more than the step) is said once, so the user knows the
budget the bundle was picked for does not hold here.

The live rate is taken over the last WINDOW frames delivered (time between outputs, reading and writing included),
after the first SETTLE frames (the keyframe graph and the first runs are slower), and the warning comes when it is
below TOLERANCE of the measured rate: a 10 % slack for the noise of a shared machine.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

WINDOW = 10
SETTLE = 3
TOLERANCE = 0.9


@dataclass
class RateWatch:
    measured_ms: float  # the bundle's measured step
    budget_ms: float | None = None
    window: int = WINDOW
    settle: int = SETTLE
    tolerance: float = TOLERANCE
    warning: str | None = None  # said once, then kept here
    _times: deque = field(default_factory=deque)
    _frames: int = 0

    @classmethod
    def for_bundle(cls, manifest, provider: str) -> "RateWatch | None":
        """A watch for a bundle chosen by a budget, on the provider the runner runs; None for any other bundle."""
        measured = manifest.budget_step_ms(provider)
        return None if measured is None else cls(measured, manifest.budget.get("budget_ms"))

    @property
    def measured_fps(self) -> float:
        return 1e3 / self.measured_ms

    def frame(self, now: float) -> str | None:
        """Call when a frame's result is delivered (`now`: time.perf_counter()); returns the warning the one time it is due."""
        self._frames += 1
        if self.warning is not None or self._frames <= self.settle:
            return None
        self._times.append(now)
        if len(self._times) > self.window + 1:
            self._times.popleft()
        if len(self._times) <= self.window:
            return None
        live = self.window / max(self._times[-1] - self._times[0], 1e-9)
        if live >= self.tolerance * self.measured_fps:
            return None
        budget = f" within a {self.budget_ms:g} ms budget" if self.budget_ms else ""
        self.warning = (f"live rate {live:.1f} frames/s is below the {self.measured_fps:.1f} this bundle was measured at "
                        f"(step {self.measured_ms:.1f} ms{budget}, on the export machine): the budget it was chosen for does "
                        "not hold here")
        return self.warning
