"""The paper's learning-rate shape, in steps: linear warm-up 5.8e-5 -> 4e-4 over the first
10/700 of training, hold until 300/700, then linear decay to 2e-6 at the end."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PaperSchedule:
    total_steps: int
    start_lr: float = 5.8e-5
    peak_lr: float = 4e-4
    final_lr: float = 2e-6
    warmup_fraction: float = 10 / 700
    hold_until_fraction: float = 300 / 700

    def lr(self, step: int) -> float:
        total = max(self.total_steps, 1)
        warmup_end = max(1, round(total * self.warmup_fraction))
        hold_end = max(warmup_end, round(total * self.hold_until_fraction))
        if step < warmup_end:
            return self.start_lr + (self.peak_lr - self.start_lr) * step / warmup_end
        if step < hold_end:
            return self.peak_lr
        span = max(total - hold_end, 1)
        progress = min((step - hold_end) / span, 1.0)
        return self.peak_lr + (self.final_lr - self.peak_lr) * progress
