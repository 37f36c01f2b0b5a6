"""An uncompressed ``.npz`` written the way ``np.savez`` writes it, byte for byte, but
whose first array arrives in pieces: the dataset writer streams a shard's frames to disk
as the generator makes them instead of holding them all and copying them into one array
at the end (which, for 2048 samples, cost ~0.1 s of a 1 s run).

The layout ``np.savez(file, first=..., **rest)`` gives: a zip archive, stored, zip64
members in argument order, each a ``.npy`` (format 1.0 header, then the C-order bytes).
tests/perception/test_npz_stream.py compares the bytes with ``np.savez``'s.
"""

from __future__ import annotations

import os
import zipfile

import numpy as np


class NpzStream:
    """Writes `path`: the array `name` of `shape` and `dtype` from the pieces given to
    `write` (along its first axis, in order), then the arrays given to `finish`."""

    def __init__(self, path: str | os.PathLike, name: str, shape: tuple[int, ...],
                 dtype: np.dtype | type) -> None:
        self._dtype, self._shape = np.dtype(dtype), tuple(shape)
        self._rows = 0
        self._file = open(path, "wb")
        try:
            self._zip = zipfile.ZipFile(self._file, "w", compression=zipfile.ZIP_STORED,
                                        allowZip64=True)
            self._member = self._zip.open(name + ".npy", "w", force_zip64=True)
            np.lib.format.write_array_header_1_0(self._member, {
                "descr": np.lib.format.dtype_to_descr(self._dtype), "fortran_order": False,
                "shape": self._shape})
        except BaseException:
            self._file.close()
            raise

    def write(self, piece: np.ndarray) -> None:
        """The next rows of the first array (`dtype`, its shape past the first axis)."""
        if piece.dtype != self._dtype or piece.shape[1:] != self._shape[1:]:
            raise ValueError(f"piece of {piece.dtype} {piece.shape} for an array of "
                             f"{self._dtype} {self._shape}")
        if self._rows + len(piece) > self._shape[0]:
            raise ValueError(f"more than the {self._shape[0]} rows announced")
        self._member.write(np.ascontiguousarray(piece))
        self._rows += len(piece)

    def finish(self, arrays: dict[str, np.ndarray]) -> None:
        """Close the first array (all its rows must have come) and write the others."""
        if self._rows != self._shape[0]:
            self.abandon()
            raise ValueError(f"{self._rows} of the {self._shape[0]} rows announced")
        try:
            self._member.close()
            for key, value in arrays.items():
                with self._zip.open(key + ".npy", "w", force_zip64=True) as member:
                    np.lib.format.write_array(member, np.asanyarray(value))
            self._zip.close()
        finally:
            self._file.close()

    def abandon(self) -> None:
        """Close the file as it stands, incomplete (for the caller to leave unused)."""
        try:
            self._member.close()
            self._zip.close()
        finally:
            self._file.close()
