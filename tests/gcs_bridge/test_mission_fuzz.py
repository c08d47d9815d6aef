"""Hypothesis sweep: arbitrary inbound traffic never breaks the mission client.

Whatever a broken or hostile vehicle sends, in any order, the client raises
nothing, sends an item only when it was requested and only after the item
before it went out in the same transfer, and always finishes (success or a
typed error) once time runs on; an upload that ends ok sent every item in
its last transfer first.
"""

from __future__ import annotations

from typing import Any

from hypothesis import event, given, settings
from hypothesis import strategies as st

from gcs_bridge.mavlink.codec import msg
from gcs_bridge.mavlink.mission import MissionClient, MissionConfig, MissionError, MissionItem

N = 4
ITEMS = [MissionItem(x=473977420 + i, y=85455940, z=10.0 + i) for i in range(N)]


def _from_vehicle(m: Any, sysid: int = 1) -> Any:
    m._header.srcSystem = sysid
    return m


# Abstract vehicle actions: mostly a cooperative vehicle (next request, next
# item, the right count), mixed with arbitrary, stale, duplicated and foreign traffic.
ACTIONS = [
    *["req_next"] * 6, "req_same", "req_any", "req_legacy_next",
    *["ack_ok"] * 2, "ack_err", "ack_fence", *["count_n"] * 2, "count_any",
    *["item_next"] * 6, "item_any", *["timer"] * 2, "foreign",
]  # fmt: skip


@settings(max_examples=500, deadline=None)
@given(
    op=st.sampled_from(["upload", "upload_verify", "download", "clear"]),
    script=st.lists(
        st.tuples(st.sampled_from(ACTIONS), st.integers(0, N)), min_size=5, max_size=80
    ),
)
def test_any_inbound_traffic(op: str, script: list[tuple[str, int]]) -> None:
    c = MissionClient(1, config=MissionConfig(retries=2, transfer_retries=1))
    now = 0.0
    if op.startswith("upload"):
        c.upload(ITEMS, now, verify=op == "upload_verify")
    elif op == "download":
        c.download(now)
    else:
        c.clear(now)
    requested: set[int] = set()
    sent_this_transfer: set[int] = set()
    ever_sent: set[int] = set()
    outcome = None

    def drain() -> None:
        nonlocal sent_this_transfer
        for m in c.messages_to_send():
            if m.get_type() == "MISSION_COUNT":
                sent_this_transfer = set()
                requested.clear()
            elif m.get_type() == "MISSION_ITEM_INT":
                k = m.seq
                assert k in requested, (k, requested)
                assert k == 0 or k - 1 in sent_this_transfer, (k, sent_this_transfer)
                sent_this_transfer.add(k)
                ever_sent.add(k)

    drain()
    items_at_outcome: set[int] = set()
    last_req = -1
    next_item = 0
    for action, r in script:
        m: Any = None
        sysid = 1
        if action == "timer":
            t = c.get_timer()
            if t is not None:
                now = max(now, t)
                c.handle_timer(now)
        elif action.startswith("req"):
            seq = {
                "req_next": last_req + 1,
                "req_legacy_next": last_req + 1,
                "req_same": max(last_req, 0),
            }.get(action, r)
            seq = min(seq, N)
            name = "MISSION_REQUEST" if action == "req_legacy_next" else "MISSION_REQUEST_INT"
            m = msg(name, target_system=255, seq=seq)
            requested.add(seq)
            last_req = seq if seq < N else -1
        elif action == "ack_ok":
            m = msg("MISSION_ACK", target_system=255, type=0)
        elif action == "ack_err":
            m = msg("MISSION_ACK", target_system=255, type=[1, 2, 13, 14, 15][r % 5])
        elif action == "ack_fence":
            m = msg("MISSION_ACK", target_system=255, type=3, mission_type=1)
        elif action.startswith("count"):
            m = msg("MISSION_COUNT", target_system=255, count=N if action == "count_n" else r)
            next_item = 0
        elif action.startswith("item"):
            seq = next_item if action == "item_next" else r
            m = ITEMS[seq % N].to_message(seq, 255, 190, 0)
            next_item = (next_item + 1) % (N + 1) if action == "item_next" else next_item
        elif action == "foreign":
            m = msg("MISSION_ACK", target_system=255, type=0)
            sysid = 2
        if m is not None:
            now += 0.01
            c.receive(_from_vehicle(m, sysid), now)
        drain()
        if outcome is None:
            outcome = c.poll()
            items_at_outcome = set(sent_this_transfer)
    # liveness: with time running on and nothing arriving, it always finishes
    for _ in range(100):
        t = c.get_timer()
        if t is None:
            break
        now = max(now, t)
        c.handle_timer(now)
        drain()
    if outcome is None:
        outcome = c.poll()
        items_at_outcome = set(sent_this_transfer)
    event(f"{op}: all items sent {len(ever_sent) == N}, ok {outcome is not None and outcome.ok}")
    assert not c.busy
    assert outcome is not None
    assert outcome.ok or isinstance(outcome.error, MissionError)
    if outcome.ok and op.startswith("upload"):
        # ok means the vehicle acknowledged after every item of this transfer went out
        assert items_at_outcome == set(range(N)), items_at_outcome
        assert outcome.accepted_at is not None
