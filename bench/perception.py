"""``perception bench``: how fast the perception pieces run on this machine, each next to
its anchor, measured side by side in one run (medians over repeats).

Rows:

- renderer, ms per 160 x 160 frame, its compiled kernels on one core (:func:`bench.render.bench`:
  follow views at 1.5 m and 6 m), against the 0.25 ms target (bench.render);
- inference, ms per frame, batch 1, one torch thread, for each shipped model (``mlp`` is
  what the node flies by default): stock eager torch (float, default settings, under
  ``no_grad``) and the node's runtime (:mod:`perception.node.runtime`) float and int8, against
  the GAP8's 20.8 ms (docs/reference.md §10). Every repeat times a block of frames of each variant
  in turn, so that a busy machine slows them alike; each call includes the numpy window's
  conversion and the pose's return as Python floats;
- dataset generation, samples per second on one worker: ``perception dataset --n 2048
  --workers 1`` as the command times it (:func:`perception.dataset.generate` whole: kernel
  load, rendering, labels, the files), against issue 15's 2,000 samples/s;
- training, images per second: epochs of a few batch-64 steps of the ``mlp`` model with
  augmentation, by :func:`perception.train.train` itself on a small rendered dataset, two
  torch threads, against docs/reference.md §10's ~270 images/s on 2 cores.

``speed-up`` is anchor / measured for a time and measured / anchor for a rate (a unit per
second): above 1 is
faster than the anchor. Like ``perception dataset``, this is offline tooling and may import
``sitl``; the node never does.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from tqdm import tqdm

from perception.node.model_file import load_model
from perception.node.models import IMAGE_SHAPE
from perception.node.runtime import load_runtime, resolve_model
from perception.node.weights import SHIPPED

GAP8_MS = 20.8               # docs/reference.md §10: 48 frames/s
TRAIN_ANCHOR_IMAGES_S = 270.0    # docs/reference.md §10: batch 64 on 2 cores
TRAIN_THREADS = 2
TRAIN_MODEL = "mlp"
TRAIN_SAMPLES = 17 * 4       # rendered for the training row: 4 per subject
REPEATS = 20
BLOCK_FRAMES = 25            # inference frames timed together in one repeat
TRAIN_BATCHES = 2            # batch-64 steps per training epoch
TRAIN_EPOCHS = 3
RENDER_FRAMES_PER_REPEAT = 10
DATASET_SAMPLES = 2048       # the measure: `perception dataset --n 2048 --workers 1`
DATASET_TARGET_SAMPLES_S = 2000.0    # issue 15
DATASET_REPEATS = 3          # a repeat is a whole dataset (~1 s)


@dataclass(frozen=True)
class BenchRow:
    """One measurement: ``value`` [``unit``], the median over ``repeats``, beside the anchor
    ``anchor_value`` (same unit) named ``anchor``; ``vs_eager``: stock eager time / this
    time (runtime inference rows only)."""

    name: str
    value: float
    unit: str
    anchor: str
    anchor_value: float
    repeats: int
    vs_eager: float | None = None

    @property
    def speedup(self) -> float:
        """How many times faster than the anchor (module docstring)."""
        if self.unit.endswith("/s"):
            return self.value / self.anchor_value
        return self.anchor_value / self.value

    def to_json(self) -> dict:
        return {**asdict(self), "speedup": self.speedup}


def renderer_rows(repeats: int) -> list[BenchRow]:
    """Renderer ms/frame for each follow view, over ``RENDER_FRAMES_PER_REPEAT * repeats``
    frames."""
    from bench.render import TARGET_MS, bench

    rows = bench(RENDER_FRAMES_PER_REPEAT * repeats)
    return [BenchRow(f"renderer, {r.view}", r.median_ms, "ms/frame", "target", TARGET_MS,
                     r.frames) for r in rows]


def _eager(name: str, window: np.ndarray, state: np.ndarray | None) -> Callable[[], object]:
    """Stock eager torch: the float model as loaded, NCHW, no freezing."""
    model = load_model(resolve_model(name))
    state_tensor = None if state is None else torch.from_numpy(state).view(1, -1)

    def run() -> list[float]:
        with torch.no_grad():
            image = torch.from_numpy(window.astype(np.float32)).view(1, *IMAGE_SHAPE)
            return model(image, state_tensor)[0].tolist()
    return run


def time_interleaved(variants: dict[str, Callable[[], object]], repeats: int,
                     block: int) -> dict[str, float]:
    """Median over ``repeats`` of the mean ms per call of a block of ``block`` calls, the
    variants taking turns within each repeat (after one untimed block each)."""
    samples: dict[str, list[float]] = {k: [] for k in variants}
    for timed in [False] + [True] * repeats:
        for key, call in variants.items():
            start = time.perf_counter_ns()
            for _ in range(block):
                call()
            if timed:
                samples[key].append((time.perf_counter_ns() - start) / 1e6 / block)
    return {k: float(np.median(v)) for k, v in samples.items()}


def inference_rows(repeats: int, block: int = BLOCK_FRAMES,
                   models: tuple[str, ...] = SHIPPED) -> list[BenchRow]:
    """Inference ms/frame of stock eager torch and the float and int8 runtimes for each of
    ``models``, on one seeded random window (the time does not depend on the pixels)."""
    rng = np.random.default_rng(0)
    window = rng.integers(0, 256, IMAGE_SHAPE[1:], dtype=np.uint8)
    variants: dict[str, Callable[[], object]] = {}
    for name in models:
        runtimes = {kind: load_runtime(name, int8=kind == "int8", threads=1)
                    for kind in ("float", "int8")}
        size = runtimes["float"].state_size
        state = np.full(size, 0.1, np.float32) if size else None   # a pitch of 0.1 rad
        variants[f"{name}|eager"] = _eager(name, window, state)
        for kind, runtime in runtimes.items():
            variants[f"{name}|{kind}"] = (lambda r=runtime, s=state: r.predict(window, s))
    torch.set_num_threads(1)   # load_runtime did; the eager rows count on it too
    ms = time_interleaved(variants, repeats, block)
    rows = []
    for name in models:
        eager = ms[f"{name}|eager"]
        rows.append(BenchRow(f"inference {name}, stock eager torch float", eager, "ms/frame",
                             "GAP8", GAP8_MS, repeats))
        for kind in ("float", "int8"):
            value = ms[f"{name}|{kind}"]
            rows.append(BenchRow(f"inference {name}, runtime {kind}", value, "ms/frame",
                                 "GAP8", GAP8_MS, repeats, vs_eager=eager / value))
    return rows


def dataset_row(n: int = DATASET_SAMPLES, repeats: int = DATASET_REPEATS) -> BenchRow:
    """Samples/s of :func:`perception.dataset.generate` on one worker, each repeat a fresh
    dataset of ``n`` samples (seed 0) in a temporary directory, timed whole."""
    from perception.dataset import generate

    rates = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory(prefix="perception-bench-") as tmp:
            start = time.perf_counter()
            generate(Path(tmp) / "data", n, seed=0, workers=1, progress=False)
            rates.append(n / (time.perf_counter() - start))
    return BenchRow(f"dataset generation, {n} samples, 1 worker", float(np.median(rates)),
                    "samples/s", "target", DATASET_TARGET_SAMPLES_S, repeats)


def training_row(epochs: int = TRAIN_EPOCHS, batches: int = TRAIN_BATCHES) -> BenchRow:
    """Training speed by :func:`perception.train.train` on a dataset rendered into a
    temporary directory: the median of its epochs' images/s (training steps only)."""
    from perception.dataset import generate
    from perception.train import BATCH_SIZE, TrainConfig, train

    threads, deterministic = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    try:
        with tempfile.TemporaryDirectory(prefix="perception-bench-") as tmp:
            data, run = Path(tmp) / "data", Path(tmp) / "run"
            generate(data, TRAIN_SAMPLES, seed=0, progress=False)
            train(TrainConfig(model=TRAIN_MODEL, data=data, out=run, seed=0, epochs=epochs,
                              epoch_samples=BATCH_SIZE * batches, max_minutes=None,
                              threads=TRAIN_THREADS), progress=False)
            with open(run / "metrics.jsonl") as log:
                rates = [json.loads(line)["images_per_s"] for line in log]
    finally:
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(deterministic)
    return BenchRow(f"training {TRAIN_MODEL}, batch {BATCH_SIZE} with augmentation, "
                    f"{TRAIN_THREADS} threads", float(np.median(rates)), "images/s",
                    "docs/reference.md §10, 2 cores", TRAIN_ANCHOR_IMAGES_S, len(rates))


