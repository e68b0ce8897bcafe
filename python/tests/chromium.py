"""Screenshots of local HTML pages with headless Chromium (Debian's `chromium` package).

WebGL runs on SwiftShader, Chromium's CPU renderer (`--use-angle=swiftshader
--enable-unsafe-swiftshader`): the machines have no GPU, and Chromium no longer falls back to
it without being asked. `--virtual-time-budget` lets the page load and draw before the
shot; the page itself should hold still by then, since under virtual time the rate of
`requestAnimationFrame` follows no clock, so the time a running animation has reached is not
predictable.
"""

import os
import shutil
import signal
import subprocess
import tempfile
from pathlib import Path

CANDIDATES = ("/usr/bin/chromium", "chromium", "chromium-browser", "google-chrome")


def find_chromium():
    """Path of a Chromium executable, or None."""
    for name in CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return None


def screenshot(page, out, fragment="", size=(800, 600), budget_ms=2000, timeout_s=90,
               chromium=None):
    """Saves a PNG of `page` (a local HTML file; `fragment` goes after `#` in its address) as
    the window `size` shows it, `budget_ms` of virtual time after it starts loading. Returns
    `out`. A run that hangs is stopped after `timeout_s` and tried once more."""
    chromium = chromium or find_chromium()
    if chromium is None:
        raise FileNotFoundError("Chromium not found: install Debian's package `chromium`")
    url = Path(page).resolve().as_uri() + (f"#{fragment}" if fragment else "")
    out = Path(out)
    errors = []
    for attempt in range(2):
        out.unlink(missing_ok=True)
        with tempfile.TemporaryDirectory(prefix="chromium-profile-") as profile:
            command = [
                chromium,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--disable-extensions",
                "--hide-scrollbars",
                "--mute-audio",
                f"--user-data-dir={profile}",
                f"--window-size={size[0]},{size[1]}",
                f"--virtual-time-budget={budget_ms * (attempt + 1)}",
                f"--screenshot={out}",
                url,
            ]
            done = _run(command, timeout_s)
        if done is not None and done.returncode == 0 and out.is_file():
            return out
        errors.append("timed out" if done is None else
                      f"exit {done.returncode}: {done.stderr.decode(errors='replace')[-2000:]}")
    raise RuntimeError(f"chromium could not take a screenshot of {url}: {'; '.join(errors)}")


def _run(command, timeout_s):
    """Runs `command` in a session of its own, so that a run that hangs is ended with all of
    its processes. Returns the completed process, or None on timeout."""
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               start_new_session=True)
    try:
        _, stderr = process.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.communicate()
        return None
    return subprocess.CompletedProcess(command, process.returncode, b"", stderr)
