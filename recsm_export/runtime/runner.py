"""Stateful RecSM runtime: StreamRunner, frame after frame over a verified bundle. numpy + onnxruntime only.

This file is copied verbatim into every bundle as runner.py, and the runtime's other modules beside it as
recsm_<name>.py (BUNDLED_MODULES), so none of them may import torch or the rest of the toolkit: a robot or
car computer has neither.

    runner = StreamRunner.open("bundle/")          # verifies checksums; fastest validated provider here; largest K
    disp = runner.step(left_rgb, right_rgb)       # HxWx3 uint8 (or float32 0..255) -> HxW float32 px
    runner.confidence                             # HxW float32 in 0..1 for that frame (None without a confidence output)
    runner.reset()                                # next step runs the keyframe graph
    runner.reset(initial_disparity=d0)            # seed from your own disparity
    runner.stats                                  # frames, keyframes and why, latency, provider
    StreamRunner.open("bundle/", left_right=True)  # opt-in: the confidence from a second, mirrored pass (left_right.py)

The runner owns the state: the previous step's disparity at graph resolution, or its `state` output
where the graphs output one apart from the disparity shown (schema 2 and 3), kept where the session keeps it
(on a GPU, on the device). It re-seeds through the keyframe graph on the first frame, after reset(), on a
change of frame size, on a non-finite output, every `keyframe_every` frames if set, and when the recursion
has lost track (keyframe_policy.py).

Made of: `GraphSessions` (graph_sessions.py, the sessions and their ports), `choose_session`
(session_choice.py), `FrameGeometry` (frame_geometry.py), `KeyframePolicy` (keyframe_policy.py),
`photometric_error` (photometric.py), `RunnerStats` (stats.py) and the frame checks (frames.py).
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

try:
    from . import frame_geometry as _frame_geometry
    from . import frames as _frames
    from . import graph_sessions as _graph_sessions
    from . import keyframe_policy as _keyframe_policy
    from . import left_right as _left_right
    from . import manifest as _manifest
    from . import photometric as _photometric
    from . import runner_options as _runner_options
    from . import session_choice as _session_choice
    from . import stats as _stats
except ImportError:  # inside a bundle: runner.py sits beside its copies of the other modules
    import recsm_frame_geometry as _frame_geometry
    import recsm_frames as _frames
    import recsm_graph_sessions as _graph_sessions
    import recsm_keyframe_policy as _keyframe_policy
    import recsm_left_right as _left_right
    import recsm_manifest as _manifest
    import recsm_photometric as _photometric
    import recsm_runner_options as _runner_options
    import recsm_session_choice as _session_choice
    import recsm_stats as _stats

# The runtime's modules a bundle carries beside runner.py, each as recsm_<name>.py (export/bundle.py copies them).
BUNDLED_MODULES = ("manifest", "providers", "sessions", "ort_backend", "openvino_backend", "depth", "graph_sessions",
                   "session_choice", "frame_geometry", "frames", "keyframe_policy", "left_right", "photometric", "stats",
                   "runner_options")

# The bundle errors, also under runner's names: an application of a bundle imports them from runner.py.
Manifest, load_manifest = _manifest.Manifest, _manifest.load_manifest
BundleError, BundleSchemaError, BundleChecksumError = _manifest.BundleError, _manifest.BundleSchemaError, _manifest.BundleChecksumError
BundleMissingFileError, BundleUnsafePathError = _manifest.BundleMissingFileError, _manifest.BundleUnsafePathError
FrameGeometry, KeyframePolicy, RunnerStats = _frame_geometry.FrameGeometry, _keyframe_policy.KeyframePolicy, _stats.RunnerStats


NON_FINITE_CONFIDENCE = ("the keyframe graph output a non-finite confidence (a reduced-precision variant?): those pixels are "
                         "given confidence 0")


def _mean(confidence: np.ndarray | None) -> float | None:
    """A frame's mean confidence for the keyframe policy; None where there is none (or it is not finite)."""
    if confidence is None:
        return None
    mean = float(confidence.mean())
    return mean if np.isfinite(mean) else None


