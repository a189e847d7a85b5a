"""``delta-calib compare``: per-key differences in std units, checked against arithmetic done
here, a Monte Carlo of two runs drawn with their stated std, and the bad-input rules."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from identification.cli import main
from identification.errors import InputFileError
from identification.outputs.result_comparison import (
    IdentifiedValues,
    compare_files,
    compare_results,
    format_comparison,
)


def _write(path, obj) -> str:
    path.write_text(obj if isinstance(obj, str) else json.dumps(obj), encoding="utf-8")
    return str(path)


A = {
    "parameters": {"rod_mm": 0.50, "delta_radius_mm": 1.00, "carriage_1_off_mm": -0.30, "only_a_deg": 0.2,
                   "known_mm": 1.0},
    "std": {"rod_mm": 0.10, "delta_radius_mm": 0.05, "carriage_1_off_mm": 0.02, "only_a_deg": 0.05},
    "residuals": [0.1, 0.2],
}
B = {
    "parameters": {"rod_mm": 0.90, "delta_radius_mm": 0.40, "carriage_1_off_mm": -0.30, "known_mm": 1.5,
                   "only_b_mm": -0.1},
    "std": {"rod_mm": 0.20, "delta_radius_mm": 0.05, "carriage_1_off_mm": 0.0, "only_b_mm": 0.4},
}


def test_rows_match_hand_arithmetic(tmp_path):
    comparison = compare_files(_write(tmp_path / "a.json", A), _write(tmp_path / "b.json", B))
    rows = {row.key: row for row in comparison.rows}
    assert [row.key for row in comparison.rows] == [
        "rod_mm", "delta_radius_mm", "carriage_1_off_mm", "only_a_deg", "known_mm", "only_b_mm"]
    rod = rows["rod_mm"]
    assert rod.difference == pytest.approx(0.4)
    assert rod.combined_std == pytest.approx(math.sqrt(0.1**2 + 0.2**2))
    assert rod.std_units == pytest.approx(0.4 / math.sqrt(0.05))   # 1.789: not flagged
    assert not rod.flagged
    radius = rows["delta_radius_mm"]
    assert radius.std_units == pytest.approx(-0.6 / math.sqrt(2 * 0.05**2))   # -8.49
    assert radius.flagged
    same = rows["carriage_1_off_mm"]
    assert same.difference == 0.0 and same.std_units == 0.0 and not same.flagged
    only_a = rows["only_a_deg"]        # absent from B: read as 0 (docs/comparing_results.md), with no std of its own
    assert only_a.value_b is None and only_a.difference == pytest.approx(-0.2)
    assert only_a.std_units == pytest.approx(-4.0) and only_a.flagged
    only_b = rows["only_b_mm"]
    assert only_b.value_a is None and only_b.std_units == pytest.approx(-0.25) and not only_b.flagged
    known = rows["known_mm"]           # no std on either side: nothing to weigh the difference by
    assert known.combined_std is None and known.std_units is None and not known.flagged
    assert [row.key for row in comparison.flagged] == ["delta_radius_mm", "only_a_deg"]


def test_zero_std_with_a_difference_is_flagged():
    a = IdentifiedValues("a", {"k_mm": 1.0}, {"k_mm": 0.0})
    b = IdentifiedValues("b", {"k_mm": 1.1}, {"k_mm": 0.0})
    row = compare_results(a, b).rows[0]
    assert row.flagged and row.std_units is None
    assert "inf !" in format_comparison(compare_results(a, b))


def test_std_units_are_standard_normal_for_two_honest_runs():
    """Two runs of the same truth, each off by its stated std: the std units have unit spread
    and about 0.27 % of them pass 3 (Monte Carlo, 20000 pairs)."""
    rng = np.random.default_rng(0)
    n = 20000
    std_a, std_b = rng.uniform(0.01, 1.0, n), rng.uniform(0.01, 1.0, n)
    truth = rng.normal(0, 5, n)
    keys = [f"k{i}_mm" for i in range(n)]
    a = IdentifiedValues("a", dict(zip(keys, truth + rng.normal(0, std_a))), dict(zip(keys, std_a)))
    b = IdentifiedValues("b", dict(zip(keys, truth + rng.normal(0, std_b))), dict(zip(keys, std_b)))
    comparison = compare_results(a, b)
    units = np.array([row.std_units for row in comparison.rows])
    assert np.std(units) == pytest.approx(1.0, abs=0.03)
    assert 0.0015 < len(comparison.flagged) / n < 0.0045


def test_table_lists_every_key(tmp_path):
    text = format_comparison(compare_files(_write(tmp_path / "a.json", A), _write(tmp_path / "b.json", B)))
    lines = text.splitlines()
    radius = next(line for line in lines if line.startswith("delta_radius_mm"))
    assert radius.split()[-2:] == ["-8.49", "!"]
    assert "2 of 6 keys differ by more than 3 std: delta_radius_mm, only_a_deg" in text
    assert "absent from one result (read as 0, held at nominal): only_a_deg, only_b_mm" in text


def test_cli_compare(tmp_path, capsys):
    a, b = _write(tmp_path / "a.json", A), _write(tmp_path / "b.json", B)
    assert main(["compare", a, b]) == 0
    out = capsys.readouterr().out
    assert "rod_mm" in out and "+1.79" in out and "differ by more than 3 std" in out
    assert main(["compare", a, b, "--threshold", "10"]) == 0
    assert "all 6 keys agree within 10 std" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "not valid JSON"),
        ('{"std": {}}', 'needs a "parameters" object'),
        ('{"parameters": [1, 2]}', 'needs a "parameters" object'),
        ('{"parameters": {"rod_mm": "0.5"}}', "parameters.rod_mm must be a number"),
        ('{"parameters": {"rod_mm": NaN}}', "parameters.rod_mm is nan"),
        ('{"parameters": {"rod_mm": 1, "rod_mm": 2}}', "key 'rod_mm' appears twice"),
        ('{"parameters": {"rod_mm": 1}, "std": {"rod_mm": -0.1}}', "std.rod_mm is -0.1"),
        ('{"parameters": {"rod_mm": 1}, "std": {"rad_mm": 0.1}}', "std.rad_mm has no value"),
        ('{"parameters": {"rod_mm": 1}, "std": 3}', "std must be an object"),
    ],
)
def test_bad_files_end_with_one_line_and_status_2(tmp_path, capsys, content, message):
    good = _write(tmp_path / "good.json", A)
    bad = _write(tmp_path / "bad.json", content)
    with pytest.raises(InputFileError, match="bad.json"):
        compare_files(good, bad)
    assert main(["compare", good, bad]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "bad.json" in err and message in err


def test_missing_file_status_2(tmp_path, capsys):
    good = _write(tmp_path / "good.json", A)
    assert main(["compare", str(tmp_path / "nowhere.json"), good]) == 2
    err = capsys.readouterr().err.strip()
    assert "nowhere.json: no such file" in err and len(err.splitlines()) == 1
