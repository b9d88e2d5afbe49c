"""Gait metrics and the footfall diagram (melacli.eval.gait) on hand-made contact patterns."""

from __future__ import annotations

import math

import numpy as np
import pytest

from melacli.eval.gait import (
    cadence,
    contact_correlations,
    gait_metrics,
    heading_drift_deg,
    plot_footfall,
    stride_period,
    swing_apex,
    touchdowns_per_stride,
)

DT = 0.04


def trot(n_periods: int = 6, period_rows: int = 16) -> np.ndarray:
    """A perfect trot: (FL, HR) down for the first half of each period, (FR, HL) the second."""
    half = period_rows // 2
    a = np.tile(np.r_[np.ones(half), np.zeros(half)], n_periods).astype(bool)
    return np.stack([a, ~a, ~a, a], axis=1)


def test_perfect_trot_has_diagonals_in_phase_and_anti_phase() -> None:
    diag, anti = contact_correlations(trot())
    assert diag == pytest.approx(1.0)
    assert anti == pytest.approx(-1.0)


def test_pace_is_not_a_trot() -> None:
    c = trot()
    pace = np.stack([c[:, 0], c[:, 1], c[:, 0], c[:, 1]], axis=1)  # FL with HL: lateral pairs
    diag, anti = contact_correlations(pace)
    assert diag == pytest.approx(-1.0)
    assert anti == pytest.approx(0.0)  # two cross pairs +1, two -1


def test_stride_period_is_the_touchdown_interval() -> None:
    assert stride_period(trot(period_rows=16), DT) == pytest.approx(16 * DT)
    assert stride_period(trot(period_rows=14), DT) == pytest.approx(14 * DT)
    assert math.isnan(stride_period(np.ones((50, 4), bool), DT))  # no touchdown: standing


def test_cadence_is_not_shortened_by_a_double_tap() -> None:
    """A front foot that touches down twice per cycle halves the median touchdown interval of
    that foot but not the cadence; the touchdown count shows the extra step."""
    c = trot(n_periods=12, period_rows=16)  # period 0.64 s at 25 Hz
    assert cadence(c, DT) == pytest.approx(16 * DT, abs=0.005)  # an eighth of a row
    tapped = c.copy()
    for start in range(0, len(c), 16):  # FL: in contact rows 0-7; lifts on rows 3-4
        tapped[start + 3 : start + 5, 0] = False
    assert stride_period(tapped[:, :1], DT) < 16 * DT  # FL alone: half its intervals shorter
    assert cadence(tapped, DT) == pytest.approx(16 * DT, abs=0.02)
    td = touchdowns_per_stride(tapped, DT, cadence(tapped, DT))
    assert td[0] == pytest.approx(2.0, abs=0.2) and td[3] == pytest.approx(1.0, abs=0.1)
    m = gait_metrics(tapped, np.zeros(len(c)), DT)
    assert m["touchdowns_front"] == pytest.approx(1.5, abs=0.15)
    assert m["touchdowns_hind"] == pytest.approx(1.0, abs=0.1)
    assert math.isnan(cadence(np.ones((50, 4), bool), DT))  # standing: no period


def test_standing_has_no_defined_correlation_and_full_duty() -> None:
    m = gait_metrics(np.ones((50, 4), bool), np.zeros(50), DT)
    assert math.isnan(m["diagonal_corr"]) and math.isnan(m["anti_corr"])
    assert m["duty_factor"] == 1.0
    assert m["heading_drift_deg"] == 0.0


def test_swing_apex_over_the_lift_off_height() -> None:
    """Half-sine swings of 6 cm from the floor and, on the front feet, from a 5 cm step: the
    apex counts from where each foot left the ground; unfinished swings and a foot that never
    lifts count for nothing."""
    c = trot(n_periods=4, period_rows=16)
    h = np.zeros(c.shape)
    for f in range(4):
        air = np.flatnonzero(~c[:, f])
        for run in np.split(air, np.flatnonzero(np.diff(air) > 1) + 1):
            h[run, f] = 0.06 * np.sin(np.pi * (np.arange(len(run)) + 1) / (len(run) + 1))
    h[:, :2] += 0.05  # the front feet trot on a 5 cm step
    apex = 0.06 * np.sin(np.pi * 4 / 9)  # 8-row swings: the sampled peak
    assert swing_apex(c, h) == pytest.approx(apex)
    assert gait_metrics(c, np.zeros(len(c)), DT, h)["swing_apex_m"] == pytest.approx(apex)
    assert "swing_apex_m" not in gait_metrics(c, np.zeros(len(c)), DT)
    assert math.isnan(swing_apex(np.ones((50, 4), bool), np.zeros((50, 4))))


def test_heading_drift_wraps() -> None:
    assert heading_drift_deg(np.array([0.0, 0.1, math.radians(10)])) == pytest.approx(10.0)
    y = np.array([math.radians(175), math.radians(-175)])  # crossing +-180: +10 deg
    assert heading_drift_deg(y) == pytest.approx(10.0)


def test_footfall_png_is_written_atomically(tmp_path) -> None:
    c = trot()
    t = (np.arange(len(c)) + 1) * DT
    out = plot_footfall(tmp_path / "flat_footfall.png", c, t, title="flat", info={"diag": "1.00"})
    assert out.exists() and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["flat_footfall.png"]
