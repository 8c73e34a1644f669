"""Stateful RecSM runtime: StreamRunner, frame after frame over a verified bundle. numpy + onnxruntime only.

This file is copied verbatim into every bundle as runner.py (and providers.py and manifest.py beside it
as recsm_providers.py and recsm_manifest.py), so it must never import torch or the rest of the toolkit:
a robot or car computer has neither.

    runner = StreamRunner.open("bundle/")          # verifies checksums; fastest validated provider here; largest K
    disp = runner.step(left_rgb, right_rgb)       # HxWx3 uint8 (or float32 0..255) -> HxW float32 px
    runner.reset()                                # next step runs the keyframe graph
    runner.reset(initial_disparity=d0)            # seed from your own disparity
    runner.stats                                  # frames, keyframes and why, latency, provider

The runner owns the state: the previous step's disparity at graph resolution, or its `state` output
where the graphs output one apart from the disparity shown (schema 2). It re-seeds through the
keyframe graph on the first frame, after reset(), on a change of frame size, on a non-finite
output, every `keyframe_every` frames if set, and when the recursion has lost track.

Lost-track check: the photometric error of the right image warped onto the left by the new
disparity as shown (mean absolute RGB difference, 8-bit levels, over pixels whose match lies inside the
image). It is compared with a running baseline of the same error since the last keyframe; a frame
whose error exceeds `consistency_ratio` x baseline (default 2.0) and `consistency_floor` levels
(default 6.0, so clean textureless scenes do not trigger on noise) is re-run through the keyframe
graph. A scene cut leaves the step graph searching around a disparity that belongs to another
scene; the warped image then stops matching and the error typically jumps several-fold.
"""

from __future__ import annotations

import json
import threading
import time
from collections import Counter, deque
from contextlib import contextmanager
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import onnxruntime as ort

try:
    from . import manifest as _manifest
    from . import providers as _providers
except ImportError:  # inside a bundle: runner.py sits beside its copies of manifest.py and providers.py
    import recsm_manifest as _manifest
    import recsm_providers as _providers

# The manifest's types and checks, also under runner's names (code that took the bundle errors from runner.py).
Graph, Manifest, Session = _manifest.Graph, _manifest.Manifest, _manifest.Session
MANIFEST, OUTPUT_NAMES, load_manifest, sha256_file = _manifest.MANIFEST, _manifest.OUTPUT_NAMES, _manifest.load_manifest, _manifest.sha256_file
BundleError, BundleSchemaError, BundleChecksumError = _manifest.BundleError, _manifest.BundleSchemaError, _manifest.BundleChecksumError
BundleMissingFileError, BundleUnsafePathError = _manifest.BundleMissingFileError, _manifest.BundleUnsafePathError

PROVIDERS_FILE = "recsm_providers.py"  # the bundle's copy of recsm_export/runtime/providers.py
MANIFEST_FILE = "recsm_manifest.py"  # the bundle's copy of recsm_export/runtime/manifest.py
# Without a "sessions" list in the manifest (bundles from before it), the providers a bundle may
# run on: every graph was validated on the CPU provider, and the GPU ones compute in fp32 too.
_UNLISTED_PREFERENCE = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")


def check_graph_ports(path: Path, name: str, graph: Graph, session) -> None:
    """The ONNX file's inputs and outputs must be the ones the manifest declares (names and shapes)."""
    for side, ports in (("inputs", session.get_inputs()), ("outputs", session.get_outputs())):
        declared = [(p.name, [d if isinstance(d, int) else None for d in p.shape]) for p in getattr(graph, side)]
        actual = [(p.name, [d if isinstance(d, int) else None for d in p.shape]) for p in ports]
        if declared != actual:
            raise BundleSchemaError(f"{path}: graph {name!r} declares {side} {declared}, its ONNX file has {actual}")


def shown_and_state(outputs: list):
    """A graph's outputs, in order -> (the disparity shown, the recursion's state). A graph whose model shows
    what it feeds back has one output (`disp`), both; otherwise `disp` is shown and `state` fed back (the
    runner checks the names against the manifest's schema)."""
    return outputs[0], outputs[-1]


