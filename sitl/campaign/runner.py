"""Flying a campaign's flights: one :class:`FlightRunner` per worker process, and the two
executors that hand flights to workers (a local process pool, Ray actors). Each executor
yields ``(spec, result)`` as flights finish."""

from __future__ import annotations

import multiprocessing
import multiprocessing.util
import os
import signal
import socket
import traceback
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

from sitl.campaign.grid import GridFlight
from sitl.children import watch_parent
from sitl.config import ConfigError, one_line
from sitl.flightspec import FlightSpec, flight_spec
from sitl.flightspec import start_node as start_node_for
from sitl.gap8 import NodeFailed, NodeProcess

#: How long to wait for a Ray cluster's address to answer (s).
RAY_CONNECT_TIMEOUT_S = 5.0


@dataclass
class FlightResult:
    """What a worker reports for one flight (``status``: ok, crashed or failed)."""

    status: str
    log_bytes: int | None = None
    summary: dict | None = None
    error: str | None = None
    traceback: str | None = None


@dataclass(frozen=True)
class RunnerSettings:
    """What every flight of a campaign shares: where logs go (an absolute path), the
    campaign's name, the flight length (s, None: the scenario's), int8, and every how many
    camera frames the log keeps one (None: the scenario's)."""

    out_dir: str
    campaign: str
    duration_s: float | None
    int8: bool
    camera_every: int | None = None


class FlightRunner:
    """Flies campaign flights one after the other in one process, with one perception
    node kept alive across them (started now if ``start_node``, else when first needed)."""

    def __init__(self, settings: RunnerSettings, start_node: bool) -> None:
        self.settings = settings
        self._node: NodeProcess | None = start_node_for() if start_node else None

    def fly(self, spec: GridFlight) -> FlightResult:
        """Fly ``spec``; any error is the flight's result, never raised."""
        from sitl.world import (
            World,  # the flight stack: workers load it, the driver never
        )

        settings = self.settings
        log_path = Path(settings.out_dir) / spec.log_name
        perception = None
        try:
            flight = flight_spec(spec.scenario_config(settings.duration_s, settings.camera_every),
                                 spec.model, int8=settings.int8,
                                 metadata={"campaign": settings.campaign, "flight": spec.flight})
            perception = flight.node_config
            world = World(flight, log_path,
                          node=None if perception is None else self._live_node(flight))
            summary = world.run()
        except Exception as exc:  # noqa: BLE001 - one flight's error must not stop a campaign
            if perception is not None:
                self._drop_node()
            if isinstance(exc, NodeFailed):
                return FlightResult("failed", error=f"perception node: {exc}")
            # An unwritable log is the user's to fix; anything else is a bug: keep its trace.
            return FlightResult("failed", error=one_line(exc), traceback=None if isinstance(
                exc, OSError) else traceback.format_exc())
        result = FlightResult("crashed" if summary.crashed else "ok",
                              log_bytes=log_path.stat().st_size, summary=asdict(summary))
        if summary.perception_failure:
            # The flight degraded to its failsafe: not a measurement of the model.
            self._drop_node()
            result.status = "failed"
            result.error = f"perception node stopped: {summary.perception_failure}"
        return result

    @property
    def node(self) -> NodeProcess | None:
        """The perception node kept for the next flight (None: none running now)."""
        return self._node

    def close(self) -> None:
        self._drop_node()

    def _live_node(self, flight: FlightSpec) -> NodeProcess:
        if self._node is None or not self._node.alive:
            self._drop_node()
            self._node = start_node_for(flight)
        return self._node

    def _drop_node(self) -> None:
        """End the node (it may hold a half-answered flight); the next flight starts another.
        Waited for, so that no node outlives its worker."""
        if self._node is not None:
            self._node.close(wait=True)
            self._node = None


_worker_runner: FlightRunner | None = None


def _start_worker(settings: RunnerSettings, start_node: bool, driver_pid: int) -> None:
    global _worker_runner
    # Ctrl-C belongs to the driver; a worker (and its node, which inherits this) finishes
    # the flight it is flying and is then shut down. If the driver dies (SIGKILL), nothing
    # tells the worker: it would wait on its queue for ever, and the fork server with it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    watch_parent(driver_pid)
    _worker_runner = FlightRunner(settings, start_node)
    # Pool workers leave through os._exit: atexit never runs, multiprocessing's finalizers do.
    multiprocessing.util.Finalize(_worker_runner, _worker_runner.close, exitpriority=10)


