"""Every cell of the six published REBA and RULA tables, typed here in the papers' printed layout.

The literals below are laid out as the tables are printed (one printed row per line, the printed columns left to
right), independently of the nested arrays in ``sitepose.ergonomics.tables``, and compared cell by cell.

Sources
-------
REBA Tables A, B, C: Hignett S., McAtamney L. (2000), Rapid Entire Body Assessment (REBA), Applied Ergonomics
31(2):201-205, Tables 1-3 (Table A: trunk rows, neck x legs columns; Table B: upper arm rows, lower arm x wrist
columns; Table C: score A rows, score B columns).
RULA Tables A, B, C: McAtamney L., Corlett E.N. (1993), RULA: a survey method for the investigation of
work-related upper limb disorders, Applied Ergonomics 24(2):91-99, Tables 1-3 (Table A: upper arm x lower arm rows,
wrist x wrist twist columns; Table B: neck rows, trunk x legs columns; Table C: wrist/arm score rows 1..8+,
neck/trunk/leg score columns 1..7+).
"""

from __future__ import annotations

import numpy as np
import pytest

from sitepose.ergonomics.reba import RebaInputs, score_reba
from sitepose.ergonomics.rula import RulaInputs, score_rula
from sitepose.ergonomics.tables import (
    REBA_TABLE_A,
    REBA_TABLE_B,
    REBA_TABLE_C,
    RULA_TABLE_A,
    RULA_TABLE_B,
    RULA_TABLE_C,
)

# REBA Table A (Hignett & McAtamney 2000). Columns: neck 1 (legs 1 2 3 4), neck 2 (legs 1 2 3 4), neck 3 (1 2 3 4).
REBA_A_PRINTED = """
trunk1  1 2 3 4   1 2 3 4   3 3 5 6
trunk2  2 3 4 5   3 4 5 6   4 5 6 7
trunk3  2 4 5 6   4 5 6 7   5 6 7 8
trunk4  3 5 6 7   5 6 7 8   6 7 8 9
trunk5  4 6 7 8   6 7 8 9   7 8 9 9
"""
# REBA Table B. Columns: lower arm 1 (wrist 1 2 3), lower arm 2 (wrist 1 2 3).
REBA_B_PRINTED = """
upper1  1 2 2   1 2 3
upper2  1 2 3   2 3 4
upper3  3 4 5   4 5 5
upper4  4 5 5   5 6 7
upper5  6 7 8   7 8 8
upper6  7 8 8   8 9 9
"""
# REBA Table C. Rows score A 1..12, columns score B 1..12.
REBA_C_PRINTED = """
A1    1  1  1  2  3  3  4  5  6  7  7  7
A2    1  2  2  3  4  4  5  6  6  7  7  8
A3    2  3  3  3  4  5  6  7  7  8  8  8
A4    3  4  4  4  5  6  7  8  8  9  9  9
A5    4  4  4  5  6  7  8  8  9  9  9  9
A6    6  6  6  7  8  8  9  9 10 10 10 10
A7    7  7  7  8  9  9  9 10 10 11 11 11
A8    8  8  8  9 10 10 10 10 10 11 11 11
A9    9  9  9 10 10 10 11 11 11 12 12 12
A10  10 10 10 11 11 11 11 12 12 12 12 12
A11  11 11 11 11 12 12 12 12 12 12 12 12
A12  12 12 12 12 12 12 12 12 12 12 12 12
"""
# RULA Table A (McAtamney & Corlett 1993). Rows upper arm / lower arm; columns wrist 1 (twist 1 2), wrist 2 (1 2),
# wrist 3 (1 2), wrist 4 (1 2).
RULA_A_PRINTED = """
UA1 LA1  1 2  2 2  2 3  3 3
UA1 LA2  2 2  2 2  3 3  3 3
UA1 LA3  2 3  3 3  3 3  4 4
UA2 LA1  2 3  3 3  3 4  4 4
UA2 LA2  3 3  3 3  3 4  4 4
UA2 LA3  3 4  4 4  4 4  5 5
UA3 LA1  3 3  4 4  4 4  5 5
UA3 LA2  3 4  4 4  4 4  5 5
UA3 LA3  4 4  4 4  4 5  5 5
UA4 LA1  4 4  4 4  4 5  5 5
UA4 LA2  4 4  4 4  4 5  5 5
UA4 LA3  4 4  4 5  5 5  6 6
UA5 LA1  5 5  5 5  5 6  6 7
UA5 LA2  5 6  6 6  6 7  7 7
UA5 LA3  6 6  6 7  7 7  7 8
UA6 LA1  7 7  7 7  7 8  8 9
UA6 LA2  8 8  8 8  8 9  9 9
UA6 LA3  9 9  9 9  9 9  9 9
"""
# RULA Table B. Rows neck 1..6; columns trunk 1 (legs 1 2), trunk 2 (1 2), ... trunk 6 (1 2).
RULA_B_PRINTED = """
neck1  1 3  2 3  3 4  5 5  6 6  7 7
neck2  2 3  2 3  4 5  5 5  6 7  7 7
neck3  3 3  3 4  4 5  5 6  6 7  7 7
neck4  5 5  5 6  6 7  7 7  7 7  8 8
neck5  7 7  7 7  7 8  8 8  8 8  8 8
neck6  8 8  8 8  8 8  8 9  9 9  9 9
"""
# RULA Table C. Rows wrist/arm score 1..8+, columns neck/trunk/leg score 1..7+.
RULA_C_PRINTED = """
C1   1 2 3 3 4 5 5
C2   2 2 3 4 4 5 5
C3   3 3 3 4 4 5 6
C4   3 3 3 4 5 6 6
C5   4 4 4 5 6 7 7
C6   4 4 5 6 6 7 7
C7   5 5 6 6 7 7 7
C8+  5 5 6 7 7 7 7
"""


