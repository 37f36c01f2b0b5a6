"""``perception``: the GAP8 side of StateFly.

    perception table [--json] [--state-size N]
    perception train --model NAME --data DIR --seed S --out RUN [--epochs N]
                     [--epoch-samples N] [--max-minutes M] [--threads T]
                     [--state-size N] [--no-augment] [--quiet]
    perception eval --model RUN|stateless|stateful [--data DIR | --n N --seed S]
                    [--split test] [--json] [--threads T]
    perception dataset --n N --seed S --out DIR [--workers W] [--quiet]
    perception node --lockstep | --port URL --frames SOCKET [--model M] [--int8]
                    [--latency-ms MS] [--jitter-ms MS] [--seed S]
    perception quantize --model NAME|RUN --data DIR --out DIR --seed S [--calibration N]
                        [--threads T] [--json] [--quiet]
    perception bench [--json] [--repeats N] [--quiet]

Exit status: 0 success, 2 bad input, a missing or corrupt dataset, model file or run
directory (a one-line error on stderr).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

from link.argtypes import OneLineParser, number, seed

TRAIN_STATE_SIZES = (1, 2)
"""State sizes a dataset can feed: pitch, or pitch and roll (its ``state`` columns)."""

MODEL_CHOICES = ("stateless", "single", "fc", "double", "mlp")
"""``perception.models.MODEL_NAMES``, written out so that ``--help`` and bad input answer
without importing torch; tests/test_training.py checks that the two agree (as it does for
the ``train`` defaults below and ``perception.train``'s)."""
TRAIN_EPOCHS, TRAIN_EPOCH_SAMPLES, TRAIN_MAX_MINUTES = 100, 8192, 30.0
QUANTIZE_CALIBRATION, BENCH_REPEATS = 1024, 20
"""``perception.quantize.CALIBRATION_SAMPLES`` and ``bench.perception.REPEATS``, written out
for the same reason (tests/test_quantize.py and tests/test_perception_bench.py check them)."""


def _si(value: float, resolution: int) -> str:
    """``value`` with a k/M prefix and as many decimals as ``resolution`` allows (54 k, 14.00 M)."""
    for scale, prefix in ((1_000_000, " M"), (1_000, " k")):
        if abs(value) >= scale:
            decimals = max(0, round(math.log10(scale / resolution)))
            return f"{value / scale:.{decimals}f}{prefix}"
    return f"{value:.0f}"


def _format_table(rows, state_size: int, r2_z: dict[str, float] | None = None) -> str:
    from perception.macs import BASELINE_TOLERANCE, PAPER_R2_Z, PAPER_STATE_SIZE

    header = ("architecture", "memory [B]", "compute [MAC]", "Δ memory", "Δ MAC",
              "paper mem", "paper MAC", "measured/paper", "match")
    if r2_z is not None:
        header += ("R² z", "paper R² z")
    table = [header]
    for row in rows:
        sign = "" if row.is_baseline else "+"
        paper = (f"{sign}{_si(row.paper_params.value, row.paper_params.resolution)}",
                 f"{sign}{_si(row.paper_macs.value, row.paper_macs.resolution)}")
        ratios = " / ".join(f"{r:.3f}" for r in row.ratios())
        match = " / ".join("yes" if ok else "NO" for ok in row.matches())
        table.append((row.architecture, f"{row.cost.memory_bytes:,}", f"{row.cost.macs:,}",
                      "—" if row.is_baseline else f"{row.delta_params:+,}",
                      "—" if row.is_baseline else f"{row.delta_macs:+,}",
                      *paper, ratios,
                      match if state_size == PAPER_STATE_SIZE else "n/a")
                     + (() if r2_z is None else (_fmt(r2_z.get(row.name)),
                                                 f"{PAPER_R2_Z[row.name]:.2f}")))
    widths = [max(len(r[i]) for r in table) for i in range(len(header))]
    lines = [(f"Table 1 rebuilt from the modules, state size {state_size}, beside the paper's "
              f"Table 1 (docs/reference.md §1; pitch only)")]
    lines += ["  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                        for i, (c, w) in enumerate(zip(r, widths))) for r in table]
    base = rows[0].cost
    lines += [
        (f"memory: 1 B per parameter (int8), BN folded into the convs and not counted "
         f"({base.params_with_bn:,} parameters with BN)"),
        (f"match: baseline within {BASELINE_TOLERANCE:.0%} of the paper; deltas equal at the "
         f"paper's precision (54 k: to the thousand, 3 M: to the million)"),
    ]
    return "\n".join(lines)


def cmd_table(args: argparse.Namespace) -> int:
    # torch is imported here, not at the top, so --help and bad input answer at once.
    from perception.macs import table1

    rows = table1(args.state_size)
    r2_z = _r2_z_by_model(args.runs) if args.runs else None
    if args.json:
        out = [row.to_json() for row in rows]
        if r2_z is not None:
            from perception.macs import PAPER_R2_Z

            for entry, row in zip(out, rows):
                entry["r2_z"] = r2_z.get(row.name)
                entry["paper_r2_z"] = PAPER_R2_Z[row.name]
        print(json.dumps(out))
    else:
        print(_format_table(rows, args.state_size, r2_z))
    return 0


def _r2_z_by_model(runs: list[str]) -> dict[str, float]:
    """Median test R² on z of the given runs, per architecture."""
    import statistics

    from perception.compare import read_run

    by_model: dict[str, list[float]] = {}
    for path in runs:
        run = read_run(path)
        by_model.setdefault(run.model, []).append(run.r2["z"])
    return {m: statistics.median(v) for m, v in by_model.items()}


def cmd_compare(args: argparse.Namespace) -> int:
    from perception.compare import compare, format_table, read_run

    result = compare([read_run(p) for p in args.a], [read_run(p) for p in args.b])
    print(json.dumps(result) if args.json else format_table(result))
    return 0


def _positive(kind: type):
    """Finite and above 0 (shared validation: ``link.argtypes``)."""
    return number(kind, low=0, low_open=True)


def cmd_train(args: argparse.Namespace) -> int:
    from pathlib import Path

    from perception.augment import AugmentConfig
    from perception.train import TrainConfig, train

    config = TrainConfig(model=args.model, data=Path(args.data), out=Path(args.out),
                         seed=args.seed, state_size=args.state_size, epochs=args.epochs,
                         epoch_samples=args.epoch_samples, max_minutes=args.max_minutes,
                         threads=args.threads, init=None if args.init is None else Path(args.init),
                         lr=args.lr, device=args.device,
                         augment=None if args.no_augment else AugmentConfig())
    manifest = train(config, command=["perception", *args.argv], progress=not args.quiet)
    val = manifest["metrics"]["val_l1"]["mean"]
    r2 = manifest["metrics"]["test"]["r2"]
    print(f"{args.out}: {manifest['model']} stopped ({manifest['stopped']}) after "
          f"{manifest['epochs']} epochs, best epoch {manifest['best_epoch']}, val L1 "
          f"{val:.4f}, test R² " + " ".join(f"{k} {_fmt(v)}" for k, v in r2.items()))
    return 0


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def _format_eval(result: dict) -> str:
    from perception.data import OUTPUTS

    header = ("subject", "n", *(f"MAE {o}" for o in OUTPUTS), *(f"R² {o}" for o in OUTPUTS))
    rows = [header]
    for name, m in [("all", result), *result.get("per_subject", {}).items()]:
        rows.append((name, str(m["n"]), *(f"{m['mae'][o]:.3f}" for o in OUTPUTS),
                     *(_fmt(m["r2"][o]) for o in OUTPUTS)))
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = [f"split {result['split']} (central window, real state; MAE in m, phi in rad "
             f"with wrapped errors)"]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows]
    envelope = result.get("envelope")
    if envelope is not None:
        lines += ["", _format_envelope(envelope)]
    return "\n".join(lines)


def _format_envelope(m: dict) -> str:
    from perception.data import OUTPUTS
    from perception.evaluate import ENVELOPE_DISTANCE_M

    lo, hi = ENVELOPE_DISTANCE_M
    head = f"envelope ({lo:g}-{hi:g} m, facing the camera ±45°): n {m['n']}"
    if not m["n"]:
        return head + " (no samples)"
    rows = [("", *OUTPUTS), ("MAE", *(f"{m['mae'][o]:.3f}" for o in OUTPUTS)),
            ("bias", *(f"{m['bias'][o]:+.3f}" for o in OUTPUTS))]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join([head + f", phi slope against the true phi {_fmt(m['phi_slope'])}"]
                     + ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows])