def _fly_in_worker(spec: GridFlight) -> FlightResult:
    return _worker_runner.fly(spec)


def _pool_context() -> multiprocessing.context.BaseContext:
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    # The fork server imports the world once; every worker is a cheap fork of it.
    context.set_forkserver_preload(["sitl.world", __name__])
    return context


def _pool_result(future) -> FlightResult:
    try:
        return future.result()
    except Exception as exc:  # noqa: BLE001 - a dead worker fails its flights only
        return FlightResult("failed", error=f"worker process: {one_line(exc)}")


def local_results(specs: list[GridFlight], settings: RunnerSettings, workers: int,
                  start_node: bool) -> Iterator[tuple[GridFlight, FlightResult]]:
    """Fly ``specs`` on a pool of ``workers`` processes of this machine."""
    pool = ProcessPoolExecutor(workers, mp_context=_pool_context(), initializer=_start_worker,
                               initargs=(settings, start_node, os.getpid()))
    try:
        futures = {pool.submit(_fly_in_worker, spec): spec for spec in specs}
        waiting = set(futures)
        try:
            for future in as_completed(futures):
                waiting.discard(future)
                yield futures[future], _pool_result(future)
        except KeyboardInterrupt:
            # The flights already handed to a worker still finish: keep their results.
            started = [f for f in waiting if not f.cancel()]
            for future in as_completed(started):
                yield futures[future], _pool_result(future)
            raise
    finally:
        # Interrupted: drop the queued flights, let the running ones close their logs.
        pool.shutdown(wait=True, cancel_futures=True)


def _check_reachable(address: str) -> None:
    """ConfigError unless ``host:port`` (or ``ray://host:port``) accepts a TCP connection:
    Ray itself retries an unreachable cluster for ever."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        return   # "auto" and the like: Ray resolves them
    try:
        socket.create_connection((host, int(port)), timeout=RAY_CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        raise ConfigError(f"--address {address}: cannot reach the Ray cluster "
                          f"({exc.strerror or exc})") from None


def ray_results(specs: list[GridFlight], settings: RunnerSettings, workers: int | None,
                start_node: bool, address: str | None
                ) -> Iterator[tuple[GridFlight, FlightResult]]:
    """Fly ``specs`` on Ray actors (one per worker; default: one per CPU of the cluster),
    connecting to ``address`` or starting a local Ray unless Ray is initialised already."""
    try:
        import ray
    except ImportError:
        raise ConfigError("--executor ray needs Ray: pip install 'statefly[ray]'") from None
    started = not ray.is_initialized()
    if started:
        if address is not None:
            _check_reachable(address)
        try:
            ray.init(address=address, logging_level="WARNING", log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise ConfigError(f"ray: cannot connect to {address or 'a local instance'}: "
                              f"{one_line(exc)}") from None
    # Ray's default actor needs a free CPU to be placed and holds none while it lives, so
    # every actor starts even with more workers than CPUs (one holding a CPU would wait
    # for one forever, and so would the flight given to it); SPREAD uses every node.
    remote_runner = ray.remote(FlightRunner).options(scheduling_strategy="SPREAD")
    actors: list = []
    try:
        count = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        actors = [remote_runner.remote(settings, start_node) for _ in range(min(count, len(specs)))]
        idle, queue, in_flight = list(actors), list(specs), {}
        while queue or in_flight:
            while idle and queue:
                actor = idle.pop()
                spec = queue.pop(0)
                in_flight[actor.fly.remote(spec)] = (spec, actor)
            [done], _ = ray.wait(list(in_flight), num_returns=1)
            spec, actor = in_flight.pop(done)
            try:
                result = ray.get(done)
                idle.append(actor)
            except ray.exceptions.RayError as exc:
                # The actor (or its process) died: a fresh one takes its place.
                result = FlightResult("failed", error=f"ray worker: {one_line(exc)}")
                actors.remove(actor)
                actor = remote_runner.remote(settings, start_node)
                actors.append(actor)
                idle.append(actor)
            yield spec, result
        ray.get([actor.close.remote() for actor in actors])
    finally:
        for actor in actors:
            ray.kill(actor)
        if started:
            ray.shutdown()