def _printed(text: str, shape) -> np.ndarray:
    rows = [line.split() for line in text.strip().splitlines()]
    cells = [[int(v) for v in r if v.isdigit()] for r in rows]
    return np.array(cells).reshape(shape)


@pytest.mark.parametrize("name, printed, table, shape", [
    ("REBA A", REBA_A_PRINTED, REBA_TABLE_A, (5, 3, 4)),
    ("REBA B", REBA_B_PRINTED, REBA_TABLE_B, (6, 2, 3)),
    ("REBA C", REBA_C_PRINTED, REBA_TABLE_C, (12, 12)),
    ("RULA A", RULA_A_PRINTED, RULA_TABLE_A, (6, 3, 4, 2)),
    ("RULA B", RULA_B_PRINTED, RULA_TABLE_B, (6, 6, 2)),
    ("RULA C", RULA_C_PRINTED, RULA_TABLE_C, (8, 7)),
])
def test_every_cell_of_the_published_table(name, printed, table, shape):
    # row labels such as "UA1 LA1", "trunk1" and "C8+" carry digits: they are dropped before the cells
    text = "\n".join(" ".join(v for v in line.split() if v.isdigit()) for line in printed.strip().splitlines())
    pub = _printed(text, shape)
    assert table.shape == pub.shape
    diff = np.argwhere(table != pub)
    assert diff.size == 0, f"{name}: cells differ at (1-based) {[tuple(d + 1) for d in diff]}"


def test_the_rula_table_a_cell_of_issue_21_through_the_scorer():
    # upper arm 1 (10 deg flexion), lower arm 3 (30 deg: 2, +1 across the midline), wrist 2 (10 deg), twist 1
    r = score_rula(RulaInputs(upper_arm_flexion_deg=10.0, lower_arm_flexion_deg=30.0,
                              lower_arm_across_midline_or_out=True, wrist_flexion_deg=10.0, wrist_twist=1))
    assert (r.upper_arm, r.lower_arm, r.wrist, r.wrist_twist, r.table_a) == (1, 3, 2, 1, 3)
    # the cell where the two circulating versions of Table A differ: the 1993 paper's 3
    r = score_rula(RulaInputs(upper_arm_flexion_deg=30.0, lower_arm_flexion_deg=30.0, wrist_flexion_deg=10.0))
    assert (r.upper_arm, r.lower_arm, r.wrist, r.table_a) == (2, 2, 2, 3)


def test_reba_table_cells_through_the_scorer():
    # trunk 1, neck 3 (25 deg flexion +1 side bend), legs 1 -> Table A 3; upper arm 3, lower arm 2, wrist 3 -> B 5
    r = score_reba(RebaInputs(neck_flexion_deg=25.0, neck_side_bent=True, upper_arm_flexion_deg=60.0,
                              lower_arm_flexion_deg=120.0, wrist_flexion_deg=20.0, wrist_deviated_or_twisted=True))
    assert (r.trunk, r.neck, r.legs, r.table_a) == (1, 3, 1, 3)
    assert (r.upper_arm, r.lower_arm, r.wrist, r.table_b) == (3, 2, 3, 5)
    assert r.table_c == REBA_TABLE_C[2, 4] == 4


@pytest.mark.parametrize("table", [REBA_TABLE_A, REBA_TABLE_B, REBA_TABLE_C, RULA_TABLE_A, RULA_TABLE_B,
                                   RULA_TABLE_C], ids=["REBA A", "REBA B", "REBA C", "RULA A", "RULA B", "RULA C"])
def test_published_tables_never_decrease_along_any_input(table):
    # the best/worst-case range over unseen inputs relies on this property of the published tables
    for axis in range(table.ndim):
        assert (np.diff(table.astype(int), axis=axis) >= 0).all()
