"""Reproducible frames of every message type: test vectors, benchmarks, loopback traffic.

Field values are drawn from a seeded generator over each field's full range (floats are
float32 values, so they survive the wire exactly). STATEFLY_STATE comes from the STM32,
STATEFLY_SUBJECT_POSE from the GAP8, HEARTBEAT from either, each source with its own
sequence numbers, as on the real link.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from link.dialect import statefly as mavlink
from link.encoder import Encoder
from link.ids import GAP8_COMPONENT, STM32_COMPONENT, SYSTEM_ID
from link.signing import SigningKey

#: Signing clock of generated streams: 2026-01-01T00:00:00Z, so signed vectors are
#: reproducible (timestamps then advance one tick per frame).
VECTOR_EPOCH_UNIX_NS = 1_767_225_600 * 1_000_000_000

_INT_TYPES = {
    "uint8_t": np.uint8, "int8_t": np.int8, "uint16_t": np.uint16, "int16_t": np.int16,
    "uint32_t": np.uint32, "int32_t": np.int32, "uint64_t": np.uint64, "int64_t": np.int64,
}
_FLOAT_TYPES = {"float": np.float32, "double": np.float64}

MESSAGE_CLASSES: tuple[type, ...] = tuple(
    mavlink.mavlink_map[msgid] for msgid in sorted(mavlink.mavlink_map))


def _check_scalar_fields(cls: type) -> None:
    if any(length != 0 for length in cls.array_lengths):
        raise NotImplementedError(f"{cls.msgname}: array fields are not generated")


def field_limits(cls: type, which: str) -> dict:
    """Field values of ``cls`` all at their type's minimum (``'min'``) or maximum
    (``'max'``); floats at ±FLT_MAX / ±DBL_MAX."""
    _check_scalar_fields(cls)
    values = {}
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
        info = np.iinfo(_INT_TYPES[ftype]) if ftype in _INT_TYPES else np.finfo(_FLOAT_TYPES[ftype])
        values[name] = (int(info.min) if ftype in _INT_TYPES else float(info.min)) if which == "min" \
            else (int(info.max) if ftype in _INT_TYPES else float(info.max))
    return values


_STRUCT_CODES = {"uint8_t": "B", "int8_t": "b", "uint16_t": "H", "int16_t": "h",
                 "uint32_t": "I", "int32_t": "i", "uint64_t": "Q", "int64_t": "q"}


class _FieldDrawer:
    """Draws all of a message's field values with two generator calls."""

    def __init__(self, cls: type) -> None:
        _check_scalar_fields(cls)
        self.names = cls.fieldnames
        self.int_slots = [i for i, t in enumerate(cls.fieldtypes) if t in _INT_TYPES]
        self.float_slots = [(i, _FLOAT_TYPES[t]) for i, t in enumerate(cls.fieldtypes)
                            if t in _FLOAT_TYPES]
        self.ints = struct.Struct("<" + "".join(_STRUCT_CODES[cls.fieldtypes[i]]
                                                for i in self.int_slots))

    def draw(self, rng: np.random.Generator) -> dict:
        values: list = [None] * len(self.names)
        for slot, value in zip(self.int_slots, self.ints.unpack(rng.bytes(self.ints.size))):
            values[slot] = value
        k = len(self.float_slots)
        if k:
            floats = rng.standard_normal(k) * 10.0 ** rng.integers(-3, 4, size=k)
            for (slot, ftype), value in zip(self.float_slots, floats):
                values[slot] = float(ftype(value))
        return dict(zip(self.names, values))


_DRAWERS: dict[type, _FieldDrawer] = {}


def random_fields(cls: type, rng: np.random.Generator) -> dict:
    """Random values over each integer field's whole range; floats are finite float32 /
    float64 values spread over magnitudes 1e-3..1e3."""
    drawer = _DRAWERS.get(cls)
    if drawer is None:
        drawer = _DRAWERS[cls] = _FieldDrawer(cls)
    return drawer.draw(rng)


def build(encoder: Encoder, cls: type, fields: dict) -> mavlink.MAVLink_message:
    """A message of type ``cls`` made with the generated factory of ``encoder``."""
    factory = getattr(encoder.mav, cls.msgname.lower() + "_encode")
    return factory(**fields)


@dataclass(frozen=True)
class VectorFrame:
    raw: bytes
    name: str
    seq: int
    system_id: int
    component_id: int
    fields: dict


def generate_frames(n: int, seed: int = 0, key: SigningKey | None = None) -> Iterator[VectorFrame]:
    """``n`` frames of every message type in a seeded random order."""
    rng = np.random.default_rng(seed)
    clock = lambda: VECTOR_EPOCH_UNIX_NS  # noqa: E731 - a fixed signing clock
    stm32 = Encoder(SYSTEM_ID, STM32_COMPONENT, key, clock)
    gap8 = Encoder(SYSTEM_ID, GAP8_COMPONENT, key, clock)
    for _ in range(n):
        cls = MESSAGE_CLASSES[int(rng.integers(len(MESSAGE_CLASSES)))]
        if cls.msgname == "STATEFLY_STATE":
            encoder = stm32
        elif cls.msgname == "STATEFLY_SUBJECT_POSE":
            encoder = gap8
        else:
            encoder = stm32 if rng.random() < 0.5 else gap8
        fields = random_fields(cls, rng)
        seq = encoder.mav.seq
        raw = encoder.encode(build(encoder, cls, fields))
        yield VectorFrame(raw, cls.msgname, seq, SYSTEM_ID, encoder.mav.srcComponent, fields)