def cmd_eval(args: argparse.Namespace) -> int:
    import torch

    from perception.data import open_dataset
    from perception.evaluate import evaluate, load_model
    from perception.runtime import resolve_model

    torch.set_num_threads(args.threads)
    model = load_model(resolve_model(args.model))
    if args.data is not None:
        result = evaluate(model, open_dataset(args.data), args.split)
    else:
        from perception.data import CENTRAL_OFFSET
        from perception.dataset import held_out_samples
        from perception.evaluate import evaluate_arrays

        frames, labels, state = held_out_samples(args.n, args.seed,
                                                 envelope=args.set == "envelope")
        result = evaluate_arrays(model, frames, labels, state, CENTRAL_OFFSET)
        result.update(split="test", seed=args.seed)
    print(json.dumps(result) if args.json else _format_eval(result))
    return 0


def cmd_dataset(args: argparse.Namespace) -> int:
    # sitl is imported only here (offline data generation): the node never depends on it.
    import time

    from perception.data import DataError
    from perception.dataset import generate

    start = time.perf_counter()
    try:
        manifest = generate(args.out, args.n, args.seed, workers=args.workers,
                            progress=not args.quiet)
    except (DataError, ValueError, OSError) as exc:
        sys.stderr.write(f"perception dataset: error: {exc}\n")
        return 2
    elapsed = time.perf_counter() - start
    counts = manifest["split_counts"]
    print(f"{args.out}: {manifest['n_samples']} samples in {elapsed:.1f} s "
          f"({manifest['n_samples'] / elapsed:.0f} samples/s, {args.workers} worker(s)); "
          + ", ".join(f"{k} {v}" for k, v in counts.items()))
    return 0


