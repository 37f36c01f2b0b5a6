"""``sitl campaign``: the paper's in-field experiment, flown as many SITL flights.

The grid (docs/reference.md §1): scenarios × models × subjects × flights, by default stand, kneel ×
stateful, stateless × subjects 1, 2, 3 × 5 flights = 60 flights of the built-in ``stand``
and ``kneel`` scenarios (20 s each: take-off, hover, ~16 s of following). ``oracle`` as a
model flies the truth-fed GAP8 instead of a CNN (a baseline, and what runs without torch).

Seeds. Flight ``k`` (0-based) of subject ``i`` in scenario ``s`` flies with seed
``SCENARIO_CODES[s] * 1_000_000 + i * 1_000 + k`` (stand = 1, kneel = 2), e.g. kneel,
subject 3, flight 4 → 2003004. The model is not part of the seed, so the flights of one
pair (same scenario, subject and flight index) see the same sensor noise, link faults and
subject, whatever the model; ``flightlog compare`` pairs them by subject and seed. The seed
is the world's run seed (every component spawns its generator from it) and the node's
latency-jitter seed. ``--first-flight K`` numbers the flights from K, so a campaign from
100 flies seeds that no default campaign (flights 0-4) has flown: fresh flights.

Files in ``DIR``:

- one MCAP per flight, ``{scenario}_{model}_subject{i}_flight{k}_s{seed}.mcap`` (a model
  given as a path is named by its stem); its ``statefly`` metadata adds ``campaign`` (the
  campaign's name: DIR's name when the campaign started) and ``flight`` (``k``);
- ``campaign.json``, the manifest, rewritten atomically after every flight: the grid, the
  last command, the seed rule, and per flight its ``status`` (``pending``, ``ok``,
  ``crashed``: flown, the drone tipped over; ``failed``: no valid flight, with ``error``),
  ``seed``, ``log`` (relative to DIR), ``log_bytes`` and ``summary`` (the flight's
  :class:`sitl.world.FlightSummary` as a dict).

Resuming: the same command again skips every flight whose manifest entry is ``ok`` or
``crashed`` and whose log is there with the recorded size (a lockstep flight is
deterministic: flying it again would write the same log); failed, pending and interrupted
flights are flown again. A different grid in the same DIR is an error. Ctrl-C: the
flights already handed to a worker finish and are recorded, then the command stops.

Executors. ``local``: a process pool (forkserver workers, so the pool never forks a
threaded parent); ``ray``: a pool of Ray actors, on the cluster at ``address`` or a local
instance. Either way one :class:`FlightRunner` per worker flies its flights one after the
other and keeps one ``perception node --lockstep`` process alive across them (the node
caches each model it loaded, so one node serves every model); a flight whose node failed
gets a fresh node for the next one. On a Ray cluster DIR must be on storage that every
node and the driver see. A flight that raises is recorded as failed and the others go on;
a worker process that dies fails the flights it was given (rerun to retry them).
"""

from __future__ import annotations

import json
import math
import multiprocessing
import multiprocessing.util
import os
import signal
import socket
import statistics
import time
import traceback
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from tqdm import tqdm

from perception.channel import NodeConfig
from sitl.children import watch_parent
from sitl.config import ConfigError
from sitl.gap8 import NAMED_MODELS, ORACLE, NodeFailed, NodeProcess, model_label
from sitl.scenario import Scenario, load_scenario
from sitl.scene.subject import BUILTIN_SUBJECT_IDS

#: The campaign's scenarios and their digit in the seed (append only: seeds must not move).
SCENARIO_CODES = {"stand": 1, "kneel": 2}
#: The flight index fills the seed's last three digits.
MAX_FLIGHTS = 1000
EXECUTORS = ("local", "ray")
MANIFEST_NAME = "campaign.json"
MANIFEST_FORMAT = "statefly-campaign/1"
SEED_RULE = ("seed = SCENARIO_CODES[scenario] * 1000000 + subject_id * 1000 + flight; "
             f"SCENARIO_CODES = {SCENARIO_CODES}; the model is not part of it")
#: Statuses of a flight that is done (skipped on a rerun).
DONE = ("ok", "crashed")
OUTPUTS = ("x", "y", "z", "phi")
#: How long to wait for a Ray cluster's address to answer (s).
RAY_CONNECT_TIMEOUT_S = 5.0


def flight_seed(scenario: str, subject_id: int, flight: int) -> int:
    """The run seed of flight ``flight`` of ``subject_id`` in ``scenario`` (module docstring)."""
    return SCENARIO_CODES[scenario] * 1_000_000 + subject_id * 1_000 + flight


