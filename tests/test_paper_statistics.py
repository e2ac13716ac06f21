"""Paper method, Tables 1-2: Ratio = (F - Del) / F and the Average row, checked against the paper's own rows."""

from __future__ import annotations

import pytest

from kfusd.paper.statistics import PartRow, average_row, format_table

# (part, F, H, P, B, Lap, Del, printed Ratio %) as printed in the paper
TABLE_1 = [
    ("hip", 51, 15, 9, 20, 33, 25, 51.0),
    ("chest", 51, 21, 18, 21, 41, 26, 49.0),
    ("neck", 51, 21, 22, 21, 40, 28, 45.1),
    ("head", 51, 19, 27, 21, 38, 29, 45.1),
    ("shoulder (R)", 51, 24, 13, 16, 35, 21, 58.8),
    ("upper arm (R)", 51, 18, 20, 20, 34, 29, 43.1),
    ("fore arm (R)", 51, 23, 13, 29, 36, 25, 51.0),
    ("hand (R)", 25, 9, 11, 9, 12, 10, 60.0),
    ("shoulder (L)", 51, 24, 32, 16, 44, 31, 39.2),
    ("upper arm (L)", 51, 20, 25, 22, 39, 28, 45.1),
    ("fore arm (L)", 51, 23, 23, 19, 37, 27, 47.1),
    ("hand (L)", 25, 10, 12, 10, 14, 13, 48.0),
    ("thigh (R)", 51, 32, 20, 13, 39, 28, 45.1),
    ("calf (R)", 51, 18, 23, 14, 33, 27, 47.1),
    ("foot (R)", 51, 32, 20, 20, 41, 30, 41.2),
    ("thigh (L)", 51, 26, 16, 16, 35, 26, 49.0),
    ("calf (L)", 51, 17, 21, 20, 36, 25, 51.0),
    ("foot (L)", 51, 25, 19, 16, 37, 26, 49.0),
]
TABLE_2 = [
    ("hip", 62, 13, 23, 24, 38, 27, 56.5),
    ("chest", 62, 23, 24, 32, 51, 31, 50.0),
    ("neck", 62, 19, 32, 18, 42, 28, 54.8),
    ("head", 62, 18, 33, 22, 44, 30, 51.6),
    ("shoulder (R)", 62, 21, 18, 27, 41, 24, 61.3),
    ("upper arm (R)", 62, 27, 24, 24, 46, 31, 50.0),
    ("fore arm (R)", 62, 29, 23, 29, 44, 35, 43.5),
    ("hand (R)", 25, 9, 11, 9, 12, 10, 60.0),
    ("shoulder (L)", 62, 24, 30, 26, 48, 34, 45.2),
    ("upper arm (L)", 62, 25, 27, 26, 47, 30, 51.6),
    ("fore arm (L)", 62, 15, 29, 13, 38, 30, 51.6),
    ("hand (L)", 25, 10, 12, 10, 14, 13, 48.0),
    ("thigh (R)", 62, 47, 27, 27, 56, 30, 51.6),
    ("calf (R)", 62, 25, 23, 27, 45, 35, 43.5),
    ("foot (R)", 62, 35, 30, 21, 53, 36, 41.9),
    ("thigh (L)", 62, 37, 21, 21, 51, 28, 54.8),
    ("calf (L)", 62, 26, 31, 32, 50, 30, 51.6),
    ("foot (L)", 62, 28, 35, 18, 54, 30, 51.6),
]


def rows(table):
    return [PartRow(name, f, (h, p, b), lap, d) for name, f, h, p, b, lap, d, _ in table]


@pytest.mark.parametrize(
    "table, expected",
    [
        (TABLE_1, ((20.9, 19.1, 17.9), 34.7, 25.2, 47.6)),
        (TABLE_2, ((23.9, 25.2, 22.6), 43.0, 28.4, 50.9)),
    ],
)
def test_average_row_reproduces_the_papers(table, expected):
    avg = average_row(rows(table))
    axes, lap, kept, ratio = expected
    assert tuple(round(a, 1) for a in avg.axes) == axes
    assert round(avg.lap, 1) == lap
    assert round(avg.kept, 1) == kept
    assert round(100 * avg.ratio, 1) == ratio
    # the paper's Average ratio is from the mean F and Del, not the mean of the row ratios
    mean_of_ratios = sum(r.ratio for r in rows(table)) / len(table)
    assert round(100 * mean_of_ratios, 1) != ratio


def test_row_ratio_is_share_removed_as_printed():
    mismatched = []
    for table in (TABLE_1, TABLE_2):
        for row, printed in zip(rows(table), (t[-1] for t in table), strict=True):
            if round(100 * row.ratio, 1) != printed:
                mismatched.append((row.name, round(100 * row.ratio, 1), printed))
    # one misprint in the paper: Table 1 head, (51 - 29) / 51 = 43.1%, printed 45.1%
    assert mismatched == [("head", 43.1, 45.1)]


def test_plain_text_table_in_the_papers_layout():
    text = format_table(rows(TABLE_1), title="Table 1")
    lines = text.splitlines()
    assert lines[0] == "Table 1"
    assert lines[1].split() == ["Parts", "F", "H/P/B", "Lap", "Del", "Ratio"]
    hip = next(line for line in lines if line.startswith("hip"))
    assert "15/ 9/20" in hip and hip.split()[-3:] == ["33", "25", "51.0%"]
    avg = lines[-1]
    assert avg.startswith("Average")
    assert "20.9/19.1/17.9" in avg and avg.split()[-3:] == ["34.7", "25.2", "47.6%"]
    assert len(lines) == 2 + 1 + 18 + 1
