"""`recede track --html` and `recede replay DIR`: the page a run writes, opened in headless
Chromium at two times of the run (the page of src/replay.py itself: test_replay.py)."""

import numpy as np
import pytest
from test_replay import SHOT_SIZE, background, browser, off_background, pixels, solid  # noqa: F401

import chromium


@pytest.fixture(scope="module")
def run_dir(cli, tmp_path_factory):
    # The saturating start: the arm swings 0.3 rad back to the reference within 0.5 s.
    out = tmp_path_factory.mktemp("replay") / "run"
    cli("track", "--robot", "panda", "--offset", "0.3", "--duration", "1.5", "--out", out,
        "--html")
    return out


def test_the_run_page_moves_and_shows_the_arm(run_dir, browser, tmp_path):
    page = run_dir / "replay.html"
    start = chromium.screenshot(page, tmp_path / "start.png", fragment="t=0", size=SHOT_SIZE,
                                chromium=browser)
    later = chromium.screenshot(page, tmp_path / "later.png", fragment="t=1", size=SHOT_SIZE,
                                chromium=browser)
    print(f"screenshots: {start} {later}")
    a, b = pixels(start), pixels(later)
    assert np.array_equal(background(a), background(b))
    # As in test_replay.py: the page without arms has 3.5 % off the background, 0.9 % solid.
    for image in (a, b):
        assert image.std() > 10
        assert float(off_background(image).mean()) > 0.07
        assert float(solid(off_background(image)).mean()) > 0.04
    # The arm starts 0.3 rad off its ghost on every joint and has reached it by 1 s: 12.7 %
    # of the pixels changed by more than 24 levels.
    changed = float((np.abs(a - b).max(axis=2) > 24).mean())
    assert changed > 0.05, f"only {changed:.1%} of the pixels changed between 0 s and 1 s"


def test_replay_rewrites_the_page_of_a_run(run_dir, cli, tmp_path):
    out = tmp_path / "again.html"
    printed = cli("replay", run_dir, "--html", out)
    assert "the URDF's meshes" in printed
    assert out.stat().st_size > 1_000_000