@dataclass(frozen=True)
class FlightSpec:
    """One flight of the grid; ``flight`` is its index within (scenario, model, subject)."""

    scenario: str
    model: str
    subject_id: int
    flight: int

    @property
    def seed(self) -> int:
        return flight_seed(self.scenario, self.subject_id, self.flight)

    @property
    def name(self) -> str:
        return (f"{self.scenario}_{model_label(self.model)}_subject{self.subject_id}"
                f"_flight{self.flight}_s{self.seed}")

    @property
    def log_name(self) -> str:
        return f"{self.name}.mcap"

    def scenario_config(self, duration_s: float | None) -> Scenario:
        """The built-in scenario with this flight's seed and subject (and duration, s)."""
        scenario = load_scenario(self.scenario)
        scenario = replace(scenario, seed=self.seed,
                           subject=replace(scenario.subject, id=self.subject_id))
        return scenario if duration_s is None else replace(scenario, duration_s=duration_s)


def _check_unique(option: str, values: tuple) -> None:
    if not values:
        raise ConfigError(f"{option}: give at least one value")
    seen = set()
    for value in values:
        if value in seen:
            raise ConfigError(f"{option}: {value} is given twice")
        seen.add(value)


@dataclass(frozen=True)
class CampaignGrid:
    """What a campaign flies. ``duration_s``: simulated seconds per flight (None: the
    scenario's own); ``int8``: the CNNs quantised to 8 bits. Bad values → ConfigError
    naming the ``sitl campaign`` option."""

    scenarios: tuple[str, ...] = ("stand", "kneel")
    models: tuple[str, ...] = ("stateful", "stateless")
    subject_ids: tuple[int, ...] = (1, 2, 3)
    flights: int = 5
    duration_s: float | None = None
    int8: bool = True
    #: Index of the first flight (its seed's last digits): a campaign from 100 flies
    #: seeds no default campaign uses (fresh flights for an acceptance check).
    first_flight: int = 0

    def __post_init__(self) -> None:
        _check_unique("--subjects", self.scenarios)
        _check_unique("--models", self.models)
        _check_unique("--subject-ids", self.subject_ids)
        for scenario in self.scenarios:
            if scenario not in SCENARIO_CODES:
                raise ConfigError(f"--subjects: unknown scenario {scenario!r}; choose from "
                                  f"{', '.join(SCENARIO_CODES)}")
        for subject_id in self.subject_ids:
            if subject_id not in BUILTIN_SUBJECT_IDS:
                raise ConfigError(f"--subject-ids: unknown subject {subject_id}; built-in ids "
                                  f"are {', '.join(map(str, BUILTIN_SUBJECT_IDS))}")
        for model in self.models:
            if model not in NAMED_MODELS and not Path(model).exists():
                raise ConfigError(f"--models: {model}: no such model name "
                                  f"({', '.join(NAMED_MODELS)}), run directory or model file")
        labels = [model_label(m) for m in self.models]
        if len(set(labels)) != len(labels):
            raise ConfigError(f"--models: two models share a file name ({', '.join(labels)})")
        if not 1 <= self.flights <= MAX_FLIGHTS:
            raise ConfigError(f"--flights must be in 1..{MAX_FLIGHTS}, got {self.flights}")
        if not 0 <= self.first_flight <= MAX_FLIGHTS - self.flights:
            raise ConfigError(f"--first-flight must be in 0..{MAX_FLIGHTS - self.flights} "
                              f"with --flights {self.flights}, got {self.first_flight}")
        if self.duration_s is not None and not self.duration_s > 0:
            raise ConfigError(f"--duration must be positive, got {self.duration_s}")

    @property
    def cnn_models(self) -> tuple[str, ...]:
        return tuple(m for m in self.models if m != ORACLE)

    def specs(self) -> list[FlightSpec]:
        """Every flight, the models of a pair next to each other."""
        return [FlightSpec(s, m, i, k) for s in self.scenarios for i in self.subject_ids
                for k in range(self.first_flight, self.first_flight + self.flights)
                for m in self.models]

    def to_dict(self) -> dict:
        """The grid as JSON values (lists, not tuples)."""
        return json.loads(json.dumps(asdict(self)))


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
    campaign's name, the flight length (s, None: the scenario's) and int8."""

    out_dir: str
    campaign: str
    duration_s: float | None
    int8: bool


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


class FlightRunner:
    """Flies campaign flights one after the other in one process, with one perception
    node kept alive across them (started now if ``start_node``, else when first needed)."""

    def __init__(self, settings: RunnerSettings, start_node: bool) -> None:
        self.settings = settings
        self._node: NodeProcess | None = NodeProcess() if start_node else None

    def fly(self, spec: FlightSpec) -> FlightResult:
        """Fly ``spec``; any error is the flight's result, never raised."""
        from sitl.world import (
            World,  # the flight stack: workers load it, the driver never
        )

        settings = self.settings
        log_path = Path(settings.out_dir) / spec.log_name
        perception = None if spec.model == ORACLE else NodeConfig(
            model=spec.model, int8=settings.int8, seed=spec.seed)
        try:
            world = World(spec.scenario_config(settings.duration_s), log_path,
                          metadata={"campaign": settings.campaign, "flight": spec.flight},
                          perception=perception,
                          node=None if perception is None else self._live_node())
            summary = world.run()
        except Exception as exc:  # noqa: BLE001 - one flight's error must not stop a campaign
            if perception is not None:
                self._drop_node()
            if isinstance(exc, NodeFailed):
                return FlightResult("failed", error=f"perception node: {exc}")
            # An unwritable log is the user's to fix; anything else is a bug: keep its trace.
            return FlightResult("failed", error=_one_line(exc), traceback=None if isinstance(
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

    def _live_node(self) -> NodeProcess:
        if self._node is None or not self._node.alive:
            self._drop_node()
            self._node = NodeProcess()
        return self._node

    def _drop_node(self) -> None:
        """End the node (it may hold a half-answered flight); the next flight starts another.
        Waited for, so that no node outlives its worker."""
        if self._node is not None:
            self._node.close(wait=True)
            self._node = None


# -- executors: each yields (spec, result) as flights finish ------------------------------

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


def _fly_in_worker(spec: FlightSpec) -> FlightResult:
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
        return FlightResult("failed", error=f"worker process: {_one_line(exc)}")


def local_results(specs: list[FlightSpec], settings: RunnerSettings, workers: int,
                  start_node: bool) -> Iterator[tuple[FlightSpec, FlightResult]]:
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


def ray_results(specs: list[FlightSpec], settings: RunnerSettings, workers: int | None,
                start_node: bool, address: str | None
                ) -> Iterator[tuple[FlightSpec, FlightResult]]:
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
                              f"{_one_line(exc)}") from None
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
                result = FlightResult("failed", error=f"ray worker: {_one_line(exc)}")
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


# -- the manifest ---------------------------------------------------------------------------

def _pending_entry(spec: FlightSpec) -> dict:
    return {"name": spec.name, "scenario": spec.scenario, "model": spec.model,
            "subject_id": spec.subject_id, "flight": spec.flight, "seed": spec.seed,
            "log": spec.log_name, "status": "pending", "log_bytes": None, "summary": None,
            "error": None}


class Manifest:
    """``DIR/campaign.json`` (module docstring); the entries follow the grid's order."""

    def __init__(self, out_dir: Path, campaign: str, grid: CampaignGrid, command: str,
                 entries: dict[str, dict]) -> None:
        self.path = out_dir / MANIFEST_NAME
        self.out_dir = out_dir
        self.campaign = campaign
        self.grid = grid
        self.command = command
        self.entries = {spec.name: entries.get(spec.name) or _pending_entry(spec)
                        for spec in grid.specs()}

    @classmethod
    def open(cls, out_dir: Path, grid: CampaignGrid, command: str) -> Manifest:
        """The campaign in ``out_dir`` (new if it holds none); ConfigError if it holds a
        campaign of another grid or an unreadable manifest."""
        path = out_dir / MANIFEST_NAME
        if not path.exists():
            return cls(out_dir, out_dir.resolve().name, grid, command, {})
        try:
            data = json.loads(path.read_text())
            if data.get("format") != MANIFEST_FORMAT:
                raise ValueError(f"format {data.get('format')!r}, expected {MANIFEST_FORMAT!r}")
            theirs, entries = data["grid"], {e["name"]: e for e in data["flights"]}
            campaign = data["campaign"]
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            raise ConfigError(f"{path}: not a campaign manifest ({_one_line(exc)})") from None
        ours = grid.to_dict()
        if theirs != ours:
            changed = ", ".join(f"{k} {theirs.get(k)!r} there, {ours[k]!r} here"
                                for k in ours if theirs.get(k) != ours[k])
            raise ConfigError(f"{out_dir} holds another campaign ({changed}): use another "
                              f"--out, or that campaign's options to resume it")
        return cls(out_dir, campaign, grid, command, entries)

    def is_done(self, spec: FlightSpec) -> bool:
        """Flown (ok or crashed) and its log is there, whole."""
        entry = self.entries[spec.name]
        log = self.out_dir / entry["log"]
        return (entry["status"] in DONE and log.is_file()
                and log.stat().st_size == entry["log_bytes"])

    def record(self, spec: FlightSpec, result: FlightResult) -> None:
        entry = self.entries[spec.name]
        entry.update(status=result.status, log_bytes=result.log_bytes, summary=result.summary,
                     error=result.error)
        entry.pop("traceback", None)
        if result.traceback:
            entry["traceback"] = result.traceback
        if result.status in DONE and not self.is_done(spec):
            # The worker wrote it somewhere this process does not see (a Ray node's disk).
            entry.update(status="failed", error=f"log {self.out_dir / entry['log']} not found "
                         "by the driver: on a cluster, --out must be on shared storage")

    def save(self) -> None:
        """Write the manifest atomically (a reader never sees half of it)."""
        data = {"format": MANIFEST_FORMAT, "campaign": self.campaign, "grid": self.grid.to_dict(),
                "seed_rule": SEED_RULE, "command": self.command,
                "flights": list(self.entries.values())}
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(data, indent=1) + "\n")
        os.replace(tmp, self.path)