class StreamRunner:
    """Runs a bundle frame after frame, owning the recursion's state.

    Made of a `GraphSessions` (the ONNX Runtime sessions), a `FrameGeometry` (frames in and out of
    the graphs' size) and a `KeyframePolicy` (when to re-seed); the runner holds the state and the
    stats. One runner serves one stream from one thread at a time: a second `step` while one is
    running raises RuntimeError instead of corrupting the state. Many runners in many threads are fine."""

    def __init__(self, bundle_dir, manifest: _manifest.Manifest, providers=None, k: int | None = None, keyframe_every: int | None = None,
                 consistency_ratio: float = 2.0, consistency_floor: float = 6.0, threads: int = 0, fit: str = "pad",
                 precision: str | None = None, left_right: bool = False):
        self.bundle_dir = Path(bundle_dir)
        self.manifest = manifest
        self.options = _runner_options.RunnerOptions(  # what it was asked (a default stays None: the choice is in stats)
            tuple(providers) if providers else None, k, precision, keyframe_every, threads, fit, left_right,
            consistency_ratio, consistency_floor)
        steps = manifest.step_graphs
        self.k = manifest.step_k(k)
        self.policy = _keyframe_policy.KeyframePolicy(keyframe_every, consistency_ratio, consistency_floor,
                                                      _keyframe_policy.confidence_drop_for(manifest.model))
        # ONNX Runtime's workers spin after each run by default, on the cores where the video reader
        # and writer threads then want to run: the settings stop them when a run returns.
        choice = _session_choice.choose_session(manifest, providers, threads, precision)
        self.session_settings = choice.settings
        self.sessions = _graph_sessions.GraphSessions(self.bundle_dir, manifest, steps[self.k], choice.settings, choice.files)
        self.geometry = _frame_geometry.FrameGeometry(manifest.graphs[steps[self.k]].inputs[0].shape, manifest.input.padding_multiple, fit)
        self.provider = self.session_settings.provider
        self.stats = _stats.RunnerStats(provider=self.provider, precision=choice.precision, fallback=choice.note, k=self.k,
                                 fit=fit)
        self._state = None  # previous disparity at graph resolution ([1,1,h,w] numpy, or an OrtValue on device)
        self._confidence = None  # the last frame's confidence at its own size (None before a step, or without one)
        self._seed = None  # a user's initial disparity waiting for the next step
        self._busy = threading.Lock()
        self._mirror, self._left_right_weights = None, None
        if left_right:
            self._open_mirror()

    def _open_mirror(self) -> None:
        """The left-right mode's second stream: the mirrored, swapped pair through the same sessions, with its own state,
        keyframe policy and stats."""
        if not self.has_confidence:
            raise ValueError("left_right needs a bundle whose graphs output a confidence (schema 3)")
        weights = _left_right.weights_of(self.manifest.model)
        if weights is None:
            raise ValueError(f"{self.bundle_dir}: this bundle records no left-right weights (model.config.analytic.left_right): "
                             "export it again with this toolkit to use left_right")
        mirror = object.__new__(StreamRunner)
        mirror.__dict__.update(self.__dict__)
        mirror.policy = _keyframe_policy.KeyframePolicy(self.policy.every, self.policy.ratio, self.policy.floor, self.policy.confidence_drop)
        mirror.stats = _stats.RunnerStats(provider=self.provider, precision=self.stats.precision, fallback=self.stats.fallback, k=self.k,
                                          fit=self.geometry.fit)
        mirror._busy, mirror._mirror = threading.Lock(), None
        self._mirror, self._left_right_weights = mirror, weights

    @property
    def left_right(self) -> bool:
        """The confidence comes from the left-right mode (a second, mirrored pass per frame)."""
        return self._mirror is not None

    @classmethod
    def open(cls, bundle_dir, options: "_runner_options.RunnerOptions | None" = None, **overrides) -> "StreamRunner":
        """Verify the bundle and create the sessions as `options` (a RunnerOptions, with any field replaced by
        `overrides`: `StreamRunner.open(bundle, threads=1)`) say: the fastest usable provider and the largest K unless asked."""
        options = dataclasses.replace(options or _runner_options.RunnerOptions(), **overrides)
        fields = dataclasses.asdict(options)
        fields["providers"] = list(options.providers) if options.providers else None
        return cls(bundle_dir, load_manifest(bundle_dir), **fields)

    @property
    def keyframe_every(self) -> int | None:
        return self.policy.every

    @property
    def has_confidence(self) -> bool:
        """The bundle's graphs output a confidence (schema 3)."""
        return self.sessions.has_confidence

    @property
    def confidence(self) -> np.ndarray | None:
        """The last step's confidence: HxW float32 in 0..1 at the frame's own size, placed like the disparity step()
        returned (padding or scale undone): the probability that the disparity at that pixel is within KITTI's rule
        (error <= 3 px or <= 5 %). None before the first step and for bundles without a confidence output. A copy:
        editing it changes nothing in the runner."""
        return None if self._confidence is None else self._confidence.copy()

    # --- state -----------------------------------------------------------------------------
    def reset(self, initial_disparity: np.ndarray | None = None) -> None:
        """Forget the state. The next step runs the keyframe graph, or starts from initial_disparity
        (HxW px at the size of the frames you will pass) if given."""
        with self._exclusive("reset"):
            self._reset(initial_disparity)
            if self._mirror is not None:
                self._mirror._reset(None)

    def new_stream(self) -> None:
        """Start another stream with the same sessions: state, keyframe policy and stats as a freshly
        opened runner's, so the stream's results are exactly those a new runner would give."""
        with self._exclusive("new_stream"):
            self._reset(None)
            self.policy.start("first frame")
            self.stats = _stats.RunnerStats(provider=self.provider, precision=self.stats.precision, fallback=self.stats.fallback, k=self.k,
                                     fit=self.geometry.fit)
        if self._mirror is not None:
            self._mirror.new_stream()

    def _reset(self, initial_disparity: np.ndarray | None) -> None:
        if initial_disparity is not None:
            seed = np.asarray(initial_disparity, dtype=np.float32)
            if seed.ndim != 2 or seed.size == 0:
                raise ValueError(f"initial_disparity must be a non-empty HxW array, got shape {seed.shape}")
            if not np.all(np.isfinite(seed)):
                raise ValueError("initial_disparity contains non-finite values")
            width = seed.shape[1]
            if np.abs(seed).max() > width:  # no pixel's match lies further away than the frame is wide
                raise ValueError(f"initial_disparity has values up to {float(np.abs(seed).max()):.4g} px: a disparity lies "
                                 f"within +-{width} px (the frame's width)")
            self._seed = seed
        else:
            self._seed = None
        self._state = None
        self.policy.reset()

    def snapshot(self) -> dict[str, np.ndarray]:
        """The recursion's state and the keyframe policy's, as plain arrays (np.savez-able, no pickle):
        `restore` continues from here exactly, as if the stream had never stopped."""
        with self._exclusive("snapshot"):
            state = self.sessions.state_to_host(self._state)
            counters = {**self.stats.counters(), **self.policy.to_dict(), "k": self.k, "fit": self.geometry.fit,
                        "precision": self.stats.precision, "provider": self.provider}
            snapshot = {"state": np.zeros((0,), np.float32) if state is None else np.array(state, np.float32),
                        "counters": np.array(json.dumps(counters))}
        if self._mirror is not None:  # the mirrored stream's own recursion, so a resumed left-right run continues exactly
            snapshot.update({f"mirror_{name}": value for name, value in self._mirror.snapshot().items()})
        return snapshot

    def restore(self, snapshot: dict) -> None:
        """Continue from a `snapshot` of a runner of the same bundle and K. A snapshot that is not one (a missing or
        malformed field, a state of another size or not finite) raises ValueError and leaves the runner as it was."""
        mirrored = hasattr(snapshot, "keys") and "mirror_state" in snapshot.keys()
        if self._mirror is not None and not mirrored:
            raise ValueError("the snapshot was taken without left_right: this runner's mirrored pass has no state to continue from")
        if self._mirror is None and mirrored:
            raise ValueError("the snapshot was taken with left_right: open the runner with left_right=True to continue it")
        with self._exclusive("restore"):
            counters, state = self._checked_snapshot(snapshot)
            if counters["k"] != self.k:
                raise ValueError(f"the snapshot was taken at K={counters['k']}, this runner runs K={self.k}")
            if counters.get("fit", "pad") != self.geometry.fit:  # the state is laid out in the graph as that fit placed it
                raise ValueError(f"the snapshot was taken with fit={counters.get('fit', 'pad')!r}, this runner uses "
                                 f"fit={self.geometry.fit!r}")
            if counters.get("precision", "fp32") != self.stats.precision:  # another variant would not continue the same stream
                raise ValueError(f"the snapshot was taken on the {counters.get('precision', 'fp32')} variant, this runner "
                                 f"runs {self.stats.precision}: pass --precision {counters.get('precision', 'fp32')}")
            taken_on = counters.get("provider", self.provider)  # another provider computes another stream (an older snapshot: unsaid)
            if taken_on != self.provider:
                raise ValueError(f"the snapshot was taken on {taken_on}, this runner runs on {self.provider}: resume on the "
                                 "provider that took it (--providers)")
            if self._mirror is not None:  # checked and taken whole, or refused with this runner as it was
                self._mirror.restore({name[len("mirror_"):]: snapshot[name] for name in ("mirror_state", "mirror_counters")})
            self._state = None if state.size == 0 else self.sessions.to_state(np.ascontiguousarray(state))
            self.policy.load(counters)
            self._seed = None
            self.stats.load_counters(counters)

    def _checked_snapshot(self, snapshot) -> tuple[dict, np.ndarray]:
        if not hasattr(snapshot, "keys") or not {"state", "counters"} <= set(snapshot.keys()):
            raise ValueError("not a runner snapshot: it needs 'state' and 'counters' (StreamRunner.snapshot())")
        try:
            counters = json.loads(str(snapshot["counters"]))
            state = np.asarray(snapshot["state"], np.float32)
        except (TypeError, ValueError) as error:
            raise ValueError(f"not a runner snapshot: {error}") from error
        needed = {"k": int, "frames": int, "keyframes": int, "external_seeds": int, "keyframe_reasons": dict,
                  "keyframe_frames": list, "since_keyframe": int}
        if not isinstance(counters, dict) or any(not isinstance(counters.get(key), kind) for key, kind in needed.items()):
            raise ValueError(f"not a runner snapshot: 'counters' must hold {', '.join(needed)}")
        if min(counters[key] for key in ("frames", "keyframes", "external_seeds", "since_keyframe")) < 0:
            raise ValueError("not a runner snapshot: a negative count")
        if "pending_reason" not in counters or not isinstance(counters["pending_reason"], (str, type(None))):
            raise ValueError("not a runner snapshot: 'pending_reason' must be a reason or null")
        size = counters.get("frame_size", "missing")
        if size is not None and not (isinstance(size, list) and len(size) == 2 and all(isinstance(v, int) and v > 0 for v in size)):
            raise ValueError(f"not a runner snapshot: frame_size {size!r}")
        if self.has_confidence and "baseline_confidence" not in counters:  # else a scene cut at the next frame goes unseen
            raise ValueError("the snapshot has no baseline_confidence (taken before the confidence baseline existed): the "
                             "keyframe policy could not continue the stream")
        for name in ("baseline_error", "baseline_confidence"):
            baseline = counters.get(name)
            if baseline is not None and (not isinstance(baseline, (int, float)) or not np.isfinite(baseline) or baseline < 0):
                raise ValueError(f"not a runner snapshot: {name} {baseline!r}")
        if state.size:
            expected = (1, 1, *self.geometry.graph_size) if not self.geometry.dynamic else None
            if state.ndim != 4 or state.shape[:2] != (1, 1) or (expected is not None and state.shape != expected):
                raise ValueError(f"the snapshot's state is {state.shape}, this bundle's graphs take {expected or '[1, 1, H, W]'}")
            if not np.all(np.isfinite(state)):
                raise ValueError("the snapshot's state contains non-finite values")
        return counters, state

    # --- one frame -------------------------------------------------------------------------
    def step(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """One stereo frame -> HxW float32 disparity in pixels (left view)."""
        with self._exclusive("step"):
            return self._step(left, right)

    @contextmanager
    def _exclusive(self, what: str):
        if not self._busy.acquire(blocking=False):
            raise RuntimeError(f"StreamRunner.{what} called while another thread is in the runner: one runner serves one "
                               "stream from one thread at a time (open one runner per stream)")
        try:
            yield
        finally:
            self._busy.release()

    def _frame_confidence(self, outputs, placement, h: int, w: int) -> np.ndarray | None:
        """The outputs' confidence at the frame's own size (the keyframe policy reads its mean), None without one."""
        return None if outputs.confidence is None else self.geometry.confidence_from_graph(outputs.confidence, placement, h, w)

    def _left_right_confidence(self, left_f, right_f, disparity, confidence) -> np.ndarray:
        """The mirrored pass's right-view disparity checks this frame's (left_right.py); its frames count in the mirror's stats."""
        mirrored = self._mirror._step(np.ascontiguousarray(right_f[:, ::-1]), np.ascontiguousarray(left_f[:, ::-1]))
        difference = _left_right.left_right_difference(disparity, np.ascontiguousarray(mirrored[:, ::-1]))
        return _left_right.left_right_confidence(confidence, difference, self._left_right_weights)

    def _trusted_nowhere_unless_finite(self, confidence: np.ndarray | None) -> np.ndarray | None:
        """The keyframe's confidence with its non-finite pixels at 0 (nothing to re-seed from: they are not trusted), said
        once in the stats' warnings, so --min-confidence, the PNG and the keyframe policy never meet a NaN."""
        if confidence is None or np.all(np.isfinite(confidence)):
            return confidence
        if NON_FINITE_CONFIDENCE not in self.stats.warnings:
            self.stats.warnings.append(NON_FINITE_CONFIDENCE)
        return np.where(np.isfinite(confidence), confidence, np.float32(0.0)).astype(np.float32)

    def _step(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        left_f, right_f = _frames.check_frame(left, "left"), _frames.check_frame(right, "right")
        if left_f.shape != right_f.shape:
            raise ValueError(f"left {left_f.shape[:2]} and right {right_f.shape[:2]} frames differ in size")
        if self.stats.frames == 0 and _frames.is_grayscale(left_f) and _frames.GRAYSCALE_WARNING not in self.stats.warnings:
            self.stats.warnings.append(_frames.GRAYSCALE_WARNING)
        started = time.perf_counter()
        h, w = left_f.shape[:2]
        placement = self.geometry.place(h, w)
        if self._seed is not None and self._seed.shape != (h, w):
            raise ValueError(f"initial_disparity is {self._seed.shape}, frames are {(h, w)}")
        left_g, right_g = self.geometry.image_to_graph(left_f, placement), self.geometry.image_to_graph(right_f, placement)
        reason = self.policy.reason_for((h, w))
        if self._seed is not None:
            self._state = self.sessions.to_state(self.geometry.disparity_to_graph(self._seed, placement))
            self._seed, reason = None, None
            self.policy.restarted(None)
            self.stats.external_seeds += 1
        if reason is None:
            outputs = self.sessions.run_step(left_g, right_g, self._state)
            confidence = self._frame_confidence(outputs, placement, h, w)
            if not np.all(np.isfinite(outputs.shown)) or (confidence is not None and not np.all(np.isfinite(confidence))):
                reason = "non-finite output"
            else:
                error = _photometric.photometric_error(left_g, right_g, outputs.shown)
                self.stats.last_photometric_error = error
                mean_confidence = _mean(confidence)
                if self.policy.lost_track(error, mean_confidence):
                    reason = "lost track"
                else:
                    self.policy.stepped(error, mean_confidence)
                    self._state = outputs.state
        if reason is not None:
            outputs = self.sessions.run_keyframe(left_g, right_g)
            confidence = self._trusted_nowhere_unless_finite(self._frame_confidence(outputs, placement, h, w))
            self._state = self.sessions.to_state(outputs.state)
            self.stats.keyframes += 1
            self.stats.keyframe_reasons[reason] += 1
            self.stats.keyframe_frames.append((self.stats.frames, reason))
            error = _photometric.photometric_error(left_g, right_g, outputs.shown)
            self.policy.restarted(error, _mean(confidence))
            self.stats.last_photometric_error = error
        self.policy.done((h, w))
        out = self.geometry.disparity_from_graph(outputs.shown, placement, h, w)
        if self._mirror is not None:
            confidence = self._left_right_confidence(left_f, right_f, out, confidence)
        self._confidence = confidence
        elapsed = (time.perf_counter() - started) * 1000
        self.stats.frames += 1
        self.stats.latency_ms.append(elapsed)
        self.stats.total_ms += elapsed
        return out

