"""``tools.loops``: the margin function on textbook loops, the hover plant against the
SITL's own motor model, the firmware-default margins, and the ``loopcheck`` command."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import control as ct
import pytest

from flight.controller.gains import ControllerGains
from sitl.airframe import AirframeParams
from sitl.motors import Motors
from tools.loops import (
    HoverPlant,
    LoopModel,
    LoopResult,
    analyse_all,
    build_loops,
    main,
    margins,
    pade_delay,
)
from tools.loops_cli import apply_gain

# The firmware's defaults: its rate-loop D filter is off (ATTITUDE_RATE_LPF_ENABLE false
# in attitude_pid_controller.c); ControllerGains() has it at 20 Hz.
FIRMWARE = replace(ControllerGains(), rate_d_filter_hz=0.0)

# Measured with tools.loops on the default airframe and FIRMWARE (crossover rad/s,
# gain margin dB, phase margin deg).
EXPECTED = {
    ("roll", "rate"): (107.30, 10.4, 45.8),
    ("roll", "attitude"): (6.21, 25.9, 81.1),
    ("roll", "velocity"): (3.92, 21.1, 53.4),
    ("roll", "position"): (2.13, 8.2, 61.2),
    ("pitch", "rate"): (106.82, 10.4, 45.9),
    ("pitch", "attitude"): (6.21, 25.9, 81.1),
    ("pitch", "velocity"): (3.92, 21.0, 53.4),
    ("pitch", "position"): (2.13, 8.2, 61.2),
    ("yaw", "rate"): (17.56, 23.2, 67.5),
    ("yaw", "attitude"): (6.34, 33.6, 90.1),
    ("z", "velocity"): (8.44, 27.7, 74.5),
    ("z", "position"): (2.12, 25.2, 69.5),
}


@pytest.fixture(scope="module")
def firmware_results() -> dict[tuple[str, str], LoopResult]:
    return {(r.axis, r.loop): r for r in analyse_all(FIRMWARE)}


def by_loop(results: list[LoopResult], axis: str, loop: str) -> LoopResult:
    return next(r for r in results if (r.axis, r.loop) == (axis, loop))


# --- the margin function against answers computed by hand -----------------------------

def test_integrator_with_first_order_lag() -> None:
    # L = 1/(s(s+1)): |L| = 1 at ω² = (√5 − 1)/2; PM = 90° − atan(ω); no phase crossover.
    wc = math.sqrt((math.sqrt(5.0) - 1.0) / 2.0)
    m = margins(ct.tf([1.0], [1.0, 1.0, 0.0]))
    assert m.crossover_rad_s == pytest.approx(wc, rel=1e-6)
    assert m.phase_margin_deg == pytest.approx(90.0 - math.degrees(math.atan(wc)), abs=1e-4)
    assert m.gain_margin_db == math.inf


def test_integrator_with_delay() -> None:
    # L = K·e^(−sT)/s: ωc = K, PM = 90° − K·T in degrees; phase −180° at ω = π/(2T),
    # where |L| = 2KT/π. A 6th-order Padé is exact to ~1e-6 rad at ωT = π/2.
    k, delay = 10.0, 0.02
    m = margins(ct.tf([k], [1.0, 0.0]) * pade_delay(delay, 6))
    assert m.crossover_rad_s == pytest.approx(k, rel=1e-6)
    assert m.phase_margin_deg == pytest.approx(90.0 - math.degrees(k * delay), abs=1e-3)
    assert m.gain_margin_db == pytest.approx(-20.0 * math.log10(2 * k * delay / math.pi),
                                             abs=1e-3)


@pytest.mark.parametrize("k", [4.0, 10.0])
def test_triple_lag(k: float) -> None:
    # L = K/(s+1)³: phase −180° at ω = √3 with |L| = K/8; |L| = 1 at 1 + ω² = K^(2/3).
    # K = 10 is past the limit K = 8: both margins negative.
    wc = math.sqrt(k ** (2.0 / 3.0) - 1.0)
    m = margins(ct.tf([k], [1.0, 3.0, 3.0, 1.0]))
    assert m.gain_margin_db == pytest.approx(20.0 * math.log10(8.0 / k), abs=1e-6)
    assert m.crossover_rad_s == pytest.approx(wc, rel=1e-6)
    assert m.phase_margin_deg == pytest.approx(180.0 - 3.0 * math.degrees(math.atan(wc)),
                                               abs=1e-4)
    assert (m.phase_margin_deg > 0.0) == (k < 8.0)


def test_agrees_with_python_control_on_the_rate_loop() -> None:
    loop = build_loops(FIRMWARE)[0]
    gm, pm, _, _, wgc, _ = ct.stability_margins(loop.open_loop)
    m = margins(loop.open_loop)
    assert m.gain_margin_db == pytest.approx(20.0 * math.log10(gm), abs=0.01)
    assert m.phase_margin_deg == pytest.approx(pm, abs=0.01)
    assert m.crossover_rad_s == pytest.approx(wgc, rel=1e-4)


# --- the hover plant against the SITL motors ---------------------------------------------

def test_hover_plant_matches_the_sitl_motors() -> None:
    params = AirframeParams()
    hp = HoverPlant.from_airframe(params)
    motors = Motors(params.motors)
    assert hp.hover_pwm == 41790  # solved by hand from the thrust curve for m·g/4
    assert 4.0 * motors.steady_thrust(hp.hover_pwm) == pytest.approx(0.033 * 9.80665,
                                                                     rel=1e-4)
    # Legacy mixer about hover with a roll, pitch, yaw command of 200 raw, torque from the
    # SITL's motor positions and yaw arms by finite differences.
    t, c = hp.hover_pwm, 200

    def torques(r: int, p: int, y: int) -> tuple[float, float, float, float]:
        pwm = (t - r // 2 + p // 2 + y, t - r // 2 - p // 2 - y,
               t + r // 2 - p // 2 + y, t + r // 2 + p // 2 - y)
        f = [motors.steady_thrust(x) for x in pwm]
        pos = params.motor_positions_m
        return (sum(q[1] * fi for q, fi in zip(pos, f)), -sum(q[0] * fi for q, fi in zip(pos, f)),
                sum(a * fi for a, fi in zip(motors.yaw_arm_m, f)), sum(f))

    base = torques(0, 0, 0)
    assert torques(c, 0, 0)[0] - base[0] == pytest.approx(hp.roll_torque_nm * c, rel=1e-3)
    assert abs(torques(0, c, 0)[1] - base[1]) == pytest.approx(hp.pitch_torque_nm * c,
                                                                rel=1e-3)
    assert abs(torques(0, 0, c)[2] - base[2]) == pytest.approx(hp.yaw_torque_nm * c,
                                                                rel=1e-3)
    # Central difference: the thrust curve's curvature cancels, as in the mixer's ± pairs.
    up, down = (4.0 * motors.steady_thrust(t + dc) for dc in (c, -c))
    assert (up - down) / 2.0 == pytest.approx(hp.thrust_n * c, rel=1e-4)
    assert hp.motor_tau_s == pytest.approx(0.01875)


# --- the firmware defaults -------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("key", list(EXPECTED))
def test_firmware_default_margins(firmware_results, key: tuple[str, str]) -> None:
    wc, gm, pm = EXPECTED[key]
    r = firmware_results[key]
    assert r.ok
    assert r.crossover_rad_s == pytest.approx(wc, rel=0.02)
    assert r.gain_margin_db == pytest.approx(gm, abs=0.5)
    assert r.phase_margin_deg == pytest.approx(pm, abs=1.0)


@pytest.mark.slow
def test_firmware_default_steps(firmware_results) -> None:
    rate = firmware_results[("roll", "rate")]
    assert rate.rise_time_s == pytest.approx(0.0166, abs=0.001)
    assert rate.overshoot_pct == pytest.approx(8.3, abs=1.0)
    vz = firmware_results[("z", "velocity")]
    assert vz.rise_time_s == pytest.approx(0.175, abs=0.01)
    assert vz.overshoot_pct == pytest.approx(5.7, abs=1.0)
    # Each loop is slower than the one it wraps.
    for axis in ("roll", "pitch"):
        rises = [firmware_results[(axis, lp)].rise_time_s
                 for lp in ("rate", "attitude", "velocity", "position")]
        assert rises == sorted(rises)


# --- destabilised loops are detected -------------------------------------------------

@pytest.mark.slow
def test_rate_kp_times_20_is_unstable() -> None:
    gains = apply_gain(FIRMWARE, "roll_rate.kp=x20")
    assert gains.roll_rate.kp == pytest.approx(20.0 * FIRMWARE.roll_rate.kp)
    results = analyse_all(gains)
    rate = by_loop(results, "roll", "rate")
    assert not rate.stable and not rate.ok
    assert rate.gain_margin_db < 0.0 and rate.phase_margin_deg < 0.0
    assert math.isnan(rate.rise_time_s)
    outer = by_loop(results, "roll", "attitude")
    assert not outer.stable and not outer.inner_stable
    assert by_loop(results, "pitch", "rate").ok   # only roll was changed


@pytest.mark.slow
def test_ten_ms_extra_delay_is_unstable() -> None:
    rate = by_loop(analyse_all(FIRMWARE, model=LoopModel(extra_delay_s=0.010)), "roll", "rate")
    assert not rate.stable
    assert rate.phase_margin_deg < 0.0


@pytest.mark.slow
def test_twenty_hz_rate_d_filter_is_unstable() -> None:
    # Found with this tool: a 20 Hz 2nd-order low-pass on the rate loops' D term, near
    # their ~110 rad/s crossover, costs ~50° of phase margin and, with the 80 Hz gyro
    # filter, destabilises them.
    rate = by_loop(analyse_all(replace(FIRMWARE, rate_d_filter_hz=20.0)), "roll", "rate")
    assert not rate.stable
    assert rate.phase_margin_deg == pytest.approx(-4.8, abs=1.0)


# --- the command -----------------------------------------------------------------------

@pytest.mark.slow
def test_check_exit_status(capsys) -> None:
    assert main(["--check", "--gain", "rate_d_filter_hz=0"]) == 0
    assert main(["--check", "--gain", "rate_d_filter_hz=0", "--gain", "roll_rate.kp=x20"]) == 1
    out = capsys.readouterr()
    assert "UNSTABLE" in out.out
    assert "roll rate" in out.err


def test_bad_gain_is_a_usage_error() -> None:
    for spec in ("nope.kp=1", "roll_rate.kq=1", "roll_rate=1", "roll_rate.kp"):
        with pytest.raises(SystemExit) as exc:
            main(["--gain", spec])
        assert exc.value.code == 2


@pytest.mark.slow
def test_json(capsys) -> None:
    assert main(["--json", "--gain", "rate_d_filter_hz=0"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [(r["axis"], r["loop"]) for r in rows] == list(EXPECTED)
    assert set(rows[0]) == {"axis", "loop", "crossover_rad_s", "crossover_hz",
                            "gain_margin_db", "phase_margin_deg", "rise_time_s",
                            "overshoot_pct", "stable", "inner_stable"}
    assert rows[0]["phase_margin_deg"] == pytest.approx(EXPECTED[("roll", "rate")][2], abs=1.0)
    assert rows[0]["crossover_hz"] == pytest.approx(rows[0]["crossover_rad_s"] / (2 * math.pi))


@pytest.mark.slow
def test_plots(tmp_path, capsys) -> None:
    assert main(["--plot", str(tmp_path / "out")]) == 0
    names = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert names == sorted(f"{kind}_{axis}.png" for kind in ("bode", "step")
                           for axis in ("roll", "pitch", "yaw", "z"))
    for p in (tmp_path / "out").iterdir():
        data = p.read_bytes()
        assert data.startswith(b"\x89PNG\r\n\x1a\n") and len(data) > 10_000