# --- the runner ---------------------------------------------------------------------------------


@dataclass
class RunnerStats:
    """What the runner did. `STREAM_COUNTERS` are the fields a snapshot carries, so a restored stream counts on."""

    STREAM_COUNTERS = ("frames", "keyframes", "external_seeds", "keyframe_reasons", "keyframe_frames", "warnings")

    provider: str = ""
    precision: str = "fp32"
    fallback: str = ""  # why the runner does not run on the bundle's first choice ("" when it does)
    k: int = 0
    fit: str = "pad"  # how frames smaller than the bundle were placed (FrameGeometry)
    frames: int = 0
    keyframes: int = 0
    external_seeds: int = 0  # reset(initial_disparity=...) seeds that were used
    keyframe_reasons: Counter = field(default_factory=Counter)
    keyframe_frames: deque = field(default_factory=lambda: deque(maxlen=1000))  # (frame index, reason)
    latency_ms: deque = field(default_factory=lambda: deque(maxlen=1000))  # most recent frames
    total_ms: float = 0.0
    last_photometric_error: float = float("nan")
    warnings: list = field(default_factory=list)  # input that works but costs accuracy (grayscale frames), each said once

    @property
    def mean_latency_ms(self) -> float:
        return self.total_ms / self.frames if self.frames else float("nan")

    def to_dict(self) -> dict:
        recent = np.asarray(self.latency_ms) if self.latency_ms else np.asarray([np.nan])
        plain = {f.name: _plain(getattr(self, f.name)) for f in fields(self) if f.name not in ("latency_ms", "total_ms")}
        return {**plain, "mean_latency_ms": self.mean_latency_ms, "median_latency_ms_recent": float(np.median(recent)),
                "p90_latency_ms_recent": float(np.percentile(recent, 90))}

    def counters(self) -> dict:
        """The stream's counts as JSON values (what `snapshot` keeps)."""
        return {name: _plain(getattr(self, name)) for name in self.STREAM_COUNTERS}

    def load_counters(self, values: dict) -> None:
        self.frames, self.keyframes, self.external_seeds = values["frames"], values["keyframes"], values["external_seeds"]
        self.keyframe_reasons = Counter(values["keyframe_reasons"])
        self.keyframe_frames.clear()
        self.keyframe_frames.extend(tuple(item) for item in values["keyframe_frames"])
        self.warnings = list(values.get("warnings", []))


def _plain(value):
    """A stats value as JSON takes it (Counter -> dict, deque -> list)."""
    return dict(value) if isinstance(value, Counter) else list(value) if isinstance(value, (deque, list)) else value


@dataclass(frozen=True)
class SessionChoice:
    """What the runner runs a bundle with."""
    settings: _providers.SessionSettings  # provider and the compute precision asked of it
    precision: str  # the variant: fp32, bf16, int8, fp16
    files: dict  # graph name -> the file this variant runs ({}: the graphs' own)
    note: str  # why this is not the bundle's first choice ("" when it is)


def choose_session(manifest: Manifest, requested=None, threads: int = 0, precision: str | None = None) -> SessionChoice:
    """What the runner runs the bundle with, and why when that is not the bundle's first choice.

    The manifest's "sessions" lists the validated (provider, precision variant) pairs, fastest
    first; the first whose provider is usable here wins. `requested` (provider names or aliases)
    restricts the choice to those, in the user's order, and `precision` to that variant; either
    raises ValueError when nothing listed matches or nothing matching is usable."""
    listed_by_bundle = bool(manifest.sessions)  # an old bundle's guesses are not fallbacks
    listed = manifest.sessions or [Session(p, "fp32") for p in _UNLISTED_PREFERENCE]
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
        if state.available:
            note = "" if not (skipped and listed_by_bundle) else "; ".join(skipped) + f"; running on {entry.provider} ({entry.precision})"
            settings = _providers.SessionSettings(entry.provider, entry.hint or entry.precision, threads, stop_spinning=True)
            return SessionChoice(settings, entry.precision, dict(entry.files), note)
        skipped.append(f"{entry.provider} ({entry.precision}) absent: {state.reason}")
    raise ValueError("no provider this bundle was validated on is usable here: " + "; ".join(skipped))


