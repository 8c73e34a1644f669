"""The node's loop: the subscriptions (a StereoSource) through recsm-run's reader (newest pair) into the runner, the
results to the publishers and, with --foxglove, the live view (Sinks), until SIGINT or SIGTERM.

rclpy's executor spins on a thread of its own (the subscriptions' callbacks pair the images there); the main thread
steps the runner and publishes, and it alone handles the signals (rclpy's own handlers are off): a stop ends the loop
after the frame in flight is published whole, then the node is destroyed and rclpy shut down, exit 0.
"""

from __future__ import annotations

import threading
from contextlib import ExitStack
from dataclasses import dataclass
from typing import Callable

import numpy as np

from recsm_export.camera.rig import StereoCalibration
from recsm_export.errors import RunError
from recsm_export.runtime import StreamRunner
from recsm_export.stream.job import open_runner
from recsm_export.stream.reader import END, FrameReader
from recsm_export.stream.signals import StopOnSignal
from recsm_export.stream.sinks import FrameResult

from .continuity import StreamContinuity
from .options import NodeOptions
from .status import NodeStatus

NODE_NAME = "recsm_stereo"


@dataclass(frozen=True)
class LiveReading:
    """What recsm-run's FrameReader asks of a run: a live source's reader keeps one frame, the newest."""

    max_frames: int | None = None
    calibration: StereoCalibration | None = None  # image_rect is rectified: nothing to remap
    queue_size: int = 1


class Once:
    """A log that says each message once (a missing camera info is said once, not once per frame)."""

    def __init__(self, log: Callable[[str], None]):
        self.log, self.said = log, set()

    def __call__(self, message: str) -> None:
        if message not in self.said:
            self.said.add(message)
            self.log(message)


def subscription_qos(options: NodeOptions):
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

    if options.qos == "reliable":
        return QoSProfile(depth=options.queue_size, reliability=ReliabilityPolicy.RELIABLE)
    return qos_profile_sensor_data


def run_node(options: NodeOptions, foxglove=None, ros_args: list[str] | None = None) -> int:
    """Run until SIGINT/SIGTERM. foxglove: stream.foxglove_sink.FoxgloveOptions, or None. RunError: cannot start."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.qos import QoSProfile
    from rclpy.signals import SignalHandlerOptions

    from .parameters import NodeParameters, ParameterError
    from .publishers import TOPICS, Ros2Publishers
    from .subscription import Ros2StereoSource

    rclpy.init(args=["recsm-ros2", *(ros_args or [])], signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(NODE_NAME)
    log = node.get_logger()
    sinks, executor, spinner = [], None, None
    stack = ExitStack()  # the subscriptions, closed before the node goes
    try:
        try:
            parameters = NodeParameters(node, options)
        except ParameterError as error:
            raise RunError(str(error)) from None
        options = parameters.options
        if not options.bundle:
            raise RunError("no bundle: give it as recsm-ros2 BUNDLE or the parameter bundle (--ros-args -p bundle:=DIR)")
        runner = open_runner(options.bundle, options.runner)
        stats = runner.stats
        log.info(f"bundle {options.bundle}: {stats.provider} ({stats.precision}), K={runner.k}, fit {options.runner.fit}, "
                 f"threads {options.runner.threads or 'default'}, confidence {'yes' if runner.has_confidence else 'no'}"
                 + (f"; {stats.fallback}" if stats.fallback else ""))
        say = Once(log.info)
        if options.min_confidence > 0 and not runner.has_confidence:
            say(f"min_confidence {options.min_confidence:g} needs a bundle with a confidence output; {options.bundle} has "
                "none: every pixel is kept")
        source = stack.enter_context(Ros2StereoSource(node, options, subscription_qos(options), say))  # subscribed
        sinks.append(Ros2Publishers(node, QoSProfile(depth=5), runner.has_confidence, options.points))
        if foxglove is not None:
            from recsm_export.extras import MissingExtraError
            from recsm_export.stream.foxglove_sink import FoxgloveSink

            try:
                viewer = FoxgloveSink(foxglove)
            except MissingExtraError as error:
                raise RunError(str(error)) from None
            sinks.append(viewer)
            log.info(f"Foxglove live view on {viewer.url}")
        log.info(f"subscribed to {', '.join(source.topics + source.info_topics)} ({options.qos} QoS, "
                 f"{'exact stamps' if options.slop == 0 else f'slop {options.slop:g} s'}); publishing "
                 f"{', '.join(TOPICS[name] for name in sinks[0].publishers)}")
        executor = SingleThreadedExecutor()
        executor.add_node(node)

        def spin() -> None:
            try:
                executor.spin()
            except ExternalShutdownException:
                pass

        spinner = threading.Thread(target=spin, name="executor", daemon=True)
        spinner.start()
        summary = _loop(node, runner, source, sinks, parameters, log)
        log.info("stopped: " + NodeStatus.line(summary))
        return 0
    finally:
        for sink in sinks:
            try:
                sink.close()
            except Exception as error:  # the others still close
                log.warning(f"closing {type(sink).__name__}: {error}")
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if spinner is not None:
            spinner.join(1.0)
        stack.close()
        node.destroy_node()
        rclpy.try_shutdown()


def _loop(node, runner: StreamRunner, source, sinks, parameters, log) -> dict:
    options = parameters.options
    reader = FrameReader(source, LiveReading(), 0)
    continuity, status, failed = StreamContinuity(), NodeStatus(), 0
    clock = node.get_clock()
    reader.start()
    try:
        with StopOnSignal() as stop:
            while stop.signal is None:
                try:
                    record = reader.frames.get(timeout=0.2)
                except Exception:  # queue.Empty: look at the signal again
                    continue
                if record is END:
                    break
                changed = parameters.pending()
                if changed is not None:
                    options = changed
                    runner.policy.every = options.runner.keyframe_every
                    source.set_live(options)
                    log.info(f"parameters now: min_confidence {options.min_confidence:g}, keyframe_every "
                             f"{options.runner.keyframe_every or 'when needed'}, slop {options.slop:g} s, max_stamp_gap {options.max_stamp_gap:g} s, "
                             f"status_every {options.status_every}")
                reason = continuity.check(record, source.stamps)
                if reason is not None:
                    runner.reset()
                    log.info(f"state reset: {reason}")
                try:
                    disparity = runner.step(record.left, record.right)
                except ValueError as error:  # a frame this bundle cannot take (larger than its fixed size)
                    failed += 1
                    source.say(f"frame {record.left.shape[1]}x{record.left.shape[0]} dropped: {error}")
                    continue
                confidence = runner.confidence
                if options.min_confidence > 0 and confidence is not None:
                    disparity = np.where(confidence >= options.min_confidence, disparity, np.float32(np.nan))
                frame = FrameResult(record.index, record.left, disparity, confidence, record.stamp, record.calibration)
                for sink in sinks:
                    sink.write(frame)
                status.published(record, clock.now().nanoseconds)
                if options.status_every and status.out % options.status_every == 0:
                    log.info(NodeStatus.line(status.summary(source.counts(), reader.dropped + failed, runner.stats.keyframes)))
    finally:
        reader.stopping.set()
        source.close()
        reader.join(1.0)
    if reader.error is not None:
        raise RunError(f"reading the subscriptions: {reader.error}")
    return status.summary(source.counts(), reader.dropped + failed, runner.stats.keyframes)
