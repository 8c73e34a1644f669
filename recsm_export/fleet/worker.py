"""One worker of a many-stream job: a StreamRunner whose sessions are created once, serving one
stream after another (Ray runs it as an actor; nothing here imports Ray).

Each stream starts from a fresh runner state and goes through `run_stream`, exactly as the
single-stream recsm-run does, into the staging folder the driver names. A source that is bad
input comes back as a failure with its reason; anything else (a dead process) is the driver's to
handle.
"""

from __future__ import annotations

import os
from pathlib import Path

from recsm_export.runtime.runner import StreamRunner
from recsm_export.runtime.runner_options import RunnerOptions
from recsm_export.stream.decoder_log import DecoderLog
from recsm_export.stream.job import RunOptions, run_stream
from recsm_export.stream.output_options import OutputOptions
from recsm_export.stream.source import StreamError
from recsm_export.stream.source_spec import open_source

from .source_list import SourceSpec


class StreamWorker:
    def __init__(self, bundle: str, runner_options: RunnerOptions, output_options: OutputOptions, max_frames: int | None):
        self.runner = StreamRunner.open(bundle, runner_options)
        self.output_options, self.max_frames = output_options, max_frames
        self.frames_done = 0

    def pid(self) -> int:
        return os.getpid()

    def progress(self) -> int:
        """Frames written of the stream in hand (read while `process` runs: the actor has two threads)."""
        return self.frames_done

    def process(self, source: SourceSpec, staging: str) -> dict:
        """Run one source into `staging`; {"ok": True, frames, problems, metrics} or {"ok": False, reason}."""
        self.frames_done = 0
        try:
            stream = open_source(source)
            self.runner.new_stream()
            options = RunOptions(out=Path(staging), gt_dir=Path(source.gt) if source.gt else None, protected=source.inputs(),
                                 max_frames=self.max_frames, **vars(self.output_options))

            def on_frame(frames: int, fps: float) -> None:
                self.frames_done = frames

            with DecoderLog() as decoder_log:  # this process is the worker's own: its stderr can be listened to
                result = run_stream(self.runner, stream, options, progress=on_frame, decoder_log=decoder_log)
        except (StreamError, ValueError, OSError) as error:  # bad input: this source fails, the job goes on
            return {"ok": False, "reason": str(error)}
        metrics = result.metrics["mean"] if result.metrics else None
        return {"ok": True, "frames": result.frames, "problems": result.problems, "metrics": metrics, "seconds": result.seconds}
