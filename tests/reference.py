"""Plain-Python / NumPy loop references for the kernels and the buffer (no JAX here).

Everything is written the slow, obvious way (explicit loops, float64, Python ``round``) so that
the vectorised JAX code in ``anstep_jax`` can be checked against it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

# --------------------------------------------------------------------------------------------
# Kernels.
# --------------------------------------------------------------------------------------------


def adaptive_n_float(policy_age: float, n_max: int, decay: float) -> float:
    """The unrounded value ``n_max * exp(-ln(n_max) * min(1, p / d))`` in float64 (paper Eq. 7)."""
    age = max(float(policy_age), 0.0)
    frac = 0.0 if math.isinf(decay) else min(1.0, age / float(decay))
    return float(n_max) * math.exp(-math.log(float(n_max)) * frac)


def adaptive_n(policy_age: float, n_max: int, decay: float) -> int:
    """Paper Eq. 7 / Algorithm 1 with Python's ``round`` (half to even), clipped to [1, n_max]."""
    return int(min(max(round(adaptive_n_float(policy_age, n_max, decay)), 1), n_max))


def near_half(x: float, tol: float = 1e-4) -> bool:
    """Whether ``x`` lies within ``tol`` of a rounding boundary ``k + 0.5``."""
    return abs((x - math.floor(x)) - 0.5) < tol


def nstep_return(rewards, discounts, n: int, bootstrap: float) -> float:
    """One sample's n-step return, paper Eq. 1, by an explicit forward loop."""
    g, scale = 0.0, 1.0
    for k in range(n):
        g += scale * float(rewards[k])
        scale *= float(discounts[k])
    return g + scale * float(bootstrap)


def retrace_return(q_taken, v_next, rewards, discounts, traces, n: int) -> float:
    """One sample's Retrace target G_0 by the backward recursion (Munos et al. 2016).

    ``G_{n-1} = r_{n-1} + d_{n-1} V_n`` and, for k < n - 1,
    ``G_k = r_k + d_k (V_{k+1} - c_{k+1} Q_{k+1} + c_{k+1} G_{k+1})``,
    where ``V_{k+1} = v_next[k]``, ``Q_{k+1} = q_taken[k+1]`` and ``c_{k+1} = traces[k+1]``.
    """
    g = float(rewards[n - 1]) + float(discounts[n - 1]) * float(v_next[n - 1])
    for k in range(n - 2, -1, -1):
        c = float(traces[k + 1])
        g = float(rewards[k]) + float(discounts[k]) * (
            float(v_next[k]) - c * float(q_taken[k + 1]) + c * g
        )
    return g


def retrace_reach(traces, n: int) -> float:
    """One sample's Retrace reach: 1 + c_1 + c_1 c_2 + ... + c_1 ... c_{n-1}."""
    total, product = 1.0, 1.0
    for k in range(1, n):
        product *= float(traces[k])
        total += product
    return total


# --------------------------------------------------------------------------------------------
# Buffer.
# --------------------------------------------------------------------------------------------


@dataclass
class RefWindow:
    """What the reference knows about the window starting at one written (lane, slot)."""

    lane: int
    slot: int
    step: int  # global index (number of the add) of the first transition
    valid_len: int  # = max_n
    steps: list[int]  # the global step indices of the valid steps
    policy_age: int
    transitions: list[dict[str, Any]]  # the valid transitions, in order


@dataclass
class RefBuffer:
    """A per-lane list-of-lists ring buffer: append every step, keep the last ``capacity``.

    Each lane holds ``(global_step, transition, insert_step)`` tuples.  Slot of global step ``i``
    is ``i % capacity`` (the write head starts at slot 0).
    """

    num_lanes: int
    capacity: int
    lanes: list[list[tuple[int, dict[str, Any], int]]] = field(default_factory=list)
    count: int = 0

    def __post_init__(self):
        self.lanes = [[] for _ in range(self.num_lanes)]

    def add(self, transitions: list[dict[str, Any]], update_count: int) -> None:
        """``transitions[l]`` is the step of lane ``l``."""
        assert len(transitions) == self.num_lanes
        for lane, tr in enumerate(transitions):
            self.lanes[lane].append((self.count, dict(tr), int(update_count)))
            del self.lanes[lane][: -self.capacity]
        self.count += 1

    @property
    def size(self) -> int:
        return min(self.count, self.capacity)

    @property
    def pos(self) -> int:
        return self.count % self.capacity

    def written(self) -> list[tuple[int, int]]:
        """Every (lane, slot) that holds data."""
        return [
            (lane, i % self.capacity)
            for lane in range(self.num_lanes)
            for i, _, _ in self.lanes[lane]
        ]

    def window(self, lane: int, slot: int, length: int, update_count: int) -> RefWindow:
        """Walk forward from ``(lane, slot)`` over at most ``length`` steps.

        A step is included while it exists (behind the write head) and no earlier step of the
        window ended its episode (terminated or truncated).  The ending step itself is included.
        """
        entries = self.lanes[lane]
        offset = [i for i, (g, _, _) in enumerate(entries) if g % self.capacity == slot]
        if len(offset) != 1:
            raise KeyError(f"slot {slot} of lane {lane} is not written")
        first = offset[0]
        steps, trs = [], []
        for k in range(length):
            if first + k >= len(entries):
                break  # write head
            g, tr, _ = entries[first + k]
            steps.append(g)
            trs.append(tr)
            if bool(tr["terminated"]) or bool(tr["truncated"]):
                break  # episode end: this step included, nothing after it
        return RefWindow(
            lane=lane,
            slot=slot,
            step=entries[first][0],
            valid_len=len(steps),
            steps=steps,
            policy_age=int(update_count) - entries[first][2],
            transitions=trs,
        )

    def bootstrap(self, win: RefWindow, name: str, n: int) -> Any:
        """Field ``name`` (``next_obs``) of step ``n - 1``: what to bootstrap from at that n."""
        assert 1 <= n <= win.valid_len
        return win.transitions[n - 1][name]


def stack(values) -> np.ndarray:
    return np.stack([np.asarray(v, np.float64) for v in values])
