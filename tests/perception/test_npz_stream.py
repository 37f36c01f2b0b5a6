"""perception.npz_stream, and the dataset writer streaming its shards' frames with it:
the same bytes as np.savez, and as the writer holding the whole shard."""

from __future__ import annotations

import numpy as np
import pytest

from perception import data
from perception.data import DataError, DatasetWriter
from perception.npz_stream import NpzStream


def _arrays(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"frames": rng.integers(0, 256, (n, 160, 160), dtype=np.uint8),
            "labels": rng.normal(size=(n, 4)).astype(np.float32),
            "subject": rng.integers(0, 17, n).astype(np.int16)}


def test_streamed_file_is_np_savez_byte_for_byte(tmp_path):
    arrays = _arrays(70)
    with open(tmp_path / "ref.npz", "wb") as f:
        np.savez(f, **arrays)
    stream = NpzStream(tmp_path / "s.npz", "frames", arrays["frames"].shape, np.uint8)
    for start in (0, 1, 33, 64):                       # uneven pieces
        stream.write(arrays["frames"][start:{0: 1, 1: 33, 33: 64, 64: 70}[start]])
    stream.finish({k: v for k, v in arrays.items() if k != "frames"})
    assert (tmp_path / "s.npz").read_bytes() == (tmp_path / "ref.npz").read_bytes()
    loaded = np.load(tmp_path / "s.npz")
    assert np.array_equal(loaded["frames"], arrays["frames"])


def test_stream_refuses_extra_missing_or_misshapen_rows(tmp_path):
    frames = _arrays(4)["frames"]
    stream = NpzStream(tmp_path / "a.npz", "frames", (4, 160, 160), np.uint8)
    with pytest.raises(ValueError, match="more than"):
        stream.write(np.concatenate((frames, frames[:1])))
    with pytest.raises(ValueError, match="piece of"):
        stream.write(frames[:, :80])
    stream.write(frames[:3])
    with pytest.raises(ValueError, match="3 of the 4"):
        stream.finish({})


def _write(path, arrays, chunk, **kwargs) -> dict:
    writer = DatasetWriter(path, 5, "v-test", test_subjects=[15, 16], **kwargs)
    n = len(arrays["frames"])
    state = np.zeros((n, 2), np.float32)
    labels = np.clip(arrays["labels"], -3.0, 3.0)
    for start in range(0, n, chunk):
        end = start + chunk
        writer.add(arrays["frames"][start:end], labels[start:end], state[start:end],
                   arrays["subject"][start:end])
    return writer.close()


def test_writer_streaming_frames_writes_the_same_files(tmp_path, monkeypatch):
    monkeypatch.setattr(data, "SHARD_SAMPLES", 16)     # several shards, the last partial
    arrays = _arrays(45, seed=1)
    held = _write(tmp_path / "held", arrays, 7)
    streamed = _write(tmp_path / "streamed", arrays, 7, n_samples=45)
    assert held == streamed and len(held["shards"]) == 3
    for name in [s["file"] for s in held["shards"]] + ["splits.npz", "manifest.json"]:
        assert (tmp_path / "held" / name).read_bytes() == (tmp_path / "streamed" / name).read_bytes()
    assert not list((tmp_path / "streamed").glob("*.tmp"))


def test_writer_checks_the_announced_count(tmp_path):
    arrays = _arrays(10)
    with pytest.raises(DataError, match="more samples than the 8"):
        _write(tmp_path / "a", arrays, 5, n_samples=8)
    with pytest.raises(DataError, match="10 samples added of the 12"):
        _write(tmp_path / "b", arrays, 5, n_samples=12)
