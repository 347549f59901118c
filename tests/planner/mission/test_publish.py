"""The typed publish actions (planner/mission/publish.py) and their journal records: the
body is the one journals had before these types (kind ``publish``, ``{"topic", "fields"}``,
the same keys present or absent), and ``from_record`` maps such a body back to its type."""

from __future__ import annotations

import json

import pytest

from planner.bus.messages import TOPIC_MODELS
from planner.mission.journal import dumps
from planner.mission.publish import (
    PUBLICATIONS,
    EventKind,
    PlanOutline,
    Publication,
    PublishBelief,
    PublishEvent,
    PublishLinkAlive,
    PublishLinkLost,
    PublishRound,
    PublishRoute,
    PublishVehicle,
    RoundPhase,
)
from planner.mission.records import ACTIONS, RecordError, from_record, to_record
from tests.planner.mission.test_machine import TINY, Scripted

#: bodies as the journals recorded before the typed actions (tests/../base journals), and
#: the action each stands for
RECORDED = [
    ('{"fields":{"vehicle":"uav1"},"topic":"link_alive"}', PublishLinkAlive("uav1")),
    ('{"fields":{"vehicle":"ugv2"},"topic":"link_lost"}', PublishLinkLost("ugv2")),
    ('{"fields":{"reached":0,"round":null,"status":"idle","task":"waiting for round 1",'
     '"total":0,"vehicle":"uav1"},"topic":"vehicle"}',
     PublishVehicle("uav1", "idle", "waiting for round 1", None, 0, 0)),
    ('{"fields":{"phase":"sensing","round":1,"total_rounds":50},"topic":"round"}',
     PublishRound(1, RoundPhase.SENSING, total_rounds=50)),
    ('{"fields":{"kind":"round_started","level":"info","message":"round 1: sensing with uav1,'
     ' uav2","round":1,"vehicle":null},"topic":"event"}',
     PublishEvent(EventKind.ROUND_STARTED, "round 1: sensing with uav1, uav2", "info", None,
                  1)),
    ('{"fields":{"phase":"sensing","round":1,"sensing":{"feasible":true,'
     '"objective":15145.198749781594,"vehicles":["uav1","uav2"]}},"topic":"round"}',
     PublishRound(1, RoundPhase.SENSING,
                  sensing=PlanOutline(15145.198749781594, True, ("uav1", "uav2")))),
    ('{"fields":{"distance_km":1.4841719364169017,"loads":null,"phase":"sensing","round":1,'
     '"sites":[40,27,49,11],"vehicle":"uav1"},"topic":"route"}',
     PublishRoute("uav1", 1, "sensing", (40, 27, 49, 11), 1.4841719364169017, None)),
    ('{"fields":{"distance_km":2.141401661090265,"loads":[25.0,25.0],"phase":"cleaning",'
     '"round":1,"sites":[5,4],"vehicle":"ugv1"},"topic":"route"}',
     PublishRoute("ugv1", 1, "cleaning", (5, 4), 2.141401661090265, (25.0, 25.0))),
    ('{"fields":{"mu":[65.32395394278703,0.0],"resolved":[false,true],"round":1,'
     '"sigma":[3.5,0.0]},"topic":"belief"}',
     PublishBelief(1, (65.32395394278703, 0.0), (3.5, 0.0), (False, True))),
    ('{"fields":{"phase":"cleaning","round":1},"topic":"round"}',
     PublishRound(1, RoundPhase.CLEANING)),
    ('{"fields":{"cleaning":{"feasible":true,"objective":2376.0288952447404,'
     '"vehicles":["ugv1","ugv2"]},"phase":"cleaning","round":1},"topic":"round"}',
     PublishRound(1, RoundPhase.CLEANING,
                  cleaning=PlanOutline(2376.0288952447404, True, ("ugv1", "ugv2")))),
    ('{"fields":{"phase":"closed","round":1},"topic":"round"}', PublishRound(1, "closed")),
    ('{"fields":{"phase":"finished","round":16},"topic":"round"}', PublishRound(16, "finished")),
]


@pytest.mark.parametrize(("body", "action"), RECORDED)
def test_a_recorded_publish_reads_as_its_type_and_records_as_it_was(body, action):
    """A journal's publish body becomes its typed action, and that action's record is the
    body, byte for byte (the canonical JSON the journal compares)."""
    got = from_record("publish", json.loads(body), table=ACTIONS)
    assert type(got) is type(action) and got == action
    kind, again = to_record(got)
    assert kind == "publish" and dumps(again) == body
    assert to_record(action) == (kind, again)


def test_every_bus_message_of_the_mission_has_one_type():
    """One publish type per topic the machine says: the bus's messages but the area and the
    snapshot (the service's), and the link tokens."""
    assert set(PUBLICATIONS) == (set(TOPIC_MODELS) - {"snapshot", "area"}) | {
        "link_alive", "link_lost"}
    assert all(issubclass(c, Publication) and c.KIND == "publish" and PUBLICATIONS[c.TOPIC] is c
               for c in PUBLICATIONS.values())


def test_the_round_message_leaves_out_what_it_does_not_say():
    """A round message's total_rounds and plan outlines are absent from the body when None;
    every other type's None fields are present (as null)."""
    assert to_record(PublishRound(3, "closed"))[1] == {
        "topic": "round", "fields": {"round": 3, "phase": "closed"}}
    assert to_record(PublishEvent("plan", "x", "debug", None, None))[1]["fields"] == {
        "kind": "plan", "message": "x", "level": "debug", "vehicle": None, "round": None}


@pytest.mark.parametrize(("body", "error"), [
    ({"topic": "weather", "fields": {}}, "unknown topic 'weather'"),
    ({"topic": "round", "fields": {"round": 1}}, "publish round: .*phase"),
    ({"topic": "round", "fields": {"round": 1, "phase": "lunch"}}, "'lunch' is not a valid"),
    ({"topic": "event", "fields": {"kind": "party", "message": "", "level": "info",
                                   "vehicle": None, "round": None}}, "'party' is not a valid"),
    ({"topic": "link_alive", "fields": {"vehicle": "uav1", "extra": 1}}, "extra"),
    ({"topic": "link_alive", "fields": []}, "fields is not an object"),
    ({"topic": "link_alive"}, "exactly topic and fields"),
])
def test_a_publish_body_that_fits_no_type_is_a_record_error(body, error):
    with pytest.raises(RecordError, match=error):
        from_record("publish", body, table=ACTIONS)


def test_every_publish_a_mission_makes_survives_its_record():
    """A whole (small) mission: every publish action the machine emits reads back from its
    record as itself, and records again to the same JSON."""
    fleet = Scripted(TINY, 1)
    fleet.run()
    published = [a for a in fleet.actions if isinstance(a, Publication)]
    assert {type(a) for a in published} >= {PublishRound, PublishBelief, PublishRoute,
                                            PublishVehicle, PublishEvent, PublishLinkAlive}
    for action in published:
        kind, body = to_record(action)
        text = dumps(body)
        back = from_record(kind, json.loads(text), table=ACTIONS)
        assert back == action and dumps(to_record(back)[1]) == text
