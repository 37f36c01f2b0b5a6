"""``linktest``: every subcommand's happy path and its bad-input errors."""

import json
import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
import serial

from link.cli import main
from link.encoder import Encoder
from link.transport import PtyPair

ROOT = Path(__file__).resolve().parents[2]
SUBCOMMANDS = ["loopback", "generate", "decode", "sniff", "bench", "keygen"]


def linktest(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "link.cli", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)


def run_json(capsys, *args: str):
    code = main(list(args))
    return code, json.loads(capsys.readouterr().out)


@pytest.fixture
def key_file(tmp_path):
    path = tmp_path / "link.key"
    path.write_bytes(bytes(range(32)))
    return path


@pytest.mark.slow
@pytest.mark.process
@pytest.mark.parametrize("command", [None] + SUBCOMMANDS)
def test_help(command):
    result = linktest(*([command] if command else []), "--help")
    assert result.returncode == 0
    assert "usage: linktest" in result.stdout


@pytest.mark.process
def test_loopback_sim_clean(capsys):
    code, report = run_json(capsys, "loopback", "sim://", "--frames", "500", "--json")
    assert code == 0
    assert report["frames_sent"] == report["frames_received"] == 500
    assert report["lost"] == report["corrupt_accepted"] == 0
    assert report["time_base"] == "simulated"
    # Back-to-back frames fill the line: 115200 baud carries 11.52 kB/s.
    assert report["throughput_bytes_s"] == pytest.approx(11_520, rel=0.01)


@pytest.mark.slow
@pytest.mark.process
def test_loopback_sim_at_1e4_ber_over_100000_frames_accepts_no_corrupted_frame(capsys):
    code, report = run_json(capsys, "loopback", "sim://", "--frames", "100000",
                            "--ber", "1e-4", "--json")
    assert code == 0
    assert report["corrupt_accepted"] == 0
    assert report["stats"]["crc_errors"] > 1000  # the faults really were there
    assert report["frames_received"] + report["lost"] == 100_000


@pytest.mark.process
def test_loopback_sim_signed_with_faults_and_a_cut(capsys, key_file):
    code, report = run_json(capsys, "loopback", "sim://", "--frames", "2000", "--baud", "576000",
                            "--drop", "1e-3", "--cut", "0.5:0.6", "--latency-ms", "2",
                            "--sign-key", str(key_file), "--json")
    assert code == 0
    assert report["corrupt_accepted"] == 0
    assert 0 < report["lost"] < 2000
    assert report["latency_ms_median"] > 2.0


@pytest.mark.process
@pytest.mark.parametrize("url", ["loop://", "pty"])
def test_loopback_real_transports(capsys, url):
    code, report = run_json(capsys, "loopback", url, "--frames", "300", "--json")
    assert code == 0
    assert report["frames_received"] == 300 and report["time_base"] == "wall"


@pytest.mark.slow
@pytest.mark.process
def test_loopback_software_faults_on_a_real_transport(capsys):
    code, report = run_json(capsys, "loopback", "loop://", "--frames", "2000",
                            "--ber", "1e-3", "--json")
    assert code == 0 and report["corrupt_accepted"] == 0 and report["lost"] > 0


def test_loopback_text_report(capsys):
    assert main(["loopback", "sim://", "--frames", "50"]) == 0
    out = capsys.readouterr().out
    assert "sent 50  received 50  lost 0  corrupt-accepted 0" in out