# -- running and reporting ------------------------------------------------------------------

@dataclass(frozen=True)
class CampaignOptions:
    """How to run a campaign: the grid, the folder, the executor and its workers (None:
    one per CPU of this machine, or of the Ray cluster), Ray's address, the command line
    recorded in the manifest."""

    grid: CampaignGrid
    out_dir: Path
    executor: str = "local"
    workers: int | None = None
    address: str | None = None
    command: str = ""

    def __post_init__(self) -> None:
        if self.executor not in EXECUTORS:
            raise ConfigError(f"--executor: {self.executor!r}, choose from {', '.join(EXECUTORS)}")
        if self.workers is not None and self.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {self.workers}")
        if self.address is not None and self.executor != "ray":
            raise ConfigError("--address needs --executor ray")


@dataclass
class GroupStats:
    """Per (scenario, model) over its flown flights: mean prediction MAE per output (m, m,
    m, rad; over the flights that have predictions) and mean final horizontal distance to
    the follow target (m)."""

    scenario: str
    model: str
    flights: int
    mae: dict[str, float] | None
    final_horizontal_error_m: float | None


@dataclass
class CampaignReport:
    """A campaign's outcome. Counts are over the whole grid; ``ran``/``skipped``: flown by
    this invocation / done before; ``wall_s`` and ``aggregate_realtime_factor`` (simulated
    seconds flown by this invocation per wall second, all workers together) are this
    invocation's; ``mean_realtime_factor``: the mean of the flown flights' own."""

    campaign: str
    out: str
    manifest: str
    executor: str
    workers: int | None     # None: one Ray actor per CPU of the cluster
    flights: int
    ok: int
    crashed: int
    failed: int
    pending: int
    ran: int
    skipped: int
    wall_s: float
    aggregate_realtime_factor: float | None
    mean_realtime_factor: float | None
    groups: list[GroupStats] = field(default_factory=list)
    failures: list[dict] = field(default_factory=list)

    @property
    def success(self) -> bool:
        return self.failed == 0 and self.crashed == 0 and self.pending == 0


