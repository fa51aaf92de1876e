"""Headless Chromium for the tests, driven over the DevTools protocol on a pipe.

``Chromium`` starts one browser with its own profile, off the network;
``open`` loads a page (a ``file://`` URL) in a tab of a given size,
``evaluate`` runs JavaScript there and returns its value (the way to read the
DOM), ``screenshot`` captures the tab as PNG.  ``screenshot_once`` does all
of it for one file.  Mark a test that needs it with ``requires_chromium``.
"""

import base64
import contextlib
import json
import os
import select
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
#: Skips a test on a machine without Chromium.
requires_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (Debian: apt-get install chromium)")

#: Flags that render WebGL (Meshcat's) in headless Chromium on a machine without a
#: GPU (software SwiftShader via ANGLE) and keep it off the network.
CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--disable-dev-shm-usage", "--remote-debugging-pipe", "--window-size=800,600",
)


class Chromium:
    """Headless Chromium driven over the DevTools protocol on a pipe.

    ``--remote-debugging-pipe`` reads NUL-terminated JSON commands on fd 3 and
    answers on fd 4.  Every call waits at most its ``timeout`` and says which
    step did not finish.  (``--screenshot`` with ``--virtual-time-budget`` hangs
    now and then in headless Chromium, with nothing to tell where.)
    """

    def __init__(self, profile: Path, log: Path):
        commands_r, commands_w = os.pipe()
        answers_r, answers_w = os.pipe()
        self.log = log
        with open(log, "wb") as stderr:
            self.process = subprocess.Popen(
                ["bash", "-c", f'exec "$0" "$@" 3<&{commands_r} 4>&{answers_w}',
                 CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={profile}"],
                pass_fds=(commands_r, answers_w), stdin=subprocess.DEVNULL,
                stdout=stderr, stderr=stderr, start_new_session=True)
        os.close(commands_r)
        os.close(answers_w)
        self.commands, self.answers = commands_w, answers_r
        self.pending = b""
        self.last_id = 0

    def __enter__(self) -> "Chromium":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def call(self, method: str, timeout: float, session: str | None = None, **params):
        self.last_id += 1
        message = {"id": self.last_id, "method": method, "params": params}
        if session is not None:
            message["sessionId"] = session
        os.write(self.commands, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            while b"\0" in self.pending:
                raw, self.pending = self.pending.split(b"\0", 1)
                answer = json.loads(raw)
                if answer.get("id") == self.last_id:
                    if "error" in answer:
                        raise RuntimeError(f"Chromium refused {method}: {answer['error']}")
                    return answer["result"]
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"Chromium did not finish {method} within {timeout} s"
                                   f"; its log: {self.log}")
            if select.select([self.answers], [], [], left)[0]:
                chunk = os.read(self.answers, 1 << 20)
                if not chunk:
                    raise RuntimeError(f"Chromium exited during {method}; its log ends: "
                                       f"{self.log.read_text(errors='replace')[-2000:]}")
                self.pending += chunk

    def open(self, url: str, timeout: float, *, width: int = 800, height: int = 600) -> str:
        """Load ``url`` in a new tab of ``width`` x ``height`` CSS pixels; return its
        session id once the page has loaded (``document.readyState`` complete)."""
        target = self.call("Target.createTarget", timeout, url="about:blank")["targetId"]
        session = self.call("Target.attachToTarget", timeout, targetId=target,
                            flatten=True)["sessionId"]
        self.call("Emulation.setDeviceMetricsOverride", timeout, session, width=width,
                  height=height, deviceScaleFactor=1, mobile=False)
        self.call("Page.navigate", timeout, session, url=url)
        loaded = self.evaluate(session, f"""
            new Promise((done) => {{
              const poll = () => (document.readyState === "complete"
                                  && location.href === {json.dumps(url)})
                ? done(location.href) : setTimeout(poll, 50);
              poll();
            }})""", timeout)
        assert loaded == url, loaded
        return session

    def evaluate(self, session: str, expression: str, timeout: float):
        """The value of the JavaScript ``expression`` in the tab (a Promise: its
        result); a JavaScript exception raises RuntimeError with its text."""
        answer = self.call("Runtime.evaluate", timeout, session, expression=expression,
                           awaitPromise=True, returnByValue=True)
        if "exceptionDetails" in answer:
            details = answer["exceptionDetails"]
            text = details.get("exception", {}).get("description") or details.get("text")
            raise RuntimeError(f"JavaScript failed in the page: {text}")
        return answer["result"].get("value")

    def screenshot(self, session: str, timeout: float) -> bytes:
        """The tab as it shows now, as PNG bytes."""
        shot = self.call("Page.captureScreenshot", timeout, session, format="png")
        return base64.b64decode(shot["data"])

    def close(self) -> None:
        try:
            self.call("Browser.close", timeout=10)
        except (OSError, RuntimeError, TimeoutError):
            pass
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.process.pid, signal.SIGKILL)
            self.process.wait(timeout=30)
            os.close(self.commands)
            os.close(self.answers)


def screenshot_once(html: Path, profile: Path, timeout: float, *, settle: str = "true",
                    width: int = 800, height: int = 600) -> bytes:
    """Open ``html`` from disk, wait for ``settle`` (a JavaScript expression, a
    Promise for a page that draws late) to be true, return the PNG's bytes."""
    with Chromium(profile, profile.with_suffix(".log")) as browser:
        session = browser.open(html.resolve().as_uri(), timeout, width=width, height=height)
        settled = browser.evaluate(session, settle, timeout)
        assert settled is True, settled
        return browser.screenshot(session, timeout)