@pytest.mark.slow
def test_generate_then_decode_round_trips_100000_frames(tmp_path, capsys):
    out = tmp_path / "vectors.bin"
    assert main(["generate", "--frames", "100000", "--seed", "3", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["decode", str(out), "--expect", str(out) + ".json", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "frames 100000  crc errors 0" in text
    assert "expected 100000  matched 100000  mismatched 0  missing 0  unexpected 0" in text


def test_generate_is_reproducible_and_the_sidecar_describes_each_frame(tmp_path):
    a, b = tmp_path / "a.bin", tmp_path / "b.bin"
    for path in (a, b):
        assert main(["generate", "--frames", "200", "--seed", "9", "--out", str(path)]) == 0
    assert a.read_bytes() == b.read_bytes()
    sidecar = json.loads(Path(str(a) + ".json").read_text())
    data = a.read_bytes()
    assert {r["name"] for r in sidecar["frames"]} == {"HEARTBEAT", "STATEFLY_STATE",
                                                     "STATEFLY_SUBJECT_POSE"}
    for record in sidecar["frames"]:
        frame = data[record["offset"]:record["offset"] + record["length"]]
        assert frame[0] == 0xFD and frame[4] == record["seq"]


@pytest.mark.process
def test_decode_json_schema(tmp_path, capsys):
    out = tmp_path / "v.bin"
    main(["generate", "--frames", "20", "--out", str(out)])
    capsys.readouterr()
    code, decoded = run_json(capsys, "decode", str(out), "--json")
    assert code == 0
    assert set(decoded) == {"frames", "stats"}
    assert len(decoded["frames"]) == 20
    assert set(decoded["frames"][0]) == {"offset", "name", "seq", "fields"}
    assert {"frames_ok", "crc_errors", "bytes_discarded", "resyncs", "signature_rejects",
            "seq_gaps"} <= set(decoded["stats"])


@pytest.mark.process
def test_decode_truncated_capture_keeps_every_whole_frame(tmp_path, capsys):
    out = tmp_path / "v.bin"
    main(["generate", "--frames", "50", "--out", str(out)])
    out.write_bytes(out.read_bytes()[:-7])
    capsys.readouterr()
    code, decoded = run_json(capsys, "decode", str(out), "--json")
    assert code == 0 and len(decoded["frames"]) == 49


@pytest.mark.process
def test_decode_signed_capture_needs_the_right_key(tmp_path, capsys, key_file):
    out = tmp_path / "signed.bin"
    main(["generate", "--frames", "40", "--sign-key", str(key_file), "--out", str(out)])
    capsys.readouterr()
    _, good = run_json(capsys, "decode", str(out), "--sign-key", str(key_file), "--json")
    assert good["stats"]["frames_ok"] == 40
    wrong = tmp_path / "wrong.key"
    wrong.write_bytes(bytes(32))
    _, bad = run_json(capsys, "decode", str(out), "--sign-key", str(wrong), "--json")
    assert bad["stats"]["frames_ok"] == 0 and bad["stats"]["signature_rejects"] == 40


def test_decode_expect_reports_a_mismatch(tmp_path, capsys):
    a, b = tmp_path / "a.bin", tmp_path / "b.bin"
    main(["generate", "--frames", "30", "--seed", "1", "--out", str(a)])
    main(["generate", "--frames", "30", "--seed", "2", "--out", str(b)])
    assert main(["decode", str(a), "--expect", str(b) + ".json", "--quiet"]) == 1


@pytest.mark.process
def test_sniff_decodes_live_frames_from_a_port():
    pty = PtyPair()
    proc = subprocess.Popen([sys.executable, "-m", "link.cli", "sniff", pty.slave_path,
                             "--count", "5"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=ROOT)
    encoder = Encoder(1, 1)
    deadline = time.monotonic() + 30
    try:
        # The sniffer flushes its input when it opens the port: keep sending until it has 5.
        while proc.poll() is None and time.monotonic() < deadline:
            pty.master.write(encoder.encode(encoder.mav.heartbeat_encode(1, 2, 3, 4, 5)))
            time.sleep(0.01)
        out, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
        pty.close()
    assert proc.returncode == 0
    lines = out.strip().splitlines()
    assert len(lines) == 5 and all(" HEARTBEAT seq=" in line for line in lines)
    assert "frames 5" in err


@pytest.mark.process
def test_bench_json_keys_and_loss_comparison(capsys):
    code, result = run_json(capsys, "bench", "--frames", "2000", "--repeats", "1", "--json")
    assert code == 0
    assert {"ours_mb_s", "pymavlink_mb_s", "ratio", "lost_per_corruption_ours",
            "lost_per_corruption_pymavlink"} <= set(result)
    assert result["ratio"] == pytest.approx(result["ours_mb_s"] / result["pymavlink_mb_s"])
    assert result["lost_per_corruption_ours"] < result["lost_per_corruption_pymavlink"]


@pytest.mark.process
def test_keygen_writes_a_private_key_and_never_overwrites(tmp_path):
    path = tmp_path / "new.key"
    assert main(["keygen", "--out", str(path)]) == 0
    assert len(path.read_bytes()) == 32
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    before = path.read_bytes()
    result = linktest("keygen", "--out", str(path))
    assert result.returncode == 2 and path.read_bytes() == before


def _assert_clean_error(result: subprocess.CompletedProcess, fragment: str) -> None:
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("linktest: error: ")
    assert fragment in lines[0]


@pytest.mark.slow
@pytest.mark.process
def test_bad_inputs_give_one_line_and_exit_2(tmp_path):
    _assert_clean_error(linktest("loopback", "nope://x"), "unknown URL scheme")
    _assert_clean_error(linktest("loopback", "/dev/ttyStateFlyMissing"), "cannot open")
    _assert_clean_error(linktest("sniff", "/dev/ttyStateFlyMissing"), "cannot open")
    _assert_clean_error(linktest("decode", str(tmp_path / "absent.bin")), "cannot read")
    _assert_clean_error(linktest("decode", str(tmp_path)), "cannot read")
    short_key = tmp_path / "short.key"
    short_key.write_bytes(b"\x00" * 16)
    _assert_clean_error(linktest("loopback", "sim://", "--sign-key", str(short_key)), "16 bytes")
    _assert_clean_error(linktest("loopback", "sim://", "--sign-key", str(tmp_path / "nokey")),
                        "not found")
    _assert_clean_error(linktest("generate", "--frames", "5", "--out",
                                 str(tmp_path / "no" / "dir" / "f.bin")), "cannot write")
    _assert_clean_error(linktest("loopback", "loop://", "--cut", "1:2"), "simulated wire")


@pytest.mark.slow
@pytest.mark.process
def test_busy_port_is_a_clean_error():
    pty = PtyPair()
    holder = serial.Serial(pty.slave_path, exclusive=True)
    try:
        _assert_clean_error(linktest("sniff", pty.slave_path, "--count", "1"), "lock")
        _assert_clean_error(linktest("loopback", pty.slave_path, "--frames", "1"), "lock")
    finally:
        holder.close()
        pty.close()


@pytest.mark.slow
@pytest.mark.process
def test_argument_errors_exit_2():
    result = linktest("loopback", "sim://", "--ber", "2")
    assert result.returncode == 2 and "probability" in result.stderr
    result = linktest("generate", "--frames", "3", "--seed", "-1", "--out", "unused.bin")
    assert result.returncode == 2 and "non-negative" in result.stderr
    assert "Traceback" not in result.stderr
