"""A replanning session's phases and moves (one table), and what a session holds.

A session is one agent's part in one epoch of replanning: it starts in
COLLECT when a request is heard (or made) and ends when the agent has an
allocation, gives up, or finds it is not involved. `NEXT_PHASES` lists the
moves; `TIMING` each phase's deadline and resend rule. A session moves only
through them (`gcs_bridge.replan.epochs.Epochs.enter`); a move the table
does not allow is a bug here and raises `ProtocolStateError`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum
from typing import Final

from gcs_bridge.replan.messages import (
    Basis,
    Estimate,
    Inputs,
    MemberState,
    Request,
    Roster,
    Sid,
)
from planners.model import PathEstimate, Point


class Phase(Enum):
    COLLECT = "collect"  # gathering requests
    GATHER = "gather"  # centre: waiting for joins
    ESTIMATE = "estimate"  # centre: waiting for estimates
    CONFIRM = "confirm"  # centre: waiting for acks
    DECIDE = "decide"  # centre: acks disagreed; waiting for acks of its decision
    JOINED = "joined"  # member: waiting for the roster
    ROSTERED = "rostered"  # member: waiting for inputs


# The moves a session may make. Until its allocation an agent divides again
# when it learns a request (or its centre dies), so from every divided phase
# it may lead (GATHER) or join (JOINED) anew; a centre sends its roster again
# to count a late member (ESTIMATE), a member takes that roster (ROSTERED).
# Closing a session is allowed from every phase.
NEXT_PHASES: Final[Mapping[Phase, frozenset[Phase]]] = {
    Phase.COLLECT: frozenset({Phase.GATHER, Phase.JOINED}),
    Phase.GATHER: frozenset({Phase.ESTIMATE, Phase.GATHER, Phase.JOINED}),
    Phase.ESTIMATE: frozenset({Phase.CONFIRM, Phase.ESTIMATE, Phase.GATHER, Phase.JOINED}),
    Phase.CONFIRM: frozenset({Phase.DECIDE}),
    Phase.DECIDE: frozenset(),
    Phase.JOINED: frozenset({Phase.ROSTERED, Phase.GATHER, Phase.JOINED}),
    Phase.ROSTERED: frozenset({Phase.ROSTERED, Phase.GATHER, Phase.JOINED}),
}
# Divided and not yet allocated: a request heard now makes the agent divide again.
DIVIDED: Final = frozenset({Phase.GATHER, Phase.ESTIMATE, Phase.JOINED, Phase.ROSTERED})


class ProtocolStateError(RuntimeError):
    """A session move `NEXT_PHASES` does not allow: a bug in this agent, not the peer's."""


# Per phase entered through the table (a session starts in COLLECT, whose deadline
# follows the requests): the config field of its deadline (None: keep the
# running one, as a member's timeout runs from its join) and whether
# unanswered messages are resent every retry_s.
TIMING: Final[Mapping[Phase, tuple[str | None, bool]]] = {
    Phase.GATHER: ("join_window_s", True),
    Phase.ESTIMATE: ("estimate_window_s", True),
    Phase.CONFIRM: ("ack_window_s", True),
    Phase.DECIDE: ("ack_window_s", True),
    Phase.JOINED: ("member_timeout_s", True),
    Phase.ROSTERED: (None, True),
}


@dataclass
class Session:
    opened_at: float
    deadline: float
    sid: Sid | None = None
    phase: Phase = Phase.COLLECT
    next_retry: float = math.inf
    requests: dict[int, Request] = field(default_factory=dict)  # centre -> request
    joins: dict[int, MemberState] = field(default_factory=dict)  # centre: uav -> state
    early_joins: dict[int, MemberState] = field(default_factory=dict)  # heard in COLLECT
    # centre: what each join covered (`Join.covers`, `Join.est`)
    offers: dict[int, tuple[tuple[int, ...], dict[int, Estimate]]] = field(default_factory=dict)
    offered: tuple[int, ...] = ()  # member: the tasks our join covers
    elsewhere: set[int] = field(default_factory=set)  # in another centre's roster
    expected: frozenset[int] = frozenset()
    # centre: UAVs of our circle that our division gives to another centre.
    # Which of two centres is nearer is judged at positions that differ from
    # agent to agent (beacons of different ages); the UAV's own choice is the
    # one that counts, so we wait for its join, to us or to the other.
    contested: frozenset[int] = frozenset()
    orphans: tuple[int, ...] = ()  # centre: orphan tasks this subsystem allocates
    roster: Roster | None = None
    estimates: dict[int, dict[int, Estimate]] = field(default_factory=dict)
    # Our own estimates, (path, cost) by task, all from `pos`: the evaluation
    # position when the session opened, which the state we send carries too.
    pos: Point | None = None
    paths: dict[int, tuple[PathEstimate, float]] = field(default_factory=dict)
    # Tasks we expect in our roster, estimated while we wait for it
    ahead: list[int] = field(default_factory=list)
    inputs: Inputs | None = None
    acks: dict[int, str] = field(default_factory=dict)
    digest: str | None = None
    final: dict[int, int | None] = field(default_factory=dict)  # the assignment computed
    request_copies_left: int = 0
    # The requests of the last division (`Session.requests` then, by id) and
    # when it was made; every message of the divided session carries it.
    basis: Basis = ()
    divided_at: float = 0.0
    join_basis: dict[int, Basis] = field(default_factory=dict)  # centre: each join's
    joined: set[Sid] = field(default_factory=set)  # member: every session it joined
    estimated: tuple[int, ...] = ()  # member: the roster tasks its estimates went out for
    refused: set[Sid] = field(default_factory=set)  # member: led no more, its centre said
    # (peer, its basis, ours) whose missing requests we sent (`sync`)
    replied: set[tuple[int, Basis, Basis]] = field(default_factory=set)
    asked_at: float = 0.0  # when we sent what we wait an answer to (round trips)
    wake: float = math.inf  # centre: when a member it waits for counts as silent

    @property
    def awaited(self) -> frozenset[int]:
        """centre: every UAV whose join it waits for (expected or contested)."""
        return self.expected | self.contested
