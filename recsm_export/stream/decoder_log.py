"""Decoder errors that OpenCV does not report: FFmpeg prints them ("[ffv1 @ 0x...] slice CRC
mismatch") on the process's stderr and still hands back a frame, wrong. `DecoderLog` listens on
file descriptor 2 while a stream is read, passes everything through unchanged, and keeps FFmpeg's
lines, so that a damaged video becomes a counted problem instead of silently wrong disparities.

It redirects the whole process's stderr, so it is for the command-line tools and the workers they
own, not for a library call inside someone else's program.
"""

from __future__ import annotations

import os
import re
import threading

# Searched, not anchored: on a terminal FFmpeg's line lands right after a progress bar's redraw.
FFMPEG_LINE = re.compile(r"\[[\w,\- ]+ @ (0x)?[0-9a-fA-F]+\].*")
_SYNC = b"\x00recsm-decoder-log-sync\n"  # one small write: it reaches the pipe whole (PIPE_BUF)


class DecoderLog:
    """with DecoderLog() as log: ...; log.errors -> FFmpeg's messages, in order."""

    def __init__(self, keep: int = 20):
        self.errors: list[str] = []
        self.count = 0
        self._keep = keep

    def __enter__(self) -> "DecoderLog":
        self._read, write = os.pipe()
        self._saved = os.dup(2)
        os.dup2(write, 2)
        os.close(write)
        self._synced = threading.Event()
        self._closing, self._exited = threading.Lock(), False
        self._thread = threading.Thread(target=self._pump, daemon=True)
        self._thread.start()
        return self

    def sync(self) -> None:
        """Wait until everything written to stderr so far has been looked at."""
        self._synced.clear()
        os.write(2, _SYNC)
        self._synced.wait(timeout=5)

    def __exit__(self, *exc) -> None:
        os.dup2(self._saved, 2)  # the pipe's last writer goes: the pump reads to its end and stops
        self._thread.join(timeout=5)
        with self._closing:
            self._exited = True
            if not self._thread.is_alive():  # else the pump (a child process holds the pipe) closes it at its end
                os.close(self._saved)

    def _pump(self) -> None:
        pending = b""
        with os.fdopen(self._read, "rb", buffering=0) as pipe:
            while chunk := pipe.read(65536):
                synced = _SYNC in chunk
                chunk = chunk.replace(_SYNC, b"")
                if chunk:
                    self._pass_through(chunk)
                # A progress bar redraws with \r only: it ends a line too, so `pending` stays short.
                pending += chunk.replace(b"\r", b"\n")
                *lines, pending = pending.split(b"\n")
                for line in lines:
                    self._look_at(line)
                if synced:
                    self._synced.set()
        self._look_at(pending)
        with self._closing:
            if self._exited:  # __exit__ gave up waiting and left the descriptor to us
                os.close(self._saved)

    def _pass_through(self, chunk: bytes) -> None:
        """At once, so progress bars and errors still show; a stderr that fails (a closed pipe) loses the
        text but never stops the draining, or every writer of fd 2 would block."""
        try:
            os.write(self._saved, chunk)
        except OSError:
            pass

    def _look_at(self, raw: bytes) -> None:
        match = FFMPEG_LINE.search(raw.decode(errors="replace").strip())
        if match:
            self.count += 1
            if len(self.errors) < self._keep:
                self.errors.append(match.group(0))
