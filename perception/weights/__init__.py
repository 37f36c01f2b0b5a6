"""Trained weights shipped with StateFly, produced by the project's own commands.

Each ``NAME/`` holds ``model.pt`` (``perception.evaluate.save_model`` format) and the
training run's ``manifest.json`` (command, seed, data version, dataset checksum, metrics,
sha256 of model.pt). To reproduce them::

    perception dataset --n 24000 --seed 1 --out DATA
    perception train --model NAME --data DATA --seed 1 --out RUN --threads 1 --max-minutes 28

(the two models were trained side by side, one thread each, on this project's 2-core CPU).
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

from perception.evaluate import ModelFileError, load_model
from perception.models import Frontnet

SHIPPED = ("stateless", "mlp")


def shipped_dir(name: str) -> Path:
    if name not in SHIPPED:
        raise ModelFileError(f"no shipped weights named {name!r} (shipped: {', '.join(SHIPPED)})")
    return Path(str(resources.files("perception.weights") / name))


def shipped_manifest(name: str) -> dict:
    return json.loads((shipped_dir(name) / "manifest.json").read_text())


def load_shipped(name: str) -> Frontnet:
    """The shipped model ``name`` in eval mode."""
    return load_model(shipped_dir(name) / "model.pt")
