"""Timing, queuing, faults and determinism of the simulated UART."""

import numpy as np
import pytest

from link.wire import SimWire, WireFaults

BAUDS = [115_200, 576_000, 9_600]


def ceil_div(a, b):
    return -(-a // b)


@pytest.mark.parametrize("baud", BAUDS)
@pytest.mark.parametrize("length", [1, 12, 40, 280])
def test_frame_arrives_complete_at_t_plus_length_times_10_over_baud(baud, length):
    t = 1_234_567
    wire = SimWire(baud, start_ns=t)
    wire.a.write(bytes(length))
    due = t + ceil_div(length * 10 * 10**9, baud)
    wire.advance_to(due - 1)
    first = wire.b.read()
    assert len(first) < length
    wire.advance_to(due)
    assert len(first) + len(wire.b.read()) == length


def test_each_byte_arrives_on_its_own_bit_time():
    wire = SimWire(115_200)
    wire.a.write(bytes(10))
    wire.advance_to(10**9)
    (times, data), = wire.b.read_timed()
    expected = [ceil_div(k * 10 * 10**9, 115_200) for k in range(1, 11)]
    assert times.tolist() == expected and len(data) == 10


def test_a_burst_larger_than_the_line_queues_instead_of_vanishing():
    wire = SimWire(115_200)
    burst = bytes(range(256)) * 40  # 10 kB: ~0.9 s of line time
    wire.a.write(burst)
    wire.advance_to(10**8)  # after 0.1 s only part has arrived
    early = wire.b.read()
    assert 0 < len(early) < len(burst)
    # A later write queues behind the burst.
    wire.a.write(b"\xaa")
    done = ceil_div((len(burst) + 1) * 10 * 10**9, 115_200)
    wire.advance_to(done - 1)
    middle = wire.b.read()
    wire.advance_to(done)
    assert early + middle + wire.b.read() == burst + b"\xaa"


def test_directions_are_independent():
    wire = SimWire(115_200)
    wire.a.write(b"ab")
    wire.b.write(b"xyz")
    wire.advance_to(10**7)
    assert wire.b.read() == b"ab" and wire.a.read() == b"xyz"


def test_cuts_drop_exactly_what_falls_inside_them():
    byte_ns = 10 * 10**9 / 115_200
    cut = (int(100 * byte_ns), int(200 * byte_ns))
    wire = SimWire(115_200, WireFaults(cuts=(cut,)))
    wire.a.write(bytes(range(256)))
    wire.advance_to(10**9)
    chunks = wire.b.read_timed()
    times = np.concatenate([t for t, _ in chunks])
    data = b"".join(d for _, d in chunks)
    all_times = np.array([ceil_div(k * 10 * 10**9, 115_200) for k in range(1, 257)])
    kept = (all_times < cut[0]) | (all_times >= cut[1])
    assert times.tolist() == all_times[kept].tolist()
    assert data == bytes(np.arange(256, dtype=np.uint8)[kept])
    assert wire.a_to_b.bytes_lost == int((~kept).sum())


def test_extra_latency_delays_every_byte():
    wire = SimWire(115_200, WireFaults(extra_latency_ns=5_000_000))
    wire.a.write(b"hello")
    line = ceil_div(5 * 10 * 10**9, 115_200)
    wire.advance_to(line + 5_000_000 - 1)
    assert len(wire.b.read()) == 4
    wire.advance_to(line + 5_000_000)
    assert wire.b.read() == b"o"


def _run(seed: int, faults: WireFaults):
    wire = SimWire(115_200, faults, seed)
    rng = np.random.default_rng(123)
    for _ in range(200):
        wire.a.write(rng.bytes(int(rng.integers(1, 60))))
        wire.advance_to(wire.now_ns + 2_000_000)
    wire.advance_to(wire.now_ns + 10**9)
    return [(t.tolist(), d) for t, d in wire.b.read_timed()]


FAULTS = WireFaults(bit_error_rate=1e-3, byte_drop_prob=1e-3, burst_prob=1e-3,
                    cuts=((50_000_000, 60_000_000),), extra_latency_ns=1000)


def test_read_chunks_gives_each_chunks_last_arrival_as_read_timed_does():
    def reads(method: str):
        wire = SimWire(115_200, FAULTS, 7)
        rng = np.random.default_rng(5)
        out = []
        for _ in range(300):  # reads between writes: many chunks split part-way
            wire.a.write(rng.bytes(int(rng.integers(1, 60))))
            wire.advance_to(wire.now_ns + int(rng.integers(0, 4_000_000)))
            out += getattr(wire.b, method)()
        return out

    timed = reads("read_timed")
    assert len(timed) > 300 and any(len(t) < 2 for t, _ in timed)
    assert reads("read_chunks") == [(int(t[-1]), d) for t, d in timed]


def test_same_seed_same_traffic_same_delivery():
    assert _run(7, FAULTS) == _run(7, FAULTS)
    assert _run(7, FAULTS) != _run(8, FAULTS)


def test_bit_error_rate_matches_what_was_asked():
    ber = 1e-3
    wire = SimWire(115_200, WireFaults(bit_error_rate=ber), seed=1)
    sent = bytes(200_000)
    wire.a.write(sent)
    wire.advance_to(10**11)
    received = np.frombuffer(wire.b.read(), np.uint8)
    flipped = int(np.unpackbits(received).sum())
    n_bits = len(sent) * 8
    sigma = (n_bits * ber) ** 0.5
    assert abs(flipped - n_bits * ber) < 5 * sigma


def test_byte_drop_probability_matches_what_was_asked():
    wire = SimWire(115_200, WireFaults(byte_drop_prob=0.01), seed=2)
    wire.a.write(bytes(100_000))
    wire.advance_to(10**11)
    lost = 100_000 - len(wire.b.read())
    assert abs(lost - 1000) < 5 * 1000 ** 0.5


def test_time_never_runs_backwards():
    wire = SimWire(115_200, start_ns=100)
    with pytest.raises(ValueError):
        wire.advance_to(99)


@pytest.mark.parametrize("kwargs", [{"bit_error_rate": 1.5}, {"byte_drop_prob": -0.1},
                                    {"burst_len": 0}, {"cuts": ((5, 1),)},
                                    {"extra_latency_ns": -1}])
def test_bad_fault_settings_are_refused(kwargs):
    with pytest.raises(ValueError):
        WireFaults(**kwargs)