class CampaignInterrupted(Exception):
    """Ctrl-C: the flights done so far are in the manifest; rerun to resume."""


def _mean(values: list[float]) -> float | None:
    return statistics.fmean(values) if values else None


def _groups(grid: CampaignGrid, entries: list[dict]) -> list[GroupStats]:
    groups = []
    for scenario in grid.scenarios:
        for model in grid.models:
            flown = [e["summary"] for e in entries if e["scenario"] == scenario
                     and e["model"] == model and e["status"] in DONE]
            maes = [s["mae"] for s in flown if s["mae"] is not None]
            mae = {k: statistics.fmean(m[k] for m in maes) for k in OUTPUTS} if maes else None
            groups.append(GroupStats(scenario, model_label(model), len(flown), mae, _mean(
                [s["final_horizontal_error_m"] for s in flown
                 if s["final_horizontal_error_m"] is not None])))
    return groups


def _report(manifest: Manifest, options: CampaignOptions, workers: int | None, ran: int,
            simulated_s: float, wall_s: float) -> CampaignReport:
    entries = list(manifest.entries.values())
    count = {status: sum(e["status"] == status for e in entries)
             for status in ("ok", "crashed", "failed", "pending")}
    flown = [e["summary"] for e in entries if e["status"] in DONE]
    return CampaignReport(
        campaign=manifest.campaign, out=str(manifest.out_dir), manifest=str(manifest.path),
        executor=options.executor, workers=workers, flights=len(entries), **count, ran=ran,
        skipped=len(entries) - ran, wall_s=wall_s,
        aggregate_realtime_factor=simulated_s / wall_s if ran and wall_s > 0 else None,
        mean_realtime_factor=_mean([s["realtime_factor"] for s in flown
                                    if math.isfinite(s["realtime_factor"])]),
        groups=_groups(manifest.grid, entries),
        failures=[{"flight": e["name"], "error": e["error"]} for e in entries
                  if e["status"] == "failed"])


