"""The REBA and RULA lookup tables, typed from the original papers, and the band rule for angles.

Band rule: each method follows its own paper's wording. REBA writes the next band as ">x" (neck "0-20 flexion: 1,
>20: 2", so 20 deg scores 1; upper arm "45-90: 3, >90: 4", so 90 deg scores 3): a REBA boundary angle belongs to the
band nearer neutral. RULA writes "x or more" (neck "3 for 20 deg or more flexion", trunk "4 for 60 deg or more",
upper arm "4 for 90 deg or more", wrist "3 for 15 deg or more"): a RULA boundary angle belongs to the band further
from neutral. Where a paper names both ends (lower arm "60-100: 1, less than 60 or more than 100: 2"; RULA upper arm
"extension greater than 20 deg"; REBA knee "between 30 and 60 deg"; REBA load "<5 kg, 5-10 kg, >10 kg"), its words
decide: 60 and 100 deg score 1, 20 deg extension scores 1, 30 deg of knee flexion adds 1, 5 and 10 kg add 1.
"Upright" and "neutral" postures carry no tolerance in the papers; a measured angle is never exactly 0, so an
angle whose magnitude is at most ``neutral_tol_deg`` counts as neutral (default :data:`NEUTRAL_TOL_DEG`).

References
----------
Hignett S., McAtamney L. (2000), Rapid Entire Body Assessment (REBA), Applied Ergonomics 31(2):201-205
(Tables A, B, C). McAtamney L., Corlett E.N. (1993), RULA: a survey method for the investigation of work-related
upper limb disorders, Applied Ergonomics 24(2):91-99 (Tables A, B, C).
"""

from __future__ import annotations

import numpy as np

__all__ = ["NEUTRAL_TOL_DEG", "REBA_TABLE_A", "REBA_TABLE_B", "REBA_TABLE_C", "RULA_TABLE_A", "RULA_TABLE_B",
           "RULA_TABLE_C", "band"]

NEUTRAL_TOL_DEG = 5.0
"""Magnitude (deg) up to which an angle counts as "upright" / "neutral" (a choice: the papers give no tolerance)."""


def band(x, edges, upper: bool = False) -> np.ndarray:
    """0-based band index of ``x`` among ascending ``edges``; an angle equal to an edge falls in the lower band,
    or in the upper band with ``upper=True``."""
    return np.searchsorted(np.asarray(edges, dtype=float), x, side="right" if upper else "left")


# REBA Table A, Hignett & McAtamney (2000): [trunk 1..5][neck 1..3][legs 1..4].
REBA_TABLE_A = np.array([
    # neck 1          neck 2          neck 3
    [[1, 2, 3, 4], [1, 2, 3, 4], [3, 3, 5, 6]],   # trunk 1
    [[2, 3, 4, 5], [3, 4, 5, 6], [4, 5, 6, 7]],   # trunk 2
    [[2, 4, 5, 6], [4, 5, 6, 7], [5, 6, 7, 8]],   # trunk 3
    [[3, 5, 6, 7], [5, 6, 7, 8], [6, 7, 8, 9]],   # trunk 4
    [[4, 6, 7, 8], [6, 7, 8, 9], [7, 8, 9, 9]],   # trunk 5
], dtype=np.int8)

# REBA Table B, Hignett & McAtamney (2000): [upper arm 1..6][lower arm 1..2][wrist 1..3].
REBA_TABLE_B = np.array([
    [[1, 2, 2], [1, 2, 3]],   # upper arm 1
    [[1, 2, 3], [2, 3, 4]],   # upper arm 2
    [[3, 4, 5], [4, 5, 5]],   # upper arm 3
    [[4, 5, 5], [5, 6, 7]],   # upper arm 4
    [[6, 7, 8], [7, 8, 8]],   # upper arm 5
    [[7, 8, 8], [8, 9, 9]],   # upper arm 6
], dtype=np.int8)

