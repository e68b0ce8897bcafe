"""The 3D replay page of src/replay.py: the Panda with its meshes, the reference's ghost and the
end-effector paths, seen by headless Chromium at two times of the animation; the skeleton
drawn when meshes are missing; the script on a track.csv; the errors."""

import base64
import importlib.util
import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest
from conftest import PANDA_HOME, PANDA_LOCK, REPO

import chromium

PANDA_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
SHOT_SIZE = (800, 600)

# A URDF whose meshes do not exist, with a continuous joint: drawn as a skeleton.
NO_MESH_URDF = """<?xml version="1.0"?>
<robot name="no_meshes">
  <link name="base">
    <visual><geometry><mesh filename="package://missing_pkg/meshes/base.stl"/></geometry></visual>
  </link>
  <link name="upper">
    <visual><geometry><mesh filename="meshes/upper.dae"/></geometry></visual>
  </link>
  <link name="fore"/>
  <link name="tool"/>
  <joint name="turn" type="continuous">
    <parent link="base"/><child link="upper"/><origin xyz="0 0 0.3"/><axis xyz="0 0 1"/>
  </joint>
  <joint name="bend" type="revolute">
    <parent link="upper"/><child link="fore"/><origin xyz="0.4 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="10" velocity="5"/>
  </joint>
  <joint name="tool_mount" type="fixed">
    <parent link="fore"/><child link="tool"/><origin xyz="0.3 0 0"/>
  </joint>
</robot>
"""


