"""``viper-sim hil``: starts, reports, stops after --duration; bad values exit 2 with one sentence."""

import numpy as np
from hil_peers import ArduPilotPeer

from viper_sim.cli import main


def test_hil_px4_runs_without_an_autopilot_and_reports(capsys):
    rc = main(["hil", "--autopilot", "px4", "--count", "2", "--airframe", "x500", "--duration", "0.2",
               "--port-base", "4770", "--status-every", "0.05", "--noise", "off"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "px4[0] listening on tcp:127.0.0.1:4770 (lockstep)" in out and "tcp:127.0.0.1:4771" in out
    assert "px4[1]" in out and "waiting" in out and "late=0" in out


def test_hil_ardupilot_with_a_peer(capsys):
    peer = ArduPilotPeer(19022, np.array([0.0, 0.0, -0.5]), frames=1200, rate_hz=1200, arm_at_s=100.0).start()
    try:
        rc = main(["hil", "--autopilot", "ardupilot", "--airframe", "x500", "--duration", "0.5",
                   "--port-base", "19022", "--status-every", "0"])
    finally:
        peer.stop()
    out = capsys.readouterr().out
    assert rc == 0 and "ardupilot[0] udp:127.0.0.1:19022" in out and "t=   0.50s connected" in out
    assert len(peer.replies) >= 600


def test_hil_bad_values_exit_2(capsys):
    assert main(["hil", "--autopilot", "px4", "--count", "0"]) == 2
    assert "--count must be an integer in [1, 16]" in capsys.readouterr().err
    assert main(["hil", "--autopilot", "ardupilot", "--realtime"]) == 2
    assert "--realtime is for PX4" in capsys.readouterr().err
    assert main(["hil", "--autopilot", "px4", "--home", "47,8"]) == 2
    assert "--home must be LAT,LON,ALT" in capsys.readouterr().err
    assert main(["hil", "--autopilot", "px4", "--home", "95,8,400", "--duration", "0.1"]) == 2
    assert "home.lat_deg" in capsys.readouterr().err


def test_hil_mission_file_validates():
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "missions" / "hil_px4_sim.yaml"
    assert main(["validate", str(path)]) == 0