FITS = ("pad", "scale")


class FrameGeometry:
    """How frames of any size map into the graphs' input and back. Larger frames are scaled down to
    fit. Smaller ones are padded (replicated edges, like RAFT's InputPadder) with fit="pad", the
    default, or scaled up to fill the input with fit="scale": scaling up multiplies every disparity,
    which helps a far scene and pushes a near one past the model's range. A bundle of dynamic size
    takes every frame as it is (padded to its multiple), whatever the fit."""

    def __init__(self, graph_shape: list, multiple: int, fit: str = "pad"):
        if fit not in FITS:
            raise ValueError(f"fit must be one of {', '.join(FITS)}, got {fit!r}")
        self.dynamic = not all(isinstance(v, int) for v in graph_shape[2:])
        self.graph_size = None if self.dynamic else (int(graph_shape[2]), int(graph_shape[3]))
        self.multiple, self.fit = multiple, fit

    def place(self, h: int, w: int) -> tuple[int, int, int, int]:
        """(scaled h, scaled w, graph h, graph w) for a frame of h x w."""
        if self.dynamic:
            m = self.multiple
            return h, w, -(-h // m) * m, -(-w // m) * m
        gh, gw = self.graph_size
        if h <= gh and w <= gw and self.fit == "pad":
            return h, w, gh, gw
        scale = min(gh / h, gw / w)
        return max(1, int(round(h * scale))), max(1, int(round(w * scale))), gh, gw

    @staticmethod
    def image_to_graph(frame: np.ndarray, placement) -> np.ndarray:
        sh, sw, gh, gw = placement
        if frame.shape[:2] != (sh, sw):
            frame = _resize(frame.astype(np.float32), sh, sw)
        # One pass into the graph's layout (converting, transposing and padding in separate copies cost up to
        # several times as much per frame and view); the padding replicates the last column and row.
        image = np.empty((1, 3, gh, gw), np.float32)
        image[0, :, :sh, :sw] = frame.transpose(2, 0, 1)
        image[0, :, :sh, sw:] = image[0, :, :sh, sw - 1 : sw]
        image[0, :, sh:, :] = image[0, :, sh - 1 : sh, :]
        return image

    @staticmethod
    def disparity_to_graph(disparity: np.ndarray, placement) -> np.ndarray:
        sh, sw, gh, gw = placement
        d = disparity.astype(np.float32)
        if d.shape != (sh, sw):
            d = _resize(d[..., None], sh, sw)[..., 0] * (sw / d.shape[1])
        return np.ascontiguousarray(np.pad(d, ((0, gh - sh), (0, gw - sw)), mode="edge")[None, None])

    @staticmethod
    def disparity_from_graph(disparity: np.ndarray, placement, h: int, w: int) -> np.ndarray:
        sh, sw, _, _ = placement
        d = disparity[0, 0, :sh, :sw]
        if (sh, sw) != (h, w):  # the frame was scaled to fit: back to its size, disparity rescaled
            d = _resize(d[..., None], h, w)[..., 0] * (w / sw)
        # A copy: where the frame fills the graph this would be a view of the output, which a one-output
        # bundle also keeps as its state; a caller editing what it got must not edit the recursion.
        return np.array(d, dtype=np.float32, copy=True)


class KeyframePolicy:
    """When the next frame goes through the keyframe graph instead of the step: the first frame,
    after a reset, a change of frame size, every `every` frames if set, a non-finite output, and
    when the photometric error says the recursion lost track (see the module docstring)."""

    FIELDS = ("pending_reason", "frame_size", "since_keyframe", "baseline_error", "restart_had_evidence")

    def __init__(self, every: int | None, ratio: float, floor: float):
        if every is not None and every < 1:
            raise ValueError(f"keyframe_every must be >= 1, got {every}")
        self.every, self.ratio, self.floor = every, ratio, floor
        self.start("first frame")

    def start(self, reason: str) -> None:
        """Forget the stream: the next frame is a keyframe for `reason`."""
        self.pending_reason, self.frame_size, self.since_keyframe, self.baseline_error = reason, None, 0, None
        self.restart_had_evidence = True

    def reset(self) -> None:
        """The user reset the runner: the next frame is a keyframe, the baseline starts afresh."""
        self.pending_reason, self.baseline_error = "reset", None

    def reason_for(self, size: tuple[int, int]) -> str | None:
        if self.pending_reason:
            return self.pending_reason
        if self.frame_size != size:
            return "frame size changed"
        if self.every and self.since_keyframe >= self.every:
            return f"every {self.every} frames"
        return None

    def lost_track(self, error: float) -> bool:
        # No evidence: the disparity sends (almost) every match outside the image. Lost, unless the keyframe before
        # had none either (an untrained model, a blank scene): a re-seed would not do better.
        if not np.isfinite(error):
            return self.restart_had_evidence
        if self.baseline_error is None:
            return False
        return error > self.floor and error > self.ratio * self.baseline_error

    def stepped(self, error: float) -> None:
        """A step was kept: its error joins the running baseline."""
        self.baseline_error = error if self.baseline_error is None else 0.9 * self.baseline_error + 0.1 * error

    def restarted(self, error: float | None) -> None:
        """A keyframe (or a user's seed, error None) starts the count and the baseline afresh; a keyframe without
        evidence (error not finite) leaves no baseline, so the next step's own error starts it."""
        self.since_keyframe = 0
        self.baseline_error = error if error is not None and np.isfinite(error) else None
        self.restart_had_evidence = error is None or bool(np.isfinite(error))  # a user's seed: a keyframe may do better

    def done(self, size: tuple[int, int]) -> None:
        self.frame_size, self.since_keyframe, self.pending_reason = size, self.since_keyframe + 1, None

    def to_dict(self) -> dict:
        return {name: getattr(self, name) for name in self.FIELDS}

    def load(self, values: dict) -> None:
        for name in self.FIELDS:
            setattr(self, name, values.get(name, True) if name == "restart_had_evidence" else values[name])  # older snapshots lack it
        self.frame_size = tuple(self.frame_size) if self.frame_size else None


class GraphSessions:
    """The step graph of one K and the keyframe graph, on one provider, with their input and output
    names read from the manifest. On a GPU provider the state stays on the device between steps."""

    def __init__(self, bundle_dir: Path, manifest: Manifest, step_graph: str, settings: _providers.SessionSettings, files: dict | None = None):
        """files: graph name -> file of the precision variant to run (default: the graphs' own files)."""
        graphs = manifest.graphs
        files = files or {}
        self.settings = settings
        self.on_device = _providers.spec(settings.provider).device == "gpu"
        init = manifest.init_graph
        self.step_file = files.get(step_graph, graphs[step_graph].file)
        self.keyframe_file = files.get(init, graphs[init].file)
        self.step = _providers.create_session(bundle_dir / self.step_file, settings)
        self.keyframe = _providers.create_session(bundle_dir / self.keyframe_file, settings)
        for name, session in ((step_graph, self.step), (init, self.keyframe)):
            check_graph_ports(bundle_dir / MANIFEST, name, graphs[name], session)
        step_ports, key_ports = graphs[step_graph], graphs[init]
        if len(step_ports.inputs) != 3 or len(key_ports.inputs) != 2:
            raise BundleSchemaError(f"{bundle_dir / MANIFEST}: a step graph takes (left, right, previous disparity) and the "
                                    "keyframe graph (left, right)")
        # By name, not only by count: a state taken for the disparity (or the reverse) would run without an error.
        expected = OUTPUT_NAMES[manifest.schema_version]
        for name, ports in ((step_graph, step_ports), (init, key_ports)):
            names = tuple(p.name for p in ports.outputs)
            if names != expected:
                raise BundleSchemaError(f"{bundle_dir / MANIFEST}: graph {name!r} outputs {list(names)}; a schema "
                                        f"{manifest.schema_version} bundle's graphs output {list(expected)}")
        self.step_inputs = [p.name for p in step_ports.inputs]  # left, right, previous disparity
        self.step_outputs = [p.name for p in step_ports.outputs]  # shown disparity[, state]
        self.keyframe_inputs = [p.name for p in key_ports.inputs]

    def to_state(self, disparity: np.ndarray):
        """The recursion's state as the step graph takes it (an OrtValue on the device for GPU providers)."""
        return ort.OrtValue.ortvalue_from_numpy(disparity, "cuda", 0) if self.on_device else disparity

    def run_keyframe(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(disparity shown, the state on the host)."""
        return shown_and_state(self.keyframe.run(None, dict(zip(self.keyframe_inputs, (left, right)))))

    def run_step(self, left: np.ndarray, right: np.ndarray, state) -> tuple[np.ndarray, object]:
        """(disparity shown, on the host; the new state)."""
        if not self.on_device:
            return shown_and_state(self.step.run(None, dict(zip(self.step_inputs, (left, right, state)))))
        state = state if isinstance(state, ort.OrtValue) else self.to_state(state)
        binding = self.step.io_binding()
        binding.bind_cpu_input(self.step_inputs[0], left)
        binding.bind_cpu_input(self.step_inputs[1], right)
        binding.bind_ortvalue_input(self.step_inputs[2], state)
        if len(self.step_outputs) > 1:  # the shown disparity comes to the host, the state stays on the device
            binding.bind_output(self.step_outputs[0], "cpu")
        binding.bind_output(self.step_outputs[-1], "cuda", 0)
        self.step.run_with_iobinding(binding)
        outputs = binding.get_outputs()  # [state] or [disp on the host, state]
        return outputs[0].numpy(), outputs[-1]


class StreamRunner:
    """Runs a bundle frame after frame, owning the recursion's state.

    Made of a `GraphSessions` (the ONNX Runtime sessions), a `FrameGeometry` (frames in and out of
    the graphs' size) and a `KeyframePolicy` (when to re-seed); the runner holds the state and the
    stats. One runner serves one stream from one thread at a time: a second `step` while one is
    running raises RuntimeError instead of corrupting the state. Many runners in many threads are fine."""

    def __init__(self, bundle_dir, manifest: Manifest, providers=None, k: int | None = None, keyframe_every: int | None = None,
                 consistency_ratio: float = 2.0, consistency_floor: float = 6.0, threads: int = 0, fit: str = "pad",
                 precision: str | None = None):
        self.bundle_dir = Path(bundle_dir)
        self.manifest = manifest
        steps = manifest.step_graphs
        self.k = max(steps) if k is None else int(k)
        if self.k not in steps:
            raise ValueError(f"K={self.k} is not in this bundle (it has K = {', '.join(map(str, sorted(steps)))})")
        self.policy = KeyframePolicy(keyframe_every, consistency_ratio, consistency_floor)
        # ONNX Runtime's workers spin after each run by default, on the cores where the video reader
        # and writer threads then want to run: the settings stop them when a run returns.
        choice = choose_session(manifest, providers, threads, precision)
        self.session_settings = choice.settings
        self.sessions = GraphSessions(self.bundle_dir, manifest, steps[self.k], choice.settings, choice.files)
        self.geometry = FrameGeometry(manifest.graphs[steps[self.k]].inputs[0].shape, manifest.input.padding_multiple, fit)
        self.provider = self.session_settings.provider
        self.stats = RunnerStats(provider=self.provider, precision=choice.precision, fallback=choice.note, k=self.k,
                                 fit=fit)
        self._state = None  # previous disparity at graph resolution ([1,1,h,w] numpy, or an OrtValue on device)
        self._seed = None  # a user's initial disparity waiting for the next step
        self._busy = threading.Lock()

    @classmethod
    def open(cls, bundle_dir, providers=None, k: int | None = None, **options) -> "StreamRunner":
        """Verify the bundle and create the sessions (best available provider; largest K unless asked)."""
        return cls(bundle_dir, load_manifest(bundle_dir), providers=providers, k=k, **options)

    @property
    def keyframe_every(self) -> int | None:
        return self.policy.every

    # --- state -----------------------------------------------------------------------------
    def reset(self, initial_disparity: np.ndarray | None = None) -> None:
        """Forget the state. The next step runs the keyframe graph, or starts from initial_disparity
        (HxW px at the size of the frames you will pass) if given."""
        with self._exclusive("reset"):
            self._reset(initial_disparity)

    def new_stream(self) -> None:
        """Start another stream with the same sessions: state, keyframe policy and stats as a freshly
        opened runner's, so the stream's results are exactly those a new runner would give."""
        with self._exclusive("new_stream"):
            self._reset(None)
            self.policy.start("first frame")
            self.stats = RunnerStats(provider=self.provider, precision=self.stats.precision, fallback=self.stats.fallback, k=self.k,
                                     fit=self.geometry.fit)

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
            state = self._state.numpy() if isinstance(self._state, ort.OrtValue) else self._state
            counters = {**self.stats.counters(), **self.policy.to_dict(), "k": self.k, "fit": self.geometry.fit,
                        "precision": self.stats.precision}
            return {"state": np.zeros((0,), np.float32) if state is None else np.array(state, np.float32),
                    "counters": np.array(json.dumps(counters))}

    def restore(self, snapshot: dict) -> None:
        """Continue from a `snapshot` of a runner of the same bundle and K. A snapshot that is not one (a missing or
        malformed field, a state of another size or not finite) raises ValueError and leaves the runner as it was."""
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
        baseline = counters.get("baseline_error")
        if baseline is not None and (not isinstance(baseline, (int, float)) or not np.isfinite(baseline) or baseline < 0):
            raise ValueError(f"not a runner snapshot: baseline_error {baseline!r}")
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

    def _step(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        left_f, right_f = _check_frame(left, "left"), _check_frame(right, "right")
        if left_f.shape != right_f.shape:
            raise ValueError(f"left {left_f.shape[:2]} and right {right_f.shape[:2]} frames differ in size")
        if self.stats.frames == 0 and _is_grayscale(left_f) and GRAYSCALE_WARNING not in self.stats.warnings:
            self.stats.warnings.append(GRAYSCALE_WARNING)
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
            disparity, state = self.sessions.run_step(left_g, right_g, self._state)
            if not np.all(np.isfinite(disparity)):
                reason = "non-finite output"
            else:
                error = photometric_error(left_g, right_g, disparity)
                self.stats.last_photometric_error = error
                if self.policy.lost_track(error):
                    reason = "lost track"
                else:
                    self.policy.stepped(error)
                    self._state = state
        if reason is not None:
            disparity, state = self.sessions.run_keyframe(left_g, right_g)
            self._state = self.sessions.to_state(state)
            self.stats.keyframes += 1
            self.stats.keyframe_reasons[reason] += 1
            self.stats.keyframe_frames.append((self.stats.frames, reason))
            error = photometric_error(left_g, right_g, disparity)
            self.policy.restarted(error)
            self.stats.last_photometric_error = error
        self.policy.done((h, w))
        out = self.geometry.disparity_from_graph(disparity, placement, h, w)
        elapsed = (time.perf_counter() - started) * 1000
        self.stats.frames += 1
        self.stats.latency_ms.append(elapsed)
        self.stats.total_ms += elapsed
        return out


def _check_frame(frame, name: str) -> np.ndarray:
    if not isinstance(frame, np.ndarray):
        raise ValueError(f"{name} frame must be a numpy array, got {type(frame).__name__}")
    if frame.size == 0:
        raise ValueError(f"{name} frame is empty (shape {frame.shape})")
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(f"{name} frame must be HxWx3 RGB, got shape {frame.shape}")
    if frame.dtype == np.uint8:
        return frame
    if frame.dtype == np.float32:
        if not np.all(np.isfinite(frame)):
            raise ValueError(f"{name} frame contains non-finite values")
        brightest, darkest = float(frame.max()), float(frame.min())
        if 0 < brightest <= 1.0:  # a 0..1 image read as 0..255 is a black frame to the model
            raise ValueError(f"{name} frame is float32 with values up to {brightest:.3g}: frames are 0..255; "
                             "scale a 0..1 image by 255 first")
        if brightest > 255 or darkest < 0:
            raise ValueError(f"{name} frame is float32 with values from {darkest:.4g} to {brightest:.4g}: frames are 0..255; "
                             "clip or rescale it first")
        return frame
    raise ValueError(f"{name} frame must be uint8 or float32 (0..255), got {frame.dtype}")


def _resize(image: np.ndarray, h: int, w: int) -> np.ndarray:
    """Bilinear resize of HxWxC float32 with numpy only (the runtime does not depend on OpenCV)."""
    ih, iw = image.shape[:2]
    ys = np.clip((np.arange(h) + 0.5) * ih / h - 0.5, 0, ih - 1)
    xs = np.clip((np.arange(w) + 0.5) * iw / w - 0.5, 0, iw - 1)
    y0, x0 = np.floor(ys).astype(int), np.floor(xs).astype(int)
    y1, x1 = np.minimum(y0 + 1, ih - 1), np.minimum(x0 + 1, iw - 1)
    wy, wx = (ys - y0)[:, None, None], (xs - x0)[None, :, None]
    top = image[y0][:, x0] * (1 - wx) + image[y0][:, x1] * wx
    bottom = image[y1][:, x0] * (1 - wx) + image[y1][:, x1] * wx
    return (top * (1 - wy) + bottom * wy).astype(np.float32)


GRAYSCALE_WARNING = ("grayscale frames (the three colour channels are equal): the model was trained on colour "
                     "and is less accurate on grey images")


def _is_grayscale(frame: np.ndarray) -> bool:
    sample = frame[::4, ::4]
    return bool(np.array_equal(sample[..., 0], sample[..., 1]) and np.array_equal(sample[..., 1], sample[..., 2]))


MIN_INSIDE = 0.25  # the share of pixels whose match lies inside the image below which a disparity is not judged


def photometric_error(left: np.ndarray, right: np.ndarray, disparity: np.ndarray) -> float:
    """Mean |left - right warped by disparity| (8-bit levels) over pixels whose match is inside; infinite when under
    MIN_INSIDE of them are (a disparity out of the frame's range).

    Evaluated on every second row and column: a quarter of the cost, the same signal."""
    l, r, d = left[0, :, ::2, ::2], right[0, :, ::2], disparity[0, 0, ::2, ::2]
    w = right.shape[-1]
    h = d.shape[0]
    position = np.arange(0, w, 2, dtype=np.float32)[None, :] - d
    x0 = np.floor(position)
    frac = position - x0
    inside = (x0 >= 0) & (x0 + 1 <= w - 1)
    if inside.mean() < MIN_INSIDE:  # too few matches to judge by: no evidence, which the policy treats as lost track
        return float("inf")
    x0 = np.clip(x0, 0, w - 2).astype(np.intp)
    # Flat indices into each channel's plane of the rows read: one take per neighbour (half the time of
    # indexing by rows and columns).
    flat = x0 + (np.arange(h, dtype=np.intp) * w)[:, None]
    planes = r.reshape(r.shape[0], -1)
    warped = planes.take(flat, axis=1) * (1 - frac) + planes.take(flat + 1, axis=1) * frac
    return float(np.abs(l - warped).mean(axis=0)[inside].mean())
