"""``flightlog export`` on synthetic flights: the CSV grid holds the logged values, the
tlog holds the link's frames at their arrival times (read back by pymavlink)."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from link.dialect import statefly as mavlink
from log import foxglove, schemas
from log.reader import read_messages
from tests.tools.flightlog_helpers import (
    MS,
    Q0,
    flight_meta,
    mavutil_messages,
    prediction,
    read_csv,
    run_json,
    truth,
    write_log,
)


@pytest.mark.process
def test_csv_export_holds_the_logged_values_on_the_grid(tmp_path: Path, capsys) -> None:
    messages = []
    for i in range(1, 51):  # 10 ms: /truth/drone on every grid point
        t = i * 10 * MS
        messages.append(("/truth/drone", t, foxglove.pose_in_frame(
            t, "world", (0.1 * i + 1 / 3, -0.2, 1.0 + i / 7), Q0)))
        if i <= 20:  # a target that stops at 200 ms: held for 2 intervals, then empty
            messages.append(("/follow/target", t, foxglove.pose_in_frame(
                t, "world", (i / 3, 0.0, 1.2), Q0)))
    for i in range(1, 21):  # 40 Hz range: held between its samples
        t = i * 25 * MS
        messages.append(("/sensors/range", t, {"t_ns": t, "distance_m": 0.5 + i / 9}))
    for b in range(30):  # IMU batches of 10 samples at 1 kHz, logged at the last one
        times = [(10 * b + j + 1) * MS for j in range(10)]
        messages.append(("/sensors/imu", times[-1], {
            "t_ns": times, "gyro": [[t / MS / 3, 0.0, -j / 7] for j, t in enumerate(times)],
            "accel": [[0.0, 0.0, 9.81 + b / 11] for _ in range(10)]}))
    messages.append(("/perception/truth", 21 * MS, truth(21 * MS, (2.0, 0.1, 0.2, 0.3))))
    messages.append(("/perception/prediction", 40 * MS,
                     prediction(21 * MS, (2.1, 0.0, 0.25, 0.1))))
    messages.append(("/events", 300 * MS, foxglove.log_line(
        290 * MS, schemas.LogLevel.WARNING, "hold: no valid pose", "stm32")))
    log = write_log(tmp_path / "x.mcap", flight_meta("stateful"), messages)
    out = tmp_path / "csv"

    report = run_json(capsys, "export", str(log), "--csv", str(out))
    assert report["csv"]["rows"] == {"truth.csv": 50, "control.csv": 50, "sensors.csv": 50,
                                     "perception.csv": 1, "events.csv": 1}
    truth_rows = read_csv(out / "truth.csv")
    logged = {t: m for _, t, m in read_messages(log, "/truth/drone")}
    for row in truth_rows:
        t = int(row["t_ns"])
        p = logged[t]["pose"]["position"]
        assert [float(row[f"/truth/drone.pose.position.{a}"]) for a in "xyz"] == [
            p["x"], p["y"], p["z"]]  # exactly: floats are written in full
        assert float(row["t_s"]) == t / 1e9
    control = {int(r["t_ns"]): r for r in read_csv(out / "control.csv")}
    assert float(control[200 * MS]["/follow/target.pose.position.x"]) == 20 / 3
    assert float(control[220 * MS]["/follow/target.pose.position.x"]) == 20 / 3  # held
    assert control[230 * MS]["/follow/target.pose.position.x"] == ""  # silent > 2 intervals
    sensors = {int(r["t_ns"]): r for r in read_csv(out / "sensors.csv")}
    assert sensors[20 * MS]["/sensors/range.distance_m"] == ""  # before the first sample
    assert float(sensors[60 * MS]["/sensors/range.distance_m"]) == 0.5 + 2 / 9  # from 50 ms
    assert float(sensors[250 * MS]["/sensors/range.distance_m"]) == 0.5 + 10 / 9
    # The IMU sample of 230 ms is the last of batch 22, logged at 230 ms.
    assert float(sensors[230 * MS]["/sensors/imu.gyro[0]"]) == 230 / 3
    assert float(sensors[230 * MS]["/sensors/imu.accel[2]"]) == 9.81 + 22 / 11
    assert int(sensors[230 * MS]["/sensors/imu.t_ns"]) == 230 * MS
    assert sensors[400 * MS]["/sensors/imu.t_ns"] == ""  # the IMU stopped at 300 ms
    assert "/truth/drone.timestamp.sec" not in truth_rows[0]  # the grid is the time
    (frame,) = read_csv(out / "perception.csv")
    assert (frame["capture_time_ns"], frame["received_ns"], frame["x"], frame["truth_x"],
            frame["valid"]) == (str(21 * MS), str(40 * MS), "2.1", "2.0", "true")
    (event,) = read_csv(out / "events.csv")
    assert (event["t_ns"], event["level"], event["message"]) == (
        str(290 * MS), "WARNING", "hold: no valid pose")


def _frames_and_noise() -> tuple[list[bytes], bytes]:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    state = mav.statefly_state_encode(123_000, 0.1, -0.05, 1.0, 0.0, 0.0, 0.0, 0.2, 0.0, 0.0)
    heartbeat = mav.heartbeat_encode(2, 0, 0, 0, 4)
    return [bytes(state.pack(mav)), bytes(heartbeat.pack(mav))], b"\x00\xfd\x07garbage"


@pytest.mark.process
def test_tlog_export_writes_the_frames_at_their_arrival_times(tmp_path: Path, capsys,
                                                              monkeypatch) -> None:
    (state, heartbeat), noise = _frames_and_noise()
    stream = state + noise + heartbeat
    split = len(state) + len(noise) + 5  # the heartbeat straddles two /link/raw messages
    first, second = stream[:split], stream[split:]
    chunks = [(first, [len(state), len(first) - len(state)], [10 * MS, 12 * MS]),
              (second, [len(second)], [25 * MS + 777])]
    messages = [("/link/raw", arrivals[-1] + MS, {
        "direction": "stm32_to_gap8", "data": data, "chunk_sizes": sizes,
        "arrival_ns": arrivals}) for data, sizes, arrivals in chunks]
    log = write_log(tmp_path / "raw.mcap", flight_meta("stateful"), messages)
    out = tmp_path / "link.tlog"

    report = run_json(capsys, "export", str(log), "--tlog", str(out))
    assert report["tlog"]["frames"] == 2
    assert report["tlog"]["bytes_discarded"] == {"stm32_to_gap8": len(noise)}
    data = out.read_bytes()
    # 8-byte big-endian µs, then the frame, twice: the state's last byte arrived at 10 ms,
    # the heartbeat's at 25.000777 ms (µs floor).
    assert data == struct.pack(">Q", 10_000) + state + struct.pack(">Q", 25_000) + heartbeat
    decoded = mavutil_messages(out, monkeypatch)
    assert [(m.get_type(), round(m._timestamp * 1e6)) for m in decoded] == [
        ("STATEFLY_STATE", 10_000), ("HEARTBEAT", 25_000)]
    assert decoded[0].time_usec == 123_000 and decoded[0].vx == pytest.approx(0.2)
