"""Observation layout and neighbour graphs.

The actor observation is built from named terms. Per-leg terms hold one block per leg in
:data:`~hexnewton.robot.LEG_NAMES` order; the layout derives every slice, each leg's block, and each
leg's neighbourhood view from that, so nothing downstream uses fixed offsets.
"""

from __future__ import annotations

from dataclasses import dataclass

from hexnewton.errors import ConfigError
from hexnewton.robot import LEG_NAMES, NEIGHBOUR_RING, SEGMENT_NAMES


@dataclass(frozen=True)
class ObsTerm:
    name: str
    size_per_leg: int  # 0 for a term shared by all legs
    size_shared: int = 0
    neighbours_only: bool = False  # a leg's view holds this term of its neighbours, not its own

    @property
    def size(self) -> int:
        return self.size_per_leg * len(LEG_NAMES) if self.size_per_leg else self.size_shared


ACTOR_TERMS: tuple[ObsTerm, ...] = (
    ObsTerm("segment_positions", size_per_leg=3 * len(SEGMENT_NAMES)),  # [m], xyz of coxa, femur, tibia
    ObsTerm("foot_contacts", size_per_leg=1),  # 1 if the foot touches the terrain
    ObsTerm("orientation", size_per_leg=0, size_shared=6),  # first two columns of the body rotation
    ObsTerm("last_action", size_per_leg=3, neighbours_only=True),  # the previous action sent
)
"""The paper's 84-d centralized observation, in order."""

PRIVILEGED_TERMS: tuple[ObsTerm, ...] = (
    ObsTerm("base_lin_vel", size_per_leg=0, size_shared=3),  # [m/s], body frame
    ObsTerm("base_ang_vel", size_per_leg=0, size_shared=3),  # [rad/s], body frame
    ObsTerm("base_height", size_per_leg=0, size_shared=1),  # [m] above the terrain under the body
)
"""Extra critic inputs (the ``privileged`` observation group)."""


class ObservationLayout:
    """Names every slice of an observation vector made of ``terms``."""

    def __init__(self, terms: tuple[ObsTerm, ...] = ACTOR_TERMS):
        self.terms = terms
        self.slices: dict[str, slice] = {}
        start = 0
        for term in terms:
            self.slices[term.name] = slice(start, start + term.size)
            start += term.size
        self.dim = start

    def term(self, name: str) -> ObsTerm:
        for term in self.terms:
            if term.name == name:
                return term
        raise KeyError(f"no observation term '{name}'; terms: {[t.name for t in self.terms]}")

    def leg_indices(self, term_name: str, leg: str) -> list[int]:
        """Indices of ``leg``'s block of a per-leg term."""
        term = self.term(term_name)
        if not term.size_per_leg:
            raise KeyError(f"observation term '{term_name}' is shared by all legs, it has no per-leg block")
        start = self.slices[term_name].start + LEG_NAMES.index(leg) * term.size_per_leg
        return list(range(start, start + term.size_per_leg))

    def neighbourhood_indices(self, leg: str, neighbours: tuple[str, ...]) -> list[int]:
        """Indices a leg controller reads: its own and its neighbours' per-leg terms, the shared terms,
        and the neighbours' (not its own) blocks of ``neighbours_only`` terms; in layout order."""
        indices: list[int] = []
        for term in self.terms:
            if not term.size_per_leg:
                indices.extend(range(self.slices[term.name].start, self.slices[term.name].stop))
                continue
            legs = [] if term.neighbours_only else [leg]
            legs += list(neighbours)
            for other in sorted(set(legs), key=LEG_NAMES.index):
                indices.extend(self.leg_indices(term.name, other))
        return indices


# --- neighbour graphs -----------------------------------------------------------------------------------


def _same_side_chain(leg: str) -> tuple[str, ...]:
    side = [name for name in LEG_NAMES if name[0] == leg[0]]
    i = side.index(leg)
    return tuple(side[j] for j in (i - 1, i + 1) if 0 <= j < len(side))


NEIGHBOUR_GRAPHS: dict[str, dict[str, tuple[str, ...]]] = {
    # the paper: each leg sees its two ring neighbours
    "local": {leg: NEIGHBOUR_RING[leg] for leg in LEG_NAMES},
    # own leg only
    "fully_decentral": {leg: () for leg in LEG_NAMES},
    # one neighbour: the leg in front on the same side; front legs see each other
    "single_neighbour": {
        leg: (NEIGHBOUR_RING[leg][0] if leg[1] != "f" else NEIGHBOUR_RING[leg][1],) for leg in LEG_NAMES
    },
    # each side of the body a chain front-middle-rear, no information across the body
    "two_sides": {leg: _same_side_chain(leg) for leg in LEG_NAMES},
    # every leg sees every other leg (the complete graph)
    "centralized": {leg: tuple(other for other in LEG_NAMES if other != leg) for leg in LEG_NAMES},
}
"""Which legs each leg controller sees, by graph name (2020 paper and its 2021 follow-up's variants)."""


def neighbour_graph(name: str) -> dict[str, tuple[str, ...]]:
    if name not in NEIGHBOUR_GRAPHS:
        raise ConfigError(f"unknown neighbour graph '{name}'; accepted: {sorted(NEIGHBOUR_GRAPHS)}")
    return NEIGHBOUR_GRAPHS[name]


def leg_input_indices(layout: ObservationLayout, graph: str) -> list[list[int]]:
    """For each leg in order, the observation indices its controller reads under ``graph``."""
    edges = neighbour_graph(graph)
    return [layout.neighbourhood_indices(leg, edges[leg]) for leg in LEG_NAMES]
