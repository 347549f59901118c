"""Acceptance: the mission protocol over a seeded lossy, duplicating, reordering link.

Ground machines against VehicleMissionServer (PX4 and ArduPilot behaviour) on a
virtual-time network. Every run is deterministic (``random.Random(seed)``).
"""

from __future__ import annotations

import logging

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.firmware import ArduPilotFlavor, PX4Flavor
from fleet_link.mission.items import MissionItem, Timeouts, missions_equal
from tests.fleet_link.lossy import Link, MissionRig

M = mavlink2
HOME = (47.397742, 8.545594, 488.0)
SEEDS = range(200)
LOSS = 0.30
LATENCY = (0.005, 0.08)  # random per packet copy: reordering happens


def mission(n, lat):
    """A user mission: n waypoints then RTL."""
    items = [
        MissionItem.waypoint(i, lat + 1e-4 * i, 8.5 + 1e-4 * i, 15.0 + i, hold=1.0)
        for i in range(n)
    ]
    items.append(MissionItem(n, M.MAV_FRAME_MISSION, M.MAV_CMD_NAV_RETURN_TO_LAUNCH))
    return tuple(items)


def is_half_replaced(stored, old, new):
    """True when ``stored`` is ``new[:k] + old[k:len(new)]`` for some k (ArduPilot's in-place write),
    with seq 0 (home) excluded from the comparison."""
    for k in range(1, len(new) + 1):
        head = new[1:k]
        tail = old[k : len(stored)]
        if (
            len(head) + len(tail) + 1 == len(stored)
            and missions_equal(stored[1:k], head)
            and missions_equal(stored[k:], tail)
        ):
            return True
    return False


def upload_bound(flavor, n_items, timeouts):
    """Worst-case virtual seconds for an upload: the COUNT stage, then each item within the
    vehicle's idle limit, then the ground's silent windows, plus latency slack."""
    return 2 * timeouts.stage_budget + n_items * flavor.upload_idle_timeout + 1.0


@pytest.mark.parametrize("flavor_cls", [PX4Flavor, ArduPilotFlavor], ids=["px4", "ardupilot"])
def test_upload_at_30_percent_loss_completes_exactly_or_fails_cleanly(flavor_cls, caplog):
    """200 seeds, 30% loss each way, jittered latency: an upload either ends ok with exactly the
    items stored, or fails within the retry budget with a reason; nothing raises. On PX4 a
    failure before the ACK stage leaves the old mission; on ArduPilot it leaves old or a
    half-replaced one."""
    caplog.set_level(logging.ERROR)
    flavor = flavor_cls()
    timeouts = Timeouts()
    outcomes = {"ok": 0, "count": 0, "items": 0, "ack": 0}
    for seed in SEEDS:
        rig = MissionRig(
            flavor,
            seed=seed,
            up=Link(loss=LOSS, latency=LATENCY),
            down=Link(loss=LOSS, latency=LATENCY),
            home=HOME,
        )
        old = flavor.prepare_upload(mission(4, 47.0), HOME)
        new = flavor.prepare_upload(mission(7, 48.0), HOME)
        rig.vehicle.load(old)
        res, elapsed = rig.upload(new)
        stored = rig.vehicle.items()
        assert elapsed <= upload_bound(flavor, len(new), timeouts), (seed, elapsed, res)
        if res.ok:
            assert missions_equal(flavor.strip_download(stored), flavor.strip_download(new)), seed
            assert res.items == new and res.error is None
            outcomes["ok"] += 1
            continue
        assert res.error and res.items is None and "internal error" not in res.error, (seed, res)
        outcomes[res.stage] += 1
        settled_to_new = missions_equal(flavor.strip_download(stored), flavor.strip_download(new))
        if flavor.atomic_upload:
            if res.stage == "ack":
                assert settled_to_new or missions_equal(stored, old), seed
            else:
                assert missions_equal(stored, old), (seed, res)
        else:
            assert (
                settled_to_new
                or missions_equal(stored[1:], old[1:])
                or is_half_replaced(stored, old, new)
            ), (seed, res)
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]
    # the protocol must mostly work at 30% loss, and the ACK-loss case must be reported as such
    assert outcomes["ok"] >= 0.6 * len(SEEDS), outcomes
    assert outcomes["ack"] > 0, outcomes


@pytest.mark.parametrize("flavor_cls", [PX4Flavor, ArduPilotFlavor], ids=["px4", "ardupilot"])
def test_download_at_30_percent_loss_is_exact_or_fails_cleanly(flavor_cls, caplog):
    """100 seeds at 30% loss: a download returns exactly the stored mission or fails cleanly."""
    caplog.set_level(logging.ERROR)
    flavor = flavor_cls()
    ok = 0
    for seed in range(100):
        rig = MissionRig(
            flavor,
            seed=seed,
            up=Link(loss=LOSS, latency=LATENCY),
            down=Link(loss=LOSS, latency=LATENCY),
        )
        stored = flavor.prepare_upload(mission(5, 46.0), HOME)
        rig.vehicle.load(stored)
        res, elapsed = rig.download()
        # list stage + each item's request budget
        t = Timeouts()
        assert (
            elapsed
            <= t.stage_budget + len(stored) * (t.max_retries + 1) * t.item * 1.0 + 1.0 + 8 * 0.08
        )
        if res.ok:
            ok += 1
            assert missions_equal(res.items, rig.vehicle.items()), seed
        else:
            assert res.error and res.stage in ("list", "items"), res
    assert ok >= 0.6 * 100
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]


@pytest.mark.parametrize("flavor_cls", [PX4Flavor, ArduPilotFlavor], ids=["px4", "ardupilot"])
def test_duplicates_and_reordering_change_nothing(flavor_cls):
    """No loss but 40% duplication and 0-200 ms jitter: every upload, download and clear succeeds
    and the vehicle holds exactly the uploaded mission."""
    flavor = flavor_cls()
    for seed in range(60):
        link = dict(duplicate=0.4, latency=(0.0, 0.2))
        rig = MissionRig(flavor, seed=seed, up=Link(**link), down=Link(**link), home=HOME)
        user = mission(6, 45.0 + seed * 1e-3)
        shaped = flavor.prepare_upload(user, HOME)
        res, _ = rig.upload(shaped)
        assert res.ok, (seed, res)
        assert missions_equal(flavor.strip_download(rig.vehicle.items()), user)
        down, _ = rig.download()
        assert down.ok and missions_equal(flavor.strip_download(down.items), user), (seed, down)
        cleared, _ = rig.clear()
        assert cleared.ok and flavor.strip_download(rig.vehicle.items()) == ()


@pytest.mark.parametrize("flavor_cls", [PX4Flavor, ArduPilotFlavor], ids=["px4", "ardupilot"])
def test_upload_verify_by_download_under_loss(flavor_cls):
    """The verify recipe: upload, then download and compare, under 20% loss; when both succeed
    they agree, and an 'ack'-stage failure is resolved by the download."""
    flavor = flavor_cls()
    verified = 0
    for seed in range(40):
        rig = MissionRig(
            flavor,
            seed=seed,
            up=Link(loss=0.2, latency=LATENCY),
            down=Link(loss=0.2, latency=LATENCY),
        )
        user = mission(5, 44.0)
        res, _ = rig.upload(flavor.prepare_upload(user, HOME))
        down, _ = rig.download()
        if down.ok:
            holds_new = missions_equal(flavor.strip_download(down.items), user)
            if res.ok:
                assert holds_new
                verified += 1
            elif res.stage == "ack":
                assert holds_new == missions_equal(flavor.strip_download(rig.vehicle.items()), user)
    assert verified >= 20
