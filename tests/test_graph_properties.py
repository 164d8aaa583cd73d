"""The viewpoint lattice and its edges (pursuit/graph.py) against a brute-force reference (Hypothesis).

Rules as pursuit/graph.py's docstring and DESIGN.md state them: lattice points ``step`` cells apart,
centred on the map; a point on an obstacle moves to the nearest free cell within half a spacing
(ties: lower row, then lower column), else there is no node; each node links to the nodes of its
5 x 5 lattice stencil whose straight segment between the two cell centres touches only free cells,
corners included. The reference tests each stencil pair against every obstacle cell's closed square
in exact rational arithmetic (``fractions``), so no grazing or corner touch can slip through.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from viper_sim.maps import OccupancyMap
from viper_sim.pursuit.graph import SLOT_OFFSETS, NodeLayout, lattice_step_cells


def segment_touches_square(a, b, r, c) -> bool:
    """Does the segment from cell centre a to cell centre b (row, col) meet the closed square of cell (r, c)?"""
    t0, t1 = Fraction(0), Fraction(1)
    for k, lo in ((0, Fraction(2 * r - 1, 2)), (1, Fraction(2 * c - 1, 2))):
        hi = lo + 1
        d = Fraction(b[k] - a[k])
        if d == 0:
            if not lo <= a[k] <= hi:
                return False
            continue
        ta, tb = (lo - a[k]) / d, (hi - a[k]) / d
        t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
    return t0 <= t1


def reference_layout(free: np.ndarray, step: int):
    rows, cols = free.shape
    lat_r, lat_c = (rows - 1) // step + 1, (cols - 1) // step + 1
    r0, c0 = ((rows - 1) - (lat_r - 1) * step) // 2, ((cols - 1) - (lat_c - 1) * step) // 2
    half2 = (step / 2) ** 2
    nodes = {}
    for i in range(lat_r):
        for j in range(lat_c):
            r, c = r0 + i * step, c0 + j * step
            if free[r, c]:
                nodes[i * lat_c + j] = (r, c)
                continue
            options = [(dr * dr + dc * dc, r + dr, c + dc) for dr in range(-step, step + 1)
                       for dc in range(-step, step + 1)
                       if 0 < dr * dr + dc * dc <= half2 + 1e-9 and 0 <= r + dr < rows and 0 <= c + dc < cols
                       and free[r + dr, c + dc]]
            if options:
                _, rr, cc = min(options)
                nodes[i * lat_c + j] = (rr, cc)
    walls = [tuple(x) for x in np.argwhere(~free)]
    edges = set()
    for a_id, a in nodes.items():
        ai, aj = divmod(a_id, lat_c)
        for dr, dc in SLOT_OFFSETS:
            if dr == 0 and dc == 0:
                continue
            bi, bj = ai + dr, aj + dc
            b_id = bi * lat_c + bj
            if not (0 <= bi < lat_r and 0 <= bj < lat_c) or b_id not in nodes:
                continue
            b = nodes[b_id]
            lo_r, hi_r = min(a[0], b[0]) - 1, max(a[0], b[0]) + 1
            lo_c, hi_c = min(a[1], b[1]) - 1, max(a[1], b[1]) + 1
            if not any(segment_touches_square(a, b, r, c) for r, c in walls
                       if lo_r <= r <= hi_r and lo_c <= c <= hi_c):
                edges.add((a_id, b_id))
    return nodes, edges


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), rows=st.integers(5, 20), cols=st.integers(5, 20),
       spacing=st.sampled_from([0.4, 0.8, 1.2, 1.6, 2.0]), density=st.sampled_from([0.05, 0.15, 0.3]))
def test_nodes_and_edges_match_the_brute_force_reference(seed, rows, cols, spacing, density):
    rng = np.random.default_rng(seed)
    free = rng.random((rows, cols)) >= density
    occ = OccupancyMap.from_free(free, cell_size=0.4, name="random")
    step = lattice_step_cells(spacing, 0.4)
    assert step == max(1, round(spacing / 0.4))
    layout = NodeLayout(occ, spacing)
    nodes, edges = reference_layout(free, step)
    assert set(np.flatnonzero(layout.valid).tolist()) == set(nodes)
    for node, rc in nodes.items():
        assert tuple(layout.cell_rc[node]) == rc
        np.testing.assert_allclose(layout.xy[node], [rc[1] * 0.4, rc[0] * 0.4])
    got = set(zip(layout.edge_a.tolist(), layout.edge_b.tolist()))
    assert got | {(b, a) for a, b in got} == edges
    lat_c = layout.lat_cols
    for a, b, k in zip(layout.edge_a, layout.edge_b, layout.edge_slot):
        assert (b // lat_c - a // lat_c, b % lat_c - a % lat_c) == tuple(SLOT_OFFSETS[k])
    lengths = {(a, b): np.hypot(*(np.subtract(nodes[b], nodes[a]) * 0.4)) for a, b in got}
    np.testing.assert_allclose(layout.edge_length, [lengths[(a, b)] for a, b in zip(layout.edge_a, layout.edge_b)])
