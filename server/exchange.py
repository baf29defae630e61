"""A round's messages through Flower's Grid: push them, collect the replies that come in time.

The ServerApp (server/app.py) runs its own push/pull loop instead of Strategy.start(), whose
Grid.send_and_receive sleeps a fixed 3 s between pulls.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from flwr.app import Message, RecordDict
from flwr.serverapp import Grid

from uavfl.common.errors import RoundFailed

# Reply polling backs off from 50 ms to 0.5 s while nothing arrives: every pull is work for the
# SuperLink (measured: a fixed 50 ms poll cost it ~10 CPU-s per 10-UAV round on a busy machine).
POLL_MIN_S = 0.05
POLL_MAX_S = 0.5


class NodeSnapshot:
    """A Grid whose get_node_ids answers one fixed list: what Strategy.configure_train samples.

    Flower 1.42's FedAvg.configure_train reads get_node_ids twice: once for the sample size
    (fraction-train x connected), then in sample_nodes, which waits, with no timeout, until that
    many nodes are connected. A UAV that left between the two reads hung the ServerApp forever
    (seen on this project's CI run: a UAV's executor killed as round 4 was being sampled). The
    snapshot is taken after wait_for_nodes saw at least min-uavs; a node in it that has left
    just does not answer, which the round's timeout and lost-UAV accounting already handle.
    """

    def __init__(self, grid: Grid, nodes: list[int]) -> None:
        self._grid, self._nodes = grid, list(nodes)

    def get_node_ids(self) -> list[int]:
        return list(self._nodes)

    def __getattr__(self, name: str) -> Any:  # everything else is the real Grid's
        return getattr(self._grid, name)


def wait_for_nodes(grid: Grid, wanted: int, minimum: int, timeout: float) -> list[int]:
    """Wait until `wanted` nodes are connected, or `timeout` with at least `minimum`."""
    deadline = time.monotonic() + timeout
    while True:
        nodes = sorted(grid.get_node_ids())
        if len(nodes) >= wanted:
            return nodes
        if time.monotonic() > deadline:
            if len(nodes) >= minimum:
                return nodes
            raise RoundFailed(
                f"only {len(nodes)} UAV node(s) connected after {timeout:.0f} s; "
                f"need at least {minimum}"
            )
        time.sleep(0.2)


@dataclass
class Batch:
    """Messages of one kind for one round, and the replies that came back in time."""

    messages: list[Message]
    timeout: float
    replies: list[Message] = field(default_factory=list)
    arrivals: list[float] = field(default_factory=list)  # seconds after the push
    pending: dict[str, int] = field(default_factory=dict)  # message id -> node id
    pushed_at: float = 0.0  # monotonic
    done_at: float = 0.0
    done: bool = False


def exchange(grid: Grid, batches: list[Batch], suspects: set[int]) -> None:
    """Push every batch's messages at once, in order, and collect each batch's replies in time.

    A SuperNode pulls its messages one at a time in the order they were pushed, and pulls the
    next one right after replying (it sleeps only when it found none): evaluate messages pushed
    just before the train messages cost no extra idle wait.

    A batch is done when every node has answered, at its timeout, or when only nodes that
    missed the previous round (`suspects`, e.g. a UAV whose process died but whose heartbeat
    has not expired on the SuperLink yet) are left: those still get the message, but the batch
    does not wait the full timeout for them again.
    """
    msgs = [m for b in batches for m in b.messages]
    ids = list(grid.push_messages(msgs)) if msgs else []
    t0 = time.monotonic()
    owner: dict[str, Batch] = {}
    it = iter(ids)
    for b in batches:
        b.pushed_at = t0
        for m in b.messages:
            mid = next(it)
            if mid:
                b.pending[mid] = m.metadata.dst_node_id
                owner[mid] = b
    poll = POLL_MIN_S
    while True:
        now = time.monotonic()
        for b in batches:
            if b.done:
                continue
            only_suspects = set(b.pending.values()) <= suspects and b.replies
            if not b.pending or now >= b.pushed_at + b.timeout or only_suspects:
                b.done, b.done_at = True, now
        waiting = [mid for b in batches if not b.done for mid in b.pending]
        if not waiting:
            return
        poll = min(POLL_MAX_S, poll * 1.5)
        for reply in grid.pull_messages(waiting):
            b = owner[reply.metadata.reply_to_message_id]
            b.replies.append(reply)
            b.arrivals.append(time.monotonic() - t0)
            b.pending.pop(reply.metadata.reply_to_message_id, None)
            poll = POLL_MIN_S  # replies come in bursts: look again soon
        if any(not b.pending for b in batches if not b.done):
            continue
        time.sleep(poll)


def typed(
    messages: list[Message], kind: str, server_round: int, extra: dict[str, Any] | None = None
) -> list[Message]:
    """The messages as `kind` of round `server_round`, with `extra` records added."""
    return [
        Message(
            content=RecordDict({**m.content, **extra}) if extra else m.content,
            dst_node_id=m.metadata.dst_node_id,
            message_type=kind,
            group_id=str(server_round),
        )
        for m in messages
    ]