def run_bench(repeats: int = REPEATS, *, block: int = BLOCK_FRAMES,
              train_epochs: int = TRAIN_EPOCHS, train_batches: int = TRAIN_BATCHES,
              models: tuple[str, ...] = SHIPPED, dataset_samples: int = DATASET_SAMPLES,
              dataset_repeats: int = DATASET_REPEATS, progress: bool = False) -> dict:
    """All rows (module docstring) and the machine they ran on, as JSON values."""
    stages = [lambda: renderer_rows(repeats),
              lambda: inference_rows(repeats, block, models),
              lambda: [dataset_row(dataset_samples, dataset_repeats)],
              lambda: [training_row(train_epochs, train_batches)]]
    rows: list[BenchRow] = []
    for stage in tqdm(stages, desc="bench", unit="stage", disable=not progress,
                      file=sys.stderr):
        rows += stage()
    return {"rows": [r.to_json() for r in rows], "repeats": repeats,
            "machine": {"cpus": os.cpu_count(), "torch": torch.__version__,
                        "quantized_engine": torch.backends.quantized.engine}}


def format_table(result: dict) -> str:
    """The rows as a Markdown table."""
    lines = ["| measurement | median | unit | anchor | anchor value | speed-up vs anchor | "
             "vs stock eager | repeats |", "|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        value = f"{r['value']:.0f}" if r["unit"].endswith("/s") else f"{r['value']:.3f}"
        eager = "" if r["vs_eager"] is None else f"{r['vs_eager']:.1f}×"
        lines.append(f"| {r['name']} | {value} | {r['unit']} | {r['anchor']} | "
                     f"{r['anchor_value']:g} | {r['speedup']:.2f}× | {eager} | "
                     f"{r['repeats']} |")
    machine = result["machine"]
    lines.append(f"\n{machine['cpus']} CPUs, torch {machine['torch']}, quantised engine "
                 f"{machine['quantized_engine']}; medians over {result['repeats']} repeats")
    return "\n".join(lines)
