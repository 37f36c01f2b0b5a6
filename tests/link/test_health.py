"""Link up/down from the arrival of valid frames."""

from link.endpoint import Endpoint
from link.health import LinkHealth
from link.wire import SimWire


def test_down_until_first_frame_then_up_then_down_after_timeout():
    health = LinkHealth(750_000_000)
    assert not health.is_up(0)
    health.frame_received(1_000)
    assert health.is_up(1_000)
    assert health.is_up(1_000 + 749_999_999)
    assert not health.is_up(1_000 + 750_000_000)
    health.frame_received(2 * 10**9)
    assert health.is_up(2 * 10**9)


def test_endpoint_health_follows_the_wire_in_simulated_time():
    wire = SimWire(115_200)
    now = lambda: wire.now_ns  # noqa: E731
    stm32 = Endpoint(wire.a, system_id=1, component_id=1, clock=now)
    gap8 = Endpoint(wire.b, system_id=1, component_id=191, clock=now)
    assert not gap8.is_up()
    stm32.send_heartbeat()
    wire.advance_to(10_000_000)
    assert len(gap8.poll()) == 1 and gap8.is_up()
    wire.advance_to(10_000_000 + 749_000_000)
    assert gap8.is_up()
    wire.advance_to(10_000_000 + 750_000_000)
    gap8.poll()
    assert not gap8.is_up()
    # Garbage is not a valid frame: the link stays down.
    wire.a.write(b"\xfd\x05\x00garbage")
    wire.advance_to(wire.now_ns + 10_000_000)
    gap8.poll()
    assert not gap8.is_up()
    stm32.send_heartbeat()
    wire.advance_to(wire.now_ns + 10_000_000)
    gap8.poll()
    assert gap8.is_up()