def cmd_node(args: argparse.Namespace) -> int:
    if not args.lockstep and not (args.port and args.frames):
        sys.stderr.write("perception node: error: give --lockstep, or --port and --frames\n")
        return 2
    from perception.node import main as node_main

    return node_main(args)


def _format_quantize(manifest: dict) -> str:
    from perception.data import OUTPUTS

    metrics, calibration = manifest["metrics"], manifest["calibration"]
    header = ("model", *(f"R² {o}" for o in OUTPUTS), *(f"MAE {o}" for o in OUTPUTS))
    rows = [header] + [(kind, *(_fmt(metrics[kind]["r2"][o]) for o in OUTPUTS),
                        *(f"{metrics[kind]['mae'][o]:.3f}" for o in OUTPUTS))
                       for kind in ("float", "int8")]
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = [f"{manifest['model']}: int8 calibrated on {calibration['samples']} training "
             f"samples (seed {calibration['seed']}); test split, {metrics['int8']['n']} "
             f"samples (MAE in m, phi in rad)"]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows]
    verdict = "within" if metrics["within_tolerance"] else "OUTSIDE"
    lines.append(f"largest R² loss {metrics['max_r2_loss']:+.4f}: {verdict} the "
                 f"{metrics['tolerance']:g} tolerance")
    return "\n".join(lines)


