"""Strict dataclass configs from TOML tables."""

from dataclasses import dataclass, field

import pytest

from sitl.config import ConfigError, from_dict, to_dict


@dataclass(frozen=True)
class Inner:
    rate_hz: float = 100.0
    enabled: bool = True

    def __post_init__(self):
        if self.rate_hz <= 0:
            raise ValueError(f"rate_hz must be positive, got {self.rate_hz}")


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    count: int = 3
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    windows: tuple[tuple[float, float], ...] = ()
    inner: Inner = field(default_factory=Inner)
    note: str | None = None


def test_defaults_and_overrides():
    cfg = from_dict(Outer, {"count": 5, "start": [1, 2, 3], "inner": {"rate_hz": 40},
                            "windows": [[1, 2], [3, 4.5]]})
    assert cfg == Outer(count=5, start=(1.0, 2.0, 3.0), inner=Inner(rate_hz=40.0),
                        windows=((1.0, 2.0), (3.0, 4.5)))
    assert from_dict(Outer, to_dict(cfg)) == cfg


@pytest.mark.parametrize("data, message", [
    ({"cuont": 1}, "cuont: unknown key"),
    ({"inner": {"rate_hx": 1}}, "[inner] rate_hx: unknown key"),
    ({"count": 1.5}, "count: expected an integer"),
    ({"count": True}, "count: expected an integer"),
    ({"start": [1, 2]}, "start: expected 3 values"),
    ({"inner": {"enabled": 1}}, "[inner] enabled: expected true or false"),
    ({"inner": {"rate_hz": -1}}, "[inner]: rate_hz must be positive"),
    ({"inner": 3}, "inner: expected a table"),
    ({"windows": [[1, "a"]]}, "expected a finite number"),
])
def test_errors_name_the_key(data, message):
    with pytest.raises(ConfigError) as info:
        from_dict(Outer, data)
    assert message in str(info.value)