def run_campaign(options: CampaignOptions, progress: bool = True) -> CampaignReport:
    """Fly the flights of ``options.grid`` not done yet in ``options.out_dir`` (module
    docstring). ``progress``: a bar of flights (on a terminal only). ConfigError on bad
    input; CampaignInterrupted on Ctrl-C (after the running flights closed their logs)."""
    grid, out = options.grid, options.out_dir
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {out}: {exc.strerror}") from None
    manifest = Manifest.open(out, grid, options.command)
    todo = [spec for spec in grid.specs() if not manifest.is_done(spec)]
    try:
        manifest.save()
    except OSError as exc:
        raise ConfigError(f"cannot write {manifest.path}: {exc.strerror}") from None
    settings = RunnerSettings(str(out.resolve()), manifest.campaign, grid.duration_s, grid.int8)
    start_node = bool(grid.cnn_models)
    local_workers = min(options.workers or os.cpu_count() or 1, max(1, len(todo)))
    if options.executor == "ray":
        results = ray_results(todo, settings, options.workers, start_node, options.address)
    else:
        results = local_results(todo, settings, local_workers, start_node)
    simulated_s = 0.0
    start = time.perf_counter()
    bar = tqdm(total=len(todo), unit="flight", desc=manifest.campaign,
               disable=not progress or None)
    try:
        for spec, result in results if todo else ():
            manifest.record(spec, result)
            manifest.save()
            if result.summary is not None:
                simulated_s += result.summary["duration_s"]
            bar.update(1)
            failed = sum(e["status"] == "failed" for e in manifest.entries.values())
            if failed:
                bar.set_postfix(failed=failed)
    except KeyboardInterrupt:
        done = sum(manifest.is_done(spec) for spec in grid.specs())
        raise CampaignInterrupted(f"interrupted: {done} of {len(manifest.entries)} flights "
                                  f"done ({manifest.path}); rerun the same command to resume"
                                  ) from None
    finally:
        results.close()   # a pool left by an error or Ctrl-C: its running flights finish
        bar.close()
    wall = time.perf_counter() - start
    workers = local_workers if options.executor == "local" else options.workers
    return _report(manifest, options, workers, len(todo), simulated_s, wall)


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def format_report(report: CampaignReport) -> str:
    """The final table: counts, wall time and real-time factors, then per (scenario,
    model) the mean prediction MAE and final distance to the target."""
    n = report.workers
    workers = f"{n} worker{'s' * (n != 1)}" if n else "one actor per cluster CPU"
    lines = [
        f"campaign {report.campaign}: {report.flights} flights, {report.ok} ok, "
        f"{report.crashed} crashed, {report.failed} failed, {report.pending} pending "
        f"({report.ran} flown now, {report.skipped} done before)",
        f"  wall {report.wall_s:.1f} s ({report.executor}, {workers}); real time x: "
        f"{_fmt(report.aggregate_realtime_factor, '.1f')} all workers together, "
        f"{_fmt(report.mean_realtime_factor, '.1f')} per flight (mean)" if report.ran else
        "  nothing left to fly: every flight was done before",
        f"  {'scenario':9}{'model':12}{'flights':>8}{'MAE x':>8}{'y':>7}{'z':>7}"
        f"{'phi':>7}{'final dist':>11}",
        f"  {'':29}{'[m]':>8}{'[m]':>7}{'[m]':>7}{'[rad]':>7}{'[m]':>11}",
    ]
    for g in report.groups:
        mae = g.mae or {}
        lines.append(f"  {g.scenario:9}{g.model:12}{g.flights:>8}"
                     + "".join(f"{_fmt(mae.get(k), '.3f'):>{w}}"
                               for k, w in zip(OUTPUTS, (8, 7, 7, 7)))
                     + f"{_fmt(g.final_horizontal_error_m, '.3f'):>11}")
    for failure in report.failures:
        lines.append(f"  FAILED {failure['flight']}: {failure['error']}")
    lines.append(f"  manifest: {report.manifest}")
    return "\n".join(lines)
