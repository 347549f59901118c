"""The planner service's pure parts and the run/rehearse command lines (no fleet); the
round rules themselves are tested through the machine (tests/planner/mission/test_machine.py)."""

from __future__ import annotations

import numpy as np
import pytest

from fleet_link.registry import ComponentKind, Firmware, VehicleInfo
from hazmodel.scenario import load_scenario
from hazmodel.world_params import world_params
from planner.beliefs import CleanReport
from planner.cli import main
from planner.metrics import final_mae_belief
from planner.mission.flights import flight_deadline_s
from planner.service.config import ServiceConfig, ServiceError, assign_roles, site_positions
from sitl_sim.world import draw_layout


@pytest.mark.parametrize("path,seed", [("missions/scenario1.toml", 0),
                                       ("missions/scenario1.toml", 7),
                                       ("missions/scenario2.toml", 3)])
def test_site_positions_is_the_simulators_layout(path, seed):
    """The planner-side layout draws exactly sitl_sim.world.draw_layout's positions."""
    sc = load_scenario(path)
    ours = site_positions(sc, seed)
    theirs = draw_layout(sc.sites.count, world_params(sc), seed).positions_km
    assert ours.shape == (sc.sites.count, 2)
    assert np.array_equal(ours, theirs)


def _info(sysid: int, kind: ComponentKind) -> VehicleInfo:
    return VehicleInfo(sysid=sysid, compid=1, peer=("127.0.0.1", 1000 + sysid), mav_type=0,
                       autopilot=12, kind=kind, firmware=Firmware.PX4, base_mode=0,
                       custom_mode=0, system_status=3, first_seen=0.0, last_heartbeat=0.0)


def test_roles_by_heartbeat_kind_then_sysid():
    """Multicopters become uav1.. and rovers ugv1.. in sysid order; other components none."""
    infos = [_info(9, ComponentKind.ROVER), _info(4, ComponentKind.MULTICOPTER),
             _info(2, ComponentKind.ROVER), _info(7, ComponentKind.MULTICOPTER),
             _info(250, ComponentKind.OTHER), _info(5, ComponentKind.GENERIC)]
    roles = [(r.name, r.sysid, r.kind) for r in assign_roles(infos)]
    assert roles == [("uav1", 4, "uav"), ("uav2", 7, "uav"), ("ugv1", 2, "ugv"),
                     ("ugv2", 9, "ugv")]


def test_flight_deadline_covers_travel_dwells_and_altitude():
    """A UAV deadline is (km/speed + dwells + climb/descent) x factor + slack; a rover's
    adds its cleaning dwells; longer routes get longer deadlines."""
    sc = load_scenario("missions/scenario1.toml")
    uav = flight_deadline_s(sc, "uav", 1.5, 6, factor=1.0, slack_s=0.0)
    assert uav == pytest.approx(1500 / 10 + 6 * 5 + 2 * 30)
    ugv = flight_deadline_s(sc, "ugv", 2.0, 4, factor=1.5, slack_s=60)
    assert ugv == pytest.approx((2000 / 2 + 4 * 30) * 1.5 + 60)
    assert flight_deadline_s(sc, "ugv", 3.0, 4) > flight_deadline_s(sc, "ugv", 2.0, 4)


def test_final_mae_belief_discounts_sites_reported_clean():
    """Sites reported clean this round count as mu_before - planned (at least 0), the
    others keep the belief after the reports (planner/headless.py's final MAE)."""
    before = np.array([30.0, 20.0, 5.0])
    after = np.array([0.0, 12.0, 0.0])
    reports = [CleanReport(0, 25.0, False, 1), CleanReport(1, 8.0, True, 1),
               CleanReport(2, 10.0, False, 1)]
    assert final_mae_belief(before, after, reports).tolist() == [5.0, 12.0, 0.0]


