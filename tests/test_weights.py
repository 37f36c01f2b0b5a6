"""The shipped weights: present, intact, described by their manifest, and usable."""

import hashlib
import math

import pytest
import torch

from perception.evaluate import ModelFileError
from perception.weights import SHIPPED, load_shipped, shipped_dir, shipped_manifest


@pytest.mark.parametrize("name", SHIPPED)
def test_manifest_describes_the_file_and_its_run(name):
    manifest = shipped_manifest(name)
    model_file = shipped_dir(name) / "model.pt"
    assert hashlib.sha256(model_file.read_bytes()).hexdigest() == manifest["model_sha256"]
    command = " ".join(manifest["command"])
    assert "train" in command and f"--model {name}" in command
    assert isinstance(manifest["seed"], int)
    assert manifest["data"]["data_version"] and manifest["data"]["manifest_sha256"]
    test = manifest["metrics"]["test"]
    assert all(math.isfinite(v) for v in _numbers(test))
    assert model_file.stat().st_size < 5 * 1024 * 1024  # small enough to commit


def _numbers(tree):
    if isinstance(tree, dict):
        for value in tree.values():
            yield from _numbers(value)
    elif isinstance(tree, (int, float)):
        yield float(tree)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_model_loads_and_predicts(name):
    model = load_shipped(name)
    image = torch.full((1, 1, 96, 160), 128.0)
    state = torch.zeros((1, 1)) if name != "stateless" else None
    with torch.no_grad():
        out = model(image, state)
    assert out.shape == (1, 4) and all(math.isfinite(v) for v in out[0].tolist())


def test_unknown_shipped_name_is_a_clear_error():
    with pytest.raises(ModelFileError, match="no shipped weights named 'big'"):
        shipped_dir("big")