# REBA Table C, Hignett & McAtamney (2000): [score A 1..12][score B 1..12].
REBA_TABLE_C = np.array([
    [1, 1, 1, 2, 3, 3, 4, 5, 6, 7, 7, 7],
    [1, 2, 2, 3, 4, 4, 5, 6, 6, 7, 7, 8],
    [2, 3, 3, 3, 4, 5, 6, 7, 7, 8, 8, 8],
    [3, 4, 4, 4, 5, 6, 7, 8, 8, 9, 9, 9],
    [4, 4, 4, 5, 6, 7, 8, 8, 9, 9, 9, 9],
    [6, 6, 6, 7, 8, 8, 9, 9, 10, 10, 10, 10],
    [7, 7, 7, 8, 9, 9, 9, 10, 10, 11, 11, 11],
    [8, 8, 8, 9, 10, 10, 10, 10, 10, 11, 11, 11],
    [9, 9, 9, 10, 10, 10, 11, 11, 11, 12, 12, 12],
    [10, 10, 10, 11, 11, 11, 11, 12, 12, 12, 12, 12],
    [11, 11, 11, 11, 12, 12, 12, 12, 12, 12, 12, 12],
    [12, 12, 12, 12, 12, 12, 12, 12, 12, 12, 12, 12],
], dtype=np.int8)

# RULA Table A, McAtamney & Corlett (1993): [upper arm 1..6][lower arm 1..3][wrist 1..4][wrist twist 1..2].
# This is the 1993 paper's table; the other circulating version differs in 31 cells, e.g. upper arm 2, lower
# arm 2, wrist 2, twist 1 is 3 here and 2 there. Upper arm 1, lower arm 3, wrist 2, twist 1 is 3 (it was 2 here
# until issue 21). Every cell is pinned in tests/test_ergo_tables.py in the paper's printed layout.
RULA_TABLE_A = np.array([
    [[[1, 2], [2, 2], [2, 3], [3, 3]], [[2, 2], [2, 2], [3, 3], [3, 3]], [[2, 3], [3, 3], [3, 3], [4, 4]]],
    [[[2, 3], [3, 3], [3, 4], [4, 4]], [[3, 3], [3, 3], [3, 4], [4, 4]], [[3, 4], [4, 4], [4, 4], [5, 5]]],
    [[[3, 3], [4, 4], [4, 4], [5, 5]], [[3, 4], [4, 4], [4, 4], [5, 5]], [[4, 4], [4, 4], [4, 5], [5, 5]]],
    [[[4, 4], [4, 4], [4, 5], [5, 5]], [[4, 4], [4, 4], [4, 5], [5, 5]], [[4, 4], [4, 5], [5, 5], [6, 6]]],
    [[[5, 5], [5, 5], [5, 6], [6, 7]], [[5, 6], [6, 6], [6, 7], [7, 7]], [[6, 6], [6, 7], [7, 7], [7, 8]]],
    [[[7, 7], [7, 7], [7, 8], [8, 9]], [[8, 8], [8, 8], [8, 9], [9, 9]], [[9, 9], [9, 9], [9, 9], [9, 9]]],
], dtype=np.int8)

# RULA Table B, McAtamney & Corlett (1993): [neck 1..6][trunk 1..6][legs 1..2].
RULA_TABLE_B = np.array([
    [[1, 3], [2, 3], [3, 4], [5, 5], [6, 6], [7, 7]],
    [[2, 3], [2, 3], [4, 5], [5, 5], [6, 7], [7, 7]],
    [[3, 3], [3, 4], [4, 5], [5, 6], [6, 7], [7, 7]],
    [[5, 5], [5, 6], [6, 7], [7, 7], [7, 7], [8, 8]],
    [[7, 7], [7, 7], [7, 8], [8, 8], [8, 8], [8, 8]],
    [[8, 8], [8, 8], [8, 8], [8, 9], [9, 9], [9, 9]],
], dtype=np.int8)

# RULA Table C, McAtamney & Corlett (1993): [score C 1..8+][score D 1..7+].
RULA_TABLE_C = np.array([
    [1, 2, 3, 3, 4, 5, 5],
    [2, 2, 3, 4, 4, 5, 5],
    [3, 3, 3, 4, 4, 5, 6],
    [3, 3, 3, 4, 5, 6, 6],
    [4, 4, 4, 5, 6, 7, 7],
    [4, 4, 5, 6, 6, 7, 7],
    [5, 5, 6, 6, 7, 7, 7],
    [5, 5, 6, 7, 7, 7, 7],
], dtype=np.int8)