def test_service_config_rejects_nonsense():
    """A time scale below 1 (the service drives vehicles no slower than real time) or no
    concurrency is a ServiceError; zero attempts are the machine's MissionError."""
    from planner.errors import MissionError
    from planner.mission.data import MissionConfig

    with pytest.raises(ServiceError, match="time_scale must be >= 1"):
        ServiceConfig(mission=MissionConfig(time_scale=0.5))
    with pytest.raises(ServiceError, match="max_concurrency"):
        ServiceConfig(max_concurrency=0)
    with pytest.raises(MissionError, match="attempt counts"):
        MissionConfig(upload_attempts=0)


def test_rehearse_and_run_report_a_bad_scenario_in_one_line(tmp_path, capsys):
    """A broken scenario file: one line on stderr and exit 2, for both commands."""
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \"bad\"\n[fleet]\nuavs = 0\n")
    assert main(["rehearse", str(bad), "--monitor", "none", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fleet.uavs" in err[0]
    assert main(["run", str(tmp_path / "missing.toml"), "--connect", "udpout:127.0.0.1:1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such scenario file" in err[0]


def test_run_rejects_a_bad_connection_string(capsys):
    """``--connect tcp:...`` is a usage error (exit 2, one line)."""
    assert main(["run", "missions/scenario1.toml", "--connect", "tcp:1.2.3.4:5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unsupported scheme" in err[0]


def test_run_with_no_vehicles_fails_cleanly(tmp_path, capsys):
    """Nothing answers on the link: after the discovery timeout, one line and exit 1."""
    path = tmp_path / "tiny.toml"
    path.write_text('name = "tiny"\n[sites]\ncount = 3\n')
    code = main(["run", str(path), "--connect", "udpin:127.0.0.1:0", "--discovery-timeout",
                 "0.3", "--zenoh-listen", _free(), "--out", str(tmp_path / "out")])
    assert code == 1
    assert "found 0 UAV(s) and 0 rover(s)" in capsys.readouterr().err


def _free() -> str:
    from planner.bus.endpoints import free_local_endpoint

    return free_local_endpoint()


def test_reading_values_cross_the_float32_carrier_exactly():
    """A reading's double value survives DEBUG_FLOAT_ARRAY (float32 data) bit for bit:
    the service must feed the belief exactly what the headless engine would."""
    from pymavlink.dialects.v20 import common as m2

    from fleet_link.readings import Reading as Wire
    from fleet_link.readings import ReadingKind, decode_reading, encode_reading

    enc = m2.MAVLink(None, srcSystem=1, srcComponent=1)
    rng = np.random.default_rng(5)
    values = [*rng.uniform(0, 200, 300), *np.abs(rng.normal(0, 5, 100)), 0.0, 123.456789012345]
    for v in values:
        msg = encode_reading(Wire(ReadingKind.HAZARD, 5, 2, 3, 1, float(v)))
        back = m2.MAVLink(None).parse_buffer(msg.pack(enc))[0]
        assert decode_reading(back).value == float(v)


def test_a_journal_in_the_way_is_refused_not_overwritten(tmp_path, capsys):
    """``rehearse`` replaces only an earlier rehearsal's journal: any other file at the
    journal's path is kept, with one line and exit 2; ``run`` never overwrites a journal
    (it may be resumed) and says how to resume it."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "journal.sqlite").write_text("precious\n")
    assert main(["rehearse", "missions/scenario1.toml", "--monitor", "none",
                 "--out", str(out)]) == 2
    assert "is not a rehearsal's journal" in capsys.readouterr().err
    assert (out / "journal.sqlite").read_text() == "precious\n"
    assert main(["run", "missions/scenario1.toml", "--connect", "udpin:127.0.0.1:0",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--resume" in err[0]


def test_resume_of_a_missing_or_foreign_journal_is_a_usage_error(tmp_path, capsys):
    """``run --resume`` of a file that is not a journal: one line, exit 2."""
    bad = tmp_path / "j.sqlite"
    bad.write_text("nope")
    assert main(["run", "--resume", str(bad), "--connect", "udpin:127.0.0.1:0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a hazfleet journal" in err[0]
