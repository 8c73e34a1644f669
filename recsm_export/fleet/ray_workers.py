"""The Ray side of a many-stream job: Ray started locally on 127.0.0.1 (or joined at an address)
and `StreamWorker` actors, each holding its own sessions. Ray is imported here only, so the rest
of the toolkit works without the `[ray]` extra."""

from __future__ import annotations

import dataclasses
import os
import socket
import time
from pathlib import Path

from recsm_export.extras import MissingExtraError, require_extra
from recsm_export.errors import RunError


def check_ray(address: str | None) -> None:
    """RunError naming what is missing: the `ray` extra, or a Ray head at `address` (None: a local Ray)."""
    try:
        require_extra("ray", "many streams (--videos)")
    except MissingExtraError as error:
        raise RunError(str(error)) from error
    if address is not None:
        check_ray_address(address)


def check_ray_address(address: str, timeout_s: float = 5.0) -> None:
    """RunError unless `address` is HOST:PORT (or ray://HOST:PORT, or 'auto') and something answers there:
    ray.init would wait for ever on an address nobody listens at."""
    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise RunError(f"--ray-address {address!r}: expected HOST:PORT of a Ray head (or ray://HOST:PORT, or auto)")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as error:
        raise RunError(f"--ray-address {address}: nothing answers there within {timeout_s:g} s ({error.strerror or error}); "
                       "start the head with 'ray start --head' or check the address") from error


class RayWorkers:
    """Start (or join) Ray and make stream workers, one Ray actor each."""

    def __init__(self, request):  # a many_streams.ManyStreamsRequest
        if request.ray_address is None:
            # Ray swaps 127.0.0.1 for a routable address unless it runs as a single-machine "cluster";
            # that switch is read from the environment when Ray is imported (and kept in ray_constants).
            os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
        import ray  # the extra checked by run_many (check_ray)
        from ray._private import ray_constants

        if request.ray_address is None:
            ray_constants.ENABLE_RAY_CLUSTER = False  # when Ray was imported before the environment said so
        from .worker import StreamWorker

        self.ray = ray
        if request.ray_address is None:
            cores = os.cpu_count() or 1
            ray.init(num_cpus=max(cores, request.workers), include_dashboard=False, _node_ip_address="127.0.0.1",
                     log_to_driver=False, configure_logging=False)
            threads = request.threads or max(1, cores // request.workers)
        else:
            ray.init(address=request.ray_address, log_to_driver=False, configure_logging=False)
            threads = request.threads
        self.address = ray.get_runtime_context().gcs_address
        if request.ray_address is None and not self.address.startswith("127.0.0.1:"):
            ray.shutdown()
            raise RuntimeError(f"the local Ray came up on {self.address}, not on 127.0.0.1; start it yourself "
                               "(ray start --head --node-ip-address 127.0.0.1) and pass --ray-address")
        self.actor_class = ray.remote(num_cpus=1, max_concurrency=2, max_restarts=0)(StreamWorker)
        self.runner_options = dataclasses.replace(request.runner, threads=threads)
        self.output_options, self.max_frames = request.outputs, request.max_frames
        self.bundle = str(Path(request.bundle).absolute())

    def start(self, stop, timeout_s: float = 300.0):
        """(actor, pid) of a ready worker (its sessions are created before it takes a stream), or
        (None, None) when `stop` was signalled while waiting. RuntimeError if it cannot start."""
        actor = self.actor_class.remote(self.bundle, self.runner_options, self.output_options, self.max_frames)
        ready_ref, deadline = actor.pid.remote(), time.monotonic() + timeout_s
        while stop.signal is None:
            ready, _ = self.ray.wait([ready_ref], timeout=0.5)
            if ready:
                try:
                    return actor, self.ray.get(ready_ref)
                except self.ray.exceptions.RayError as error:  # e.g. the bundle or a provider missing on that machine
                    raise RuntimeError(f"a worker could not start: {error}") from error
            if time.monotonic() > deadline:
                self.ray.kill(actor)
                raise RuntimeError(f"a worker did not start within {timeout_s:.0f} s: does the cluster have a free CPU "
                                   "for each of the --workers?")
        self.ray.kill(actor)
        return None, None

    def shutdown(self) -> None:
        self.ray.shutdown()
