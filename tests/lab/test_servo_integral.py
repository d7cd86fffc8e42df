"""The chunk-level integral action of the servo walls (``gcrflow.lab.loading.servo_integrate``)
with its anti-windup: errors of the target or more are not integrated and the correction is
bounded, so a wall that left the sample does not come back with a wound-up bias (the CBR
surcharge plates' limit cycle at slow piston speeds, docs/cli.md)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from gcrflow.lab import loading
from gcrflow.lab.loading import (
    SERVO_INTEGRAL_BAND,
    SERVO_INTEGRAL_LIMIT,
    LoadingState,
    servo_integrate,
)

TARGET = 100.0


def _integrate(monkeypatch, state: LoadingState, force: float, integral: float = 0.3) -> float:
    """One chunk's integration with wall 0 carrying ``force``; returns its bias."""
    result = SimpleNamespace(scene=SimpleNamespace(walls=SimpleNamespace(
        servo=np.array([1, 0], np.int8))))
    monkeypatch.setattr(loading, "wall_normal_forces", lambda _: np.array([force, 0.0]))
    servo_integrate(state, result, integral)
    return state.marks.get("servo_bias_0", 0.0)


def _state() -> LoadingState:
    return LoadingState(scene=None, marks={"servo_target_0": TARGET})


def test_in_band_errors_are_integrated(monkeypatch):
    state = _state()
    assert _integrate(monkeypatch, state, 80.0) == pytest.approx(0.3 * 20.0)
    assert _integrate(monkeypatch, state, 90.0) == pytest.approx(0.3 * 30.0)
    assert "servo_bias_1" not in state.marks  # a wall not under servo control


@pytest.mark.parametrize("force", [0.0, TARGET * (1 + SERVO_INTEGRAL_BAND), 13 * TARGET])
def test_a_wall_off_the_sample_or_overshooting_winds_nothing_up(monkeypatch, force):
    state = _state()
    _integrate(monkeypatch, state, 80.0)
    before = state.marks["servo_bias_0"]
    for _ in range(50):
        assert _integrate(monkeypatch, state, force) == before


def test_the_correction_is_bounded(monkeypatch):
    state = _state()
    for _ in range(200):
        bias = _integrate(monkeypatch, state, 0.1 * TARGET)
    assert bias == pytest.approx(SERVO_INTEGRAL_LIMIT * TARGET)
    for _ in range(200):
        bias = _integrate(monkeypatch, state, 1.9 * TARGET)
    assert bias == pytest.approx(-SERVO_INTEGRAL_LIMIT * TARGET)