def load_replay():
    spec = importlib.util.spec_from_file_location("replay", REPO / "src" / "replay.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


replay = load_replay()


@pytest.fixture(scope="module")
def browser():
    path = chromium.find_chromium()
    if path is None:
        reason = "Chromium not found (/usr/bin/chromium): install Debian's package `chromium`"
        print(reason)
        pytest.skip(reason)
    return path


def panda_motion(duration=2.0, step=0.01):
    """Joints 1, 2 and 4 swing 0.8 rad from home along a half cosine; the motion follows
    the reference 0.15 s late with 90 % of its amplitude."""
    times = np.arange(0.0, duration + step / 2, step)
    amplitude = np.zeros(7)
    amplitude[[0, 1, 3]] = 0.8

    def swing(t, gain):
        s = 0.5 - 0.5 * np.cos(np.pi * np.clip(t, 0.0, duration) / duration)
        return np.array(PANDA_HOME) + gain * np.outer(s, amplitude)

    return times, swing(times - 0.15, 0.9), swing(times, 1.0)


@pytest.fixture(scope="module")
def panda_page(tmp_path_factory, panda_urdf):
    times, q, q_ref = panda_motion()
    out = tmp_path_factory.mktemp("replay") / "panda.html"
    result = replay.write_replay_html(str(panda_urdf), PANDA_JOINTS, PANDA_LOCK, times.tolist(),
                                      q.tolist(), q_ref.tolist(), str(out), title="panda")
    return out, result


@pytest.fixture(scope="module")
def no_mesh_urdf(tmp_path_factory):
    path = tmp_path_factory.mktemp("urdf") / "no_meshes.urdf"
    path.write_text(NO_MESH_URDF)
    return path


def scene_commands(page):
    """The page's scene: its msgpack commands, decoded."""
    import umsgpack

    text = page.read_text(encoding="utf-8")
    body = re.search(r"var scene = \[\n(.*?)\n\];", text, re.S).group(1)
    return [umsgpack.unpackb(base64.b64decode(c)) for c in json.loads(f"[{body}]")]


def pixels(path):
    from PIL import Image

    return np.asarray(Image.open(path).convert("RGB")).astype(int)


def background(image):
    """The most frequent colour: the page's uniform background."""
    colours, counts = np.unique(image.reshape(-1, 3), axis=0, return_counts=True)
    return colours[counts.argmax()]


def off_background(image, margin=24):
    """Where the pixels are further than `margin` from the background in some channel."""
    return np.abs(image - background(image)).max(axis=2) > margin


def solid(mask):
    """`mask` less its lines one or two pixels wide (the floor grid, text): the pixels whose
    3x3 neighbourhood is all in it."""
    inner = mask[1:-1, 1:-1].copy()
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            inner &= mask[dy:dy + mask.shape[0] - 2, dx:dx + mask.shape[1] - 2]
    return inner


def test_panda_page_uses_the_meshes(panda_page):
    out, result = panda_page
    assert result["meshes"] is True
    assert result["reference"] is True
    assert result["bytes"] == out.stat().st_size
    # 201 samples at 100 Hz: every second one (50 keyframes/s) and the last.
    assert result["frames"] == 101
    assert result["duration"] == pytest.approx(2.0)
    assert result["frame_rate"] == pytest.approx(50.0)
    text = out.read_text(encoding="utf-8")
    assert "<title>panda</title>" in text
    # Self-contained: no script, style or image loaded from elsewhere.
    assert not re.search(r"<(script|link|img)[^>]+(src|href)=", text)


def test_panda_animation_plays_once_on_load(panda_page):
    out, result = panda_page
    commands = scene_commands(out)
    [animation] = [c for c in commands if c["type"] == "set_animation"]
    assert animation["options"] == {"play": True, "repetitions": 1}
    clips = {a["path"]: a["clip"] for a in animation["animations"]}
    arm = [p for p in clips if p.startswith("/meshcat/replay/robot/visuals/")]
    ghost = [p for p in clips if p.startswith("/meshcat/replay/reference/visuals/")]
    assert len(arm) == len(ghost) == 11  # panda_link0..7, hand, two fingers
    clip = clips[arm[0]]
    for track in clip["tracks"]:
        assert len(track["keys"]) == result["frames"]
        assert track["keys"][-1]["time"] / clip["fps"] == pytest.approx(result["duration"])
    objects = {c["path"] for c in commands if c["type"] == "set_object"}
    assert {"/meshcat/replay/paths/robot", "/meshcat/replay/paths/reference"} <= objects
    assert set(arm + ghost) <= objects


def test_panda_screenshots_move_and_show_the_arm(panda_page, browser, tmp_path):
    out, _ = panda_page
    early = chromium.screenshot(out, tmp_path / "early.png", fragment="t=0.3", size=SHOT_SIZE,
                                chromium=browser)
    late = chromium.screenshot(out, tmp_path / "late.png", fragment="t=1.5", size=SHOT_SIZE,
                               chromium=browser)
    print(f"screenshots: {early} {late}")
    a, b = pixels(early), pixels(late)
    assert a.shape == b.shape == (SHOT_SIZE[1], SHOT_SIZE[0], 3)

    # Not blank: measured std 37 and 42, over 7,000 colours each (a blank page: 0 and 1).
    for image in (a, b):
        assert image.std() > 10
        assert len(np.unique(image.reshape(-1, 3), axis=0)) > 1000

    # The arm is there: 11 % and 16 % of the pixels are off the background (more than 24
    # levels), 8.6 % and 13 % in solid areas; the page without the arms and paths has 3.5 %,
    # 0.9 % solid (the "Open Controls" bar), and with the arm alone (no ghost, no paths) 6.3 %.
    assert np.array_equal(background(a), background(b))
    for image in (a, b):
        assert float(off_background(image).mean()) > 0.07
        assert float(solid(off_background(image)).mean()) > 0.04

    # The ghost (orange over the background or the arm, red well above blue) covers 6.5 % and
    # 9 %; the blue path 0.66 % at 0.3 s (at 1.5 s the arm hides most of it).
    for image in (a, b):
        assert float(((image[..., 0] - image[..., 2]) > 40).mean()) > 0.03
    assert float(((a[..., 2] - a[..., 0]) > 60).mean()) > 0.002

    # The two times differ: 15 % of the pixels changed by more than 24 levels.
    changed = float((np.abs(a - b).max(axis=2) > 24).mean())
    assert changed > 0.05, f"only {changed:.1%} of the pixels changed between 0.3 s and 1.5 s"


def test_missing_meshes_fall_back_to_a_skeleton(no_mesh_urdf, browser, tmp_path, capfd):
    times = np.linspace(0.0, 1.0, 51)
    q = np.stack([2.0 * times, 0.8 * np.sin(np.pi * times)], axis=1)
    out = tmp_path / "skeleton.html"
    result = replay.write_replay_html(str(no_mesh_urdf), ["turn", "bend"], {}, times, q,
                                      q + 0.2, str(out))
    assert result["meshes"] is False
    assert result["frames"] == 51
    warning = capfd.readouterr().err
    assert "warning:" in warning and "skeleton" in warning and "missing_pkg" in warning

    shot = pixels(chromium.screenshot(out, tmp_path / "skeleton.png", fragment="t=0.5",
                                      size=SHOT_SIZE, chromium=browser))
    # Measured 3.7 % of the pixels off the background in solid areas; the page without the
    # skeletons and paths has 0.9 % (the "Open Controls" bar).
    assert float(solid(off_background(shot)).mean()) > 0.02


def test_a_urdf_without_visuals_starts_no_process(monkeypatch, tmp_path, capfd):
    def no_process(*args, **kwargs):
        raise AssertionError("write_replay_html started a process")

    monkeypatch.setattr(subprocess, "Popen", no_process)
    times = [0.0, 0.5, 1.0]
    q = [[0.0, 0.0], [0.5, -0.5], [1.0, -1.0]]
    out = tmp_path / "planar.html"
    result = replay.write_replay_html(str(REPO / "robots" / "planar_2link.urdf"),
                                      ["joint1", "joint2"], {}, times, q, None, str(out))
    assert result["meshes"] is False and result["reference"] is False
    assert result["frames"] == 3 and result["duration"] == 1.0
    assert "has no <visual>" in capfd.readouterr().err
    assert not any(c["path"].startswith("/meshcat/replay/reference")
                   for c in scene_commands(out) if "path" in c)


def test_continuous_joint_takes_cos_and_sin(no_mesh_urdf):
    import pinocchio as pin

    model = pin.buildModelFromUrdf(str(no_mesh_urdf))
    layout = replay._JointLayout(model, ["turn", "bend"], {})
    assert layout.full([0.5, -0.25]).tolist() == pytest.approx(
        [math.cos(0.5), math.sin(0.5), -0.25]
    )
    # The end effector is the last link, past the fixed joint.
    assert model.frames[replay._end_effector_frame(model, layout.moving_ids)].name == "tool"


def test_script_reads_track_csv(no_mesh_urdf, tmp_path):
    track = tmp_path / "track.csv"
    header = ["t", "q_turn", "q_bend", "q_ref_turn", "q_ref_bend", "v_turn", "v_bend"]
    rows = [[k * 0.02, 0.1 * k, 0.05 * k, 0.1 * k + 0.01, 0.05 * k, 0.0, 0.0]
            for k in range(26)]
    track.write_text("\n".join(",".join(map(str, r)) for r in [header, *rows]) + "\n")
    out = tmp_path / "replay.html"
    script = [sys.executable, str(REPO / "src" / "replay.py"), "--urdf", str(no_mesh_urdf),
              "--csv", str(track), "--joints", "turn,bend", "--out", str(out)]
    done = subprocess.run(script, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["frames"] == 26 and result["reference"] is True
    assert result["bytes"] == out.stat().st_size

    wrong = subprocess.run([*script[:-4], "--joints", "turn,elbow", "--out", str(out)],
                           capture_output=True, text=True, timeout=120)
    assert wrong.returncode == 1
    assert "q_elbow" in wrong.stderr


def write(panda_urdf, tmp_path, joints=PANDA_JOINTS, locked=PANDA_LOCK, times=(0.0, 1.0),
          q=(PANDA_HOME, PANDA_HOME), q_ref=None):
    return replay.write_replay_html(str(panda_urdf), list(joints), locked, list(times),
                                    [list(r) for r in q], q_ref, str(tmp_path / "x.html"))


@pytest.mark.parametrize(
    "change, needles",
    [
        ({"q": [PANDA_HOME]}, ["q has 1 rows for 2 sample times"]),
        ({"q": [PANDA_HOME, PANDA_HOME[:6]]}, ["q[1] has 6 values for 7 joints", "panda_joint7"]),
        ({"q_ref": [PANDA_HOME]}, ["q_ref has 1 rows"]),
        ({"joints": [*PANDA_JOINTS[:6], "elbow"]},
         ["unknown moving joint 'elbow'", "panda_joint1"]),
        ({"locked": {"gripper": 0.0}}, ["unknown locked joint 'gripper'"]),
        ({"locked": {"panda_joint1": 0.0}}, ["both moving and locked"]),
        ({"q": [PANDA_HOME, [math.nan] * 7]}, ["q[1][0] (panda_joint1) is nan"]),
        ({"times": [0.0, 0.0]}, ["times must increase"]),
        ({"times": [0.0, math.inf]}, ["times[1] is inf"]),
        ({"joints": [*PANDA_JOINTS[:6], "panda_joint6"]}, ["given twice: panda_joint6"]),
    ],
)
def test_bad_inputs_say_what_is_wrong(panda_urdf, tmp_path, change, needles):
    with pytest.raises(ValueError) as info:
        write(panda_urdf, tmp_path, **change)
    for needle in needles:
        assert needle in str(info.value)
    assert not (tmp_path / "x.html").exists()


def test_missing_urdf(tmp_path):
    with pytest.raises(ValueError, match="URDF file not found"):
        replay.write_replay_html(str(tmp_path / "none.urdf"), ["j"], {}, [0.0], [[0.0]], None,
                                 str(tmp_path / "x.html"))


def test_missing_meshcat_says_how_to_install(panda_urdf, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "meshcat", None)
    with pytest.raises(RuntimeError, match=r"meshcat is not installed in the venv.*make venv"):
        write(panda_urdf, tmp_path)
