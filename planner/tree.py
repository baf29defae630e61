"""The RRT* tree as flat arrays (numba): vertices, parents, costs, children, cost propagation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uavfl.common.jit import njit
from uavfl.planner import buckets


@dataclass
class Tree:
    """Preallocated storage; counters live in `meta` = [n_vertices, goal_index, iterations]."""

    px: np.ndarray
    py: np.ndarray
    parent: np.ndarray
    cost: np.ndarray
    first_child: np.ndarray
    next_sib: np.ndarray
    head: np.ndarray
    nxt: np.ndarray
    stack: np.ndarray
    near: np.ndarray
    meta: np.ndarray
    bsize: float
    nbx: int
    nby: int

    @classmethod
    def empty(cls, cap: int, width_m: float, length_m: float, bsize: float, near_cap: int) -> Tree:
        nbx = max(1, int(np.ceil(width_m / bsize)))
        nby = max(1, int(np.ceil(length_m / bsize)))
        return cls(
            px=np.zeros(cap),
            py=np.zeros(cap),
            parent=np.full(cap, -1, dtype=np.int64),
            cost=np.full(cap, np.inf),
            first_child=np.full(cap, -1, dtype=np.int64),
            next_sib=np.full(cap, -1, dtype=np.int64),
            head=np.full(nbx * nby, -1, dtype=np.int64),
            nxt=np.full(cap, -1, dtype=np.int64),
            stack=np.zeros(cap, dtype=np.int64),
            near=np.zeros(near_cap, dtype=np.int64),
            meta=np.array([0, -1, 0], dtype=np.int64),
            bsize=float(bsize),
            nbx=nbx,
            nby=nby,
        )

    def kernel_args(self) -> tuple:  # type: ignore[type-arg]
        """The arrays and bucket grid in the order the growth kernels take them."""
        return (
            self.px,
            self.py,
            self.parent,
            self.cost,
            self.first_child,
            self.next_sib,
            self.head,
            self.nxt,
            self.stack,
            self.near,
            self.meta,
            self.bsize,
            self.nbx,
            self.nby,
        )

    def add_root(self, x: float, y: float) -> None:
        add_vertex(
            self.px,
            self.py,
            self.parent,
            self.cost,
            self.first_child,
            self.next_sib,
            self.head,
            self.nxt,
            self.meta,
            x,
            y,
            -1,
            0.0,
            self.bsize,
            self.nbx,
            self.nby,
        )

    def path_to(self, i: int) -> np.ndarray:
        """Vertices from the root to vertex i."""
        out = []
        guard = int(self.meta[0]) + 1
        while i >= 0 and guard > 0:
            out.append((self.px[i], self.py[i]))
            i = int(self.parent[i])
            guard -= 1
        return np.asarray(out[::-1], dtype=np.float64)


@njit
def add_vertex(
    px: np.ndarray,
    py: np.ndarray,
    parent: np.ndarray,
    cost: np.ndarray,
    first_child: np.ndarray,
    next_sib: np.ndarray,
    head: np.ndarray,
    nxt: np.ndarray,
    meta: np.ndarray,
    x: float,
    y: float,
    par: int,
    c: float,
    bsize: float,
    nbx: int,
    nby: int,
) -> int:
    i = meta[0]
    px[i] = x
    py[i] = y
    parent[i] = par
    cost[i] = c
    first_child[i] = -1
    next_sib[i] = -1
    if par >= 0:
        next_sib[i] = first_child[par]
        first_child[par] = i
    buckets.insert(head, nxt, px, py, i, bsize, nbx, nby)
    meta[0] = i + 1
    return i


@njit
def reparent(
    parent: np.ndarray,
    cost: np.ndarray,
    first_child: np.ndarray,
    next_sib: np.ndarray,
    stack: np.ndarray,
    j: int,
    newp: int,
    newc: float,
) -> None:
    """Hang vertex j under newp with cost newc and shift the costs of its whole subtree."""
    op = parent[j]
    if first_child[op] == j:
        first_child[op] = next_sib[j]
    else:
        c = first_child[op]
        while c >= 0 and next_sib[c] != j:
            c = next_sib[c]
        if c >= 0:
            next_sib[c] = next_sib[j]
    parent[j] = newp
    next_sib[j] = first_child[newp]
    first_child[newp] = j
    delta = newc - cost[j]
    cost[j] = newc
    sp = 0
    c = first_child[j]
    while c >= 0:
        stack[sp] = c
        sp += 1
        c = next_sib[c]
    while sp > 0:
        sp -= 1
        v = stack[sp]
        cost[v] += delta
        c = first_child[v]
        while c >= 0:
            stack[sp] = c
            sp += 1
            c = next_sib[c]
