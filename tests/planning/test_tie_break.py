"""The "mass" tie-break: the end state with the most predicted mass soon in reach."""

import math

import numpy as np

from companion.planning.platform import CoordinatedTurn, PlatformState
from companion.planning.tie_break import most_mass_in_reach, nearest_end


def test_mass_prefers_the_ring_of_roads_to_its_empty_mean():
    """A cloud on a ring (roads around a block): its mean is the empty centre. "distance" aims
    there; "mass" picks the candidate ending beside the ring, facing along it."""
    rng = np.random.default_rng(0)
    ang = rng.uniform(0.0, 2.0 * math.pi, 2000)
    ring = 250.0 * np.stack([np.cos(ang), np.sin(ang)], axis=1) + rng.normal(0.0, 2.0, (2000, 2))
    state = PlatformState(-120.0, 0.0, 0.0, 20.0, 150.0)  # inside the ring, heading north
    platform = CoordinatedTurn(0.2)
    # straight toward the centre's side, or turning west toward the ring's nearest part
    controls = np.array([[0.0] * 6, [-0.2] * 6, [0.2] * 6])
    rollout = platform.rollout(state, controls, 1.0)
    tied = np.ones(3, bool)
    mean = ring.mean(axis=0)
    assert nearest_end(rollout, tied, mean) == 0  # straight on ends nearest the centre
    best = most_mass_in_reach(rollout, tied, ring, np.zeros(2000), 20.0, 100.0, 6.0)
    ends = np.stack([rollout.north[:, -1], rollout.east[:, -1]], axis=1)
    gap = np.abs(np.linalg.norm(ends, axis=1) - 250.0)
    assert best != 0 and gap[best] < gap[0]


def test_mass_only_chooses_among_tied_candidates_and_weights_count():
    """Weights decide: the heavy cluster wins over the light one, and an untied candidate is
    never chosen."""
    x = np.vstack([np.full((50, 2), [0.0, 150.0]), np.full((50, 2), [0.0, -150.0])])
    lw = np.concatenate([np.full(50, math.log(0.9)), np.full(50, math.log(0.1))])
    state = PlatformState(0.0, 0.0, 0.0, 20.0, 150.0)  # heading north between the two
    platform = CoordinatedTurn(0.2)
    controls = np.array([[0.0] * 6, [0.2] * 6, [-0.2] * 6])
    rollout = platform.rollout(state, controls, 1.0)
    assert most_mass_in_reach(rollout, np.ones(3, bool), x, lw, 20.0, 100.0, 6.0) == 1  # right
    flipped = most_mass_in_reach(rollout, np.ones(3, bool), x, lw[::-1], 20.0, 100.0, 6.0)
    assert flipped == 2  # the heavy cluster on the left: the left turn
    tied = np.array([True, False, True])
    assert most_mass_in_reach(rollout, tied, x, lw, 20.0, 100.0, 6.0) in (0, 2)
