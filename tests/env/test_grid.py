"""Grid core: the bitboard BFS used on the reset path agrees with the array BFS."""

import numpy as np

from uavnav.env.grid import UNREACHABLE, bfs_distances, occupancy, shortest_path_length


def test_bitboard_bfs_matches_array_bfs_on_random_maps():
    rng = np.random.default_rng(0)
    for _ in range(500):
        a = int(rng.integers(10, 25))
        occ = rng.random((a, a)) < rng.random() * 0.5
        s = (int(rng.integers(a)), int(rng.integers(a)))
        g = (int(rng.integers(a)), int(rng.integers(a)))
        assert shortest_path_length(occ, s, g) == bfs_distances(occ, s)[g]


def test_bfs_edges():
    occ = occupancy([(1, 0), (0, 1)], 10)
    assert shortest_path_length(occ, (0, 0), (9, 9)) == UNREACHABLE  # boxed in
    assert shortest_path_length(occ, (1, 0), (9, 9)) == UNREACHABLE  # starts in an obstacle
    assert shortest_path_length(occ, (5, 5), (5, 5)) == 0
    # no wrap-around from the top of one column to the bottom of the next
    wall = occupancy([(x, y) for x in range(10) for y in range(10) if x == 4 and y != 9], 10)
    assert shortest_path_length(wall, (3, 9), (5, 0)) == 2 + 9
    batch = np.stack([occ, wall])
    np.testing.assert_array_equal(shortest_path_length(batch, (3, 9), (5, 0)), [11, 11])
