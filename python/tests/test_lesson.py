"""`recede.lesson()` is `recede lesson --json` in-process: the same JSON, bit for bit."""

import pytest
from conftest import assert_same

import recede

# (keywords of recede.lesson, flags of `recede lesson`)
SETTINGS = {
    "defaults": ({}, []),
    "dare": (
        {"ts": 0.01, "horizon": 10, "terminal": "dare"},
        ["--ts", "0.01", "--horizon", "10", "--terminal", "dare"],
    ),
    "x0_target": (
        {"x0": [1, -0.5], "target": 0.2},
        ["--x0=1,-0.5", "--target", "0.2"],
    ),
    "weights": (
        {"q": [3.0, 0.5], "r": 0.02, "inertia": 2.5, "duration": 0.5},
        ["--q", "3,0.5", "--r", "0.02", "--inertia", "2.5", "--duration", "0.5"],
    ),
}


@pytest.mark.parametrize("name", list(SETTINGS))
def test_lesson_equals_cli_json(name, cli_json):
    kwargs, flags = SETTINGS[name]
    want = cli_json("lesson", "--json", *flags)
    got = recede.lesson(**kwargs)
    assert_same(got, want, "lesson")


def test_lesson_settings_are_the_ones_given():
    # The settings echoed back are the inputs (as floats), and the trajectory has one entry
    # per step.
    got = recede.lesson(ts=0.01, horizon=10, terminal="dare", x0=[1, -0.5], target=0.2)
    s = got["settings"]
    assert s["ts"] == 0.01 and s["horizon"] == 10 and s["terminal"] == "dare"
    assert list(s["x0"]) == [1.0, -0.5] and s["target"] == 0.2
    assert got["steps"] == 100  # 1 s at 10 ms
    assert len(got["trajectory"]) == got["steps"]
    # With P = DARE, K_N equals the LQR gain (README, lesson §5).
    assert got["k_n_equals_k_lqr"] is True
    assert got["lyapunov_decrease_holds"] is True


def test_lesson_defaults_are_the_lessons():
    got = recede.lesson()
    # The README's figures of the lesson's example (12 decimals).
    assert [round(x, 12) for x in got["K_N"][0]] == [-5.204859280198, -3.621290698566]
    assert [round(x, 12) for x in got["K_lqr"][0]] == [-9.467093672155, -5.281739638040]
    assert got["lyapunov_decrease_holds"] is False