def cmd_quantize(args: argparse.Namespace) -> int:
    from pathlib import Path

    import torch

    from perception.data import open_dataset
    from perception.quantize import QuantizeConfig, quantize_run
    from perception.runtime import resolve_model

    torch.set_num_threads(args.threads)
    config = QuantizeConfig(model=resolve_model(args.model), data=Path(args.data),
                            out=Path(args.out), seed=args.seed, samples=args.calibration)
    try:
        manifest = quantize_run(config, open_dataset(args.data),
                                command=["perception", *args.argv], progress=not args.quiet)
    except OSError as exc:
        sys.stderr.write(f"perception quantize: error: {exc}\n")
        return 2
    print(json.dumps(manifest) if args.json else _format_quantize(manifest))
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from bench.perception import format_table, run_bench

    result = run_bench(args.repeats, progress=not args.quiet)
    print(json.dumps(result) if args.json else format_table(result))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="perception",
                     description="StateFly perception: PULP-Frontnet and its vision-state "
                                 "fusion variants (the GAP8 side).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("table", help="Table 1: memory and MACs of the fusion variants",
                       description="Table 1 of the paper rebuilt from the actual modules: "
                                   "memory (parameters as int8 bytes), MACs per frame "
                                   "(counted by forward hooks) and their deltas against "
                                   "the stateless baseline, beside the paper's values.")
    p.add_argument("--json", action="store_true",
                   help="print a list of objects (architecture, params, macs, delta_params, "
                        "delta_macs, paper_delta_params, paper_delta_macs)")
    p.add_argument("--state-size", type=int, choices=TRAIN_STATE_SIZES, default=1, metavar="N",
                   help="length of the state input: 1 = pitch (the paper's table, default), "
                        "2 = pitch and roll")
    p.add_argument("--runs", nargs="+", metavar="RUN",
                   help="trained run directories: adds their test R² on z (median per "
                        "architecture) beside the paper's")
    p.set_defaults(func=cmd_table)

    p = sub.add_parser("compare", help="paired comparison of two model families over seeds",
                       description="The paper's comparison: median test R² per output for "
                                   "runs A and B paired by training seed, the median paired "
                                   "difference B - A and the paired Wilcoxon test (scipy).")
    p.add_argument("--a", nargs="+", required=True, metavar="RUN", help="runs of family A")
    p.add_argument("--b", nargs="+", required=True, metavar="RUN", help="runs of family B")
    p.add_argument("--json", action="store_true", help="print the comparison as JSON")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("train", help="train a model on a dataset (resumable)",
                       description="Train PULP-Frontnet or a fusion variant: L1 loss, Adam "
                                   "1e-3, ReduceLROnPlateau, early stopping (patience 15), "
                                   "batch 64, online augmentation. Rerun the same command to "
                                   "resume from RUN/checkpoint.pt.")
    p.add_argument("--model", required=True, choices=MODEL_CHOICES)
    p.add_argument("--data", required=True, metavar="DIR", help="dataset directory")
    p.add_argument("--seed", type=seed, required=True, metavar="S")
    p.add_argument("--out", required=True, metavar="RUN", help="run directory")
    p.add_argument("--epochs", type=_positive(int), default=TRAIN_EPOCHS, metavar="N",
                   help=f"cap on epochs (default {TRAIN_EPOCHS})")
    p.add_argument("--epoch-samples", type=_positive(int), default=TRAIN_EPOCH_SAMPLES,
                   metavar="N", help=f"training samples per epoch (default "
                                     f"{TRAIN_EPOCH_SAMPLES})")
    p.add_argument("--max-minutes", type=_positive(float), default=TRAIN_MAX_MINUTES,
                   metavar="M", help=f"wall-clock budget of this invocation (default "
                                     f"{TRAIN_MAX_MINUTES:g}); stops cleanly between epochs, "
                                     f"keeping the best model")
    p.add_argument("--threads", type=_positive(int), default=2, metavar="T",
                   help="torch threads (default 2)")
    p.add_argument("--state-size", type=int, choices=TRAIN_STATE_SIZES, default=1,
                   metavar="N", help="state input of stateful models: 1 = pitch (default), "
                                     "2 = pitch and roll")
    p.add_argument("--init", metavar="MODEL",
                   help="start from this model.pt (same architecture): continue a finished "
                        "run with a fresh schedule")
    p.add_argument("--lr", type=_positive(float), default=1e-3,
                   help="initial learning rate (default 1e-3, the paper's)")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="cpu",
                   help="where to train (default cpu; auto = cuda when torch sees a GPU)")
    p.add_argument("--no-augment", action="store_true", help="train on central windows")
    p.add_argument("--quiet", action="store_true", help="no progress bar or epoch lines")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("eval", help="MAE and R² of a trained model on a dataset split",
                       description="MAE and R² per output (x, y, z, phi; phi errors wrapped) "
                                   "on the central window with the real state, overall and "
                                   "per subject.")
    p.add_argument("--model", required=True, metavar="RUN|NAME",
                   help="model.pt, the run directory holding it, or a shipped model "
                        "(stateless, mlp, stateful = mlp)")
    p.add_argument("--data", metavar="DIR",
                   help="dataset directory (default: render held-out test samples)")
    p.add_argument("--split", choices=("train", "val", "test"), default="test")
    p.add_argument("--n", type=_positive(int), default=512, metavar="N",
                   help="without --data: held-out samples to render (default 512)")
    p.add_argument("--seed", type=seed, default=1, metavar="S",
                   help="without --data: the dataset seed to render them from (default 1, "
                        "the shipped models')")
    p.add_argument("--set", choices=("all", "envelope"), default="all",
                   help="without --data: render N held-out samples all around (default), or "
                        "N of the flight's envelope; the envelope's metrics are printed for "
                        "either")
    p.add_argument("--json", action="store_true",
                   help='print {"r2": {x, y, z, phi}, "mae": {...}, "n": N, "split": ..., '
                        '"per_subject": {id: {...}}, "envelope": {"mae", "bias", "phi_slope", '
                        '"n"}}')
    p.add_argument("--threads", type=_positive(int), default=2, metavar="T")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("dataset", help="render a synthetic dataset (frames, labels, state)",
                       description="Render N samples of procedurally generated subjects in "
                                   "randomised rooms with their head pose in the drone's base "
                                   "frame (perception.dataset documents the distributions). "
                                   "Deterministic for a seed, whatever the worker count.")
    p.add_argument("--n", type=_positive(int), required=True, metavar="N",
                   help="number of samples (>= 17: one per subject at least)")
    p.add_argument("--seed", type=seed, required=True, metavar="S")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="dataset directory (must not exist or be empty)")
    p.add_argument("--workers", type=_positive(int), default=1, metavar="W",
                   help="worker processes (default 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_dataset)

    p = sub.add_parser("node", help="the perception node (the GAP8 app) as its own process",
                       description="Run the GAP8 app: camera frames in, the STM32's STATE "
                                   "frames in, subject poses out over the link. --lockstep "
                                   "is how `sitl run` starts it (stdin/stdout carry the camera "
                                   "channel); --port and --frames run it in real time for "
                                   "hardware-in-the-loop. See perception.node.")
    p.add_argument("--lockstep", action="store_true",
                   help="serve the SITL over stdin/stdout (simulated time)")
    p.add_argument("--port", metavar="URL", help="serial port or pyserial URL of the link")
    p.add_argument("--baud", type=_positive(int), default=115_200, help="(default 115200)")
    p.add_argument("--frames", metavar="SOCKET",
                   help="Unix socket to listen on for camera frames (real time)")
    p.add_argument("--model", default="stateful", metavar="NAME|PATH",
                   help="stateful (= mlp, default), stateless, a run directory or model.pt")
    p.add_argument("--int8", action=argparse.BooleanOptionalAction, default=True,
                   help="run the 8-bit quantised model, as the GAP8 (default; --no-int8: float)")
    p.add_argument("--latency-ms", type=_positive(float), default=20.8, metavar="MS",
                   help="modelled inference time per frame (default 20.8, the GAP8's)")
    p.add_argument("--jitter-ms", type=number(float, low=0.0, high=60_000.0), default=0.0,
                   metavar="MS",
                   help="standard deviation of the extra latency (default 0)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the jitter")
    p.set_defaults(func=cmd_node)

    p = sub.add_parser("quantize", help="8-bit post-training quantisation of a trained model",
                       description="Quantise a float model as the GAP8 runs it: the "
                                   "convolutional backbone in int8, calibrated on training-"
                                   "split samples; the state branch and the regressor in "
                                   "float (perception.quantize). Writes OUT/model_int8.pt and "
                                   "OUT/manifest_int8.json with float and int8 R² and MAE on "
                                   "the test split. Deterministic for a seed and thread count.")
    p.add_argument("--model", required=True, metavar="NAME|PATH",
                   help="stateless, mlp (= stateful), a run directory or its model.pt")
    p.add_argument("--data", required=True, metavar="DIR",
                   help="dataset: its train split calibrates, its test split evaluates")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="directory for model_int8.pt and manifest_int8.json")
    p.add_argument("--seed", type=seed, required=True, metavar="S",
                   help="seed of the calibration sample")
    p.add_argument("--calibration", type=_positive(int), default=QUANTIZE_CALIBRATION,
                   metavar="N", help=f"calibration samples (default {QUANTIZE_CALIBRATION})")
    p.add_argument("--threads", type=_positive(int), default=1, metavar="T",
                   help="torch threads (default 1)")
    p.add_argument("--json", action="store_true", help="print the manifest")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_quantize)

    p = sub.add_parser("bench", help="speed of renderer, inference and training beside their "
                                     "anchors",
                       description="Renderer ms/frame, inference ms/frame (batch 1, one core: "
                                   "stock eager torch, the node's float and int8 runtimes) and "
                                   "training images/s, each beside its anchor (the 1 ms target,"
                                   " the GAP8's 20.8 ms, ~270 images/s on 2 cores), measured "
                                   "side by side in one run; medians over repeats "
                                   "(bench.perception).")
    p.add_argument("--json", action="store_true",
                   help='print {"rows": [{name, value, unit, anchor, anchor_value, speedup, '
                        'vs_eager, repeats}, ...], "repeats": N, "machine": {...}}')
    p.add_argument("--repeats", type=_positive(int), default=BENCH_REPEATS, metavar="N",
                   help=f"timed repeats of each measurement (default {BENCH_REPEATS})")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_bench)
    return parser


def _user_errors() -> tuple[type[Exception], ...]:
    """Exceptions that mean bad input, not a bug: reported in one line, exit status 2.
    Imported lazily so that ``table`` never loads the training stack."""
    if "perception.data" not in sys.modules:
        return ()
    from perception.compare import CompareError
    from perception.data import DataError
    from perception.evaluate import ModelFileError
    from perception.train import RunError

    return CompareError, DataError, ModelFileError, RunError


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else argv
    args = parser.parse_args(argv)
    args.argv = argv   # recorded in a run's manifest
    # Loading a cached int8 graph (perception.runtime) makes torch's C++ side warn, once,
    # that quantised tensors are deprecated, on stderr past Python's warning filters; a
    # node's last stderr line is what the world reports if it dies. Read at torch's import,
    # which every command defers to here or later.
    os.environ.setdefault("TORCH_CPP_LOG_LEVEL", "ERROR")
    try:
        return args.func(args)
    except _user_errors() as exc:
        parser.exit(2, f"{parser.prog} {args.command}: error: {exc}\n")
    except BrokenPipeError:
        # Output piped into e.g. `head`: stop quietly.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
