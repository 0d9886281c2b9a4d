"""Headless Chromium driven over the DevTools protocol on a pipe (standard library only), for tests.

`open_page(url, screenshot)` loads a page with the network blocked, waits for it to settle, saves a PNG
screenshot and returns what the page reported: console errors, uncaught exceptions, log errors and every
request that was not for a local (file:, data:, blob:, about:) resource.

Flags (Chromium 150, as root in a container): --headless --no-sandbox; WebGL runs on SwiftShader through
ANGLE (--use-angle=swiftshader --enable-unsafe-swiftshader; without the latter Chromium falls back to it
anyway but logs a deprecation error); --host-resolver-rules="MAP * ~NOTFOUND" makes any network lookup fail.
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import select
import shutil
import signal
import tempfile
import time
from dataclasses import dataclass, field

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--host-resolver-rules=MAP * ~NOTFOUND",
         "--remote-debugging-pipe")
LOCAL_SCHEMES = ("file:", "data:", "blob:", "about:")


def chromium() -> str | None:
    """Path of the Chromium executable, or None."""
    return next((p for p in (shutil.which(n) for n in ("chromium", "chromium-browser")) if p), None)


@dataclass
class PageReport:
    loaded: bool
    errors: list = field(default_factory=list)  # console errors, exceptions, log errors (text)
    remote_requests: list = field(default_factory=list)  # URLs
    canvases: int = 0
    values: dict = field(default_factory=dict)  # expression -> its value in the page after settling


class _DevTools:
    """One browser process; messages are JSON terminated by NUL on fd 3 (to it) and fd 4 (from it)."""

    def __init__(self, executable: str, size: tuple[int, int]):
        to_browser, self._to = os.pipe()
        self._from, from_browser = os.pipe()
        # the browser's ends go to its fds 3 and 4: first move them clear of 3 and 4 (close-on-exec copies)
        ends = [fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 10) for fd in (to_browser, from_browser)]
        os.close(to_browser)
        os.close(from_browser)
        self._profile = tempfile.TemporaryDirectory(prefix="waamopt-chromium-")
        argv = [executable, *FLAGS, f"--window-size={size[0]},{size[1]}", f"--user-data-dir={self._profile.name}",
                "about:blank"]
        quiet = [(os.POSIX_SPAWN_OPEN, fd, os.devnull, os.O_RDWR, 0) for fd in (0, 1, 2)]
        try:
            self.pid = os.posix_spawn(executable, argv, os.environ, file_actions=quiet + [
                (os.POSIX_SPAWN_DUP2, ends[0], 3), (os.POSIX_SPAWN_DUP2, ends[1], 4)])
        finally:
            for fd in ends:
                os.close(fd)
        self._buffer, self._id, self.events = b"", 0, []

    def call(self, method: str, session: str | None = None, timeout: float = 30.0, **params) -> dict:
        self._id += 1
        message = {"id": self._id, "method": method, "params": params}
        if session:
            message["sessionId"] = session
        os.write(self._to, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for reply in self._read(deadline - time.monotonic()):
                if reply.get("id") == self._id:
                    if "error" in reply:
                        raise RuntimeError(f"DevTools {method}: {reply['error']}")
                    return reply["result"]
        raise TimeoutError(f"DevTools {method}: no reply in {timeout} s")

    def wait(self, seconds: float, event: str | None = None) -> bool:
        """Collect events for `seconds` (or until `event` arrives: True)."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            messages = self._read(deadline - time.monotonic())
            if event and any(m.get("method") == event for m in messages):
                return True
        return False

    def _read(self, timeout: float) -> list[dict]:
        ready, _, _ = select.select([self._from], [], [], max(0.0, timeout))
        if not ready:
            return []
        chunk = os.read(self._from, 1 << 20)
        if not chunk:
            raise RuntimeError("Chromium closed the DevTools pipe (did it start?)")
        *complete, self._buffer = (self._buffer + chunk).split(b"\0")
        messages = [json.loads(raw) for raw in complete]
        self.events += [m for m in messages if "method" in m]
        return messages

    def close(self) -> None:
        try:
            self.call("Browser.close", timeout=5)
        except (RuntimeError, TimeoutError, OSError):
            pass
        deadline = time.monotonic() + 10
        while os.waitpid(self.pid, os.WNOHANG) == (0, 0):
            if time.monotonic() > deadline:
                os.kill(self.pid, signal.SIGKILL)
                os.waitpid(self.pid, 0)
                break
            time.sleep(0.05)
        os.close(self._to)
        os.close(self._from)
        self._profile.cleanup()


def open_page(url: str, screenshot: str, settle: float = 3.0, size: tuple[int, int] = (1280, 800),
              executable: str | None = None, expressions: tuple = ()) -> PageReport:
    executable = executable or chromium()
    if executable is None:
        raise FileNotFoundError("chromium is not installed")
    browser = _DevTools(executable, size)
    try:
        page = next(t for t in browser.call("Target.getTargets")["targetInfos"] if t["type"] == "page")
        session = browser.call("Target.attachToTarget", targetId=page["targetId"], flatten=True)["sessionId"]
        for domain in ("Runtime", "Log", "Network", "Page"):
            browser.call(f"{domain}.enable", session)
        browser.call("Emulation.setDeviceMetricsOverride", session, width=size[0], height=size[1],
                     deviceScaleFactor=1, mobile=False)
        browser.call("Page.navigate", session, url=url)
        report = PageReport(loaded=browser.wait(30.0, "Page.loadEventFired"))
        browser.wait(settle)
        report.canvases = browser.call("Runtime.evaluate", session,
                                       expression="document.querySelectorAll('canvas').length")["result"]["value"]
        for expression in expressions:
            report.values[expression] = browser.call("Runtime.evaluate", session, expression=expression)["result"].get("value")
        png = browser.call("Page.captureScreenshot", session, format="png")["data"]
        with open(screenshot, "wb") as f:
            f.write(base64.b64decode(png))
    finally:
        browser.close()
    for event in browser.events:
        method, params = event["method"], event.get("params", {})
        if method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
            report.errors.append("console: " + " ".join(str(a.get("value", a.get("description", ""))) for a in params["args"]))
        elif method == "Runtime.exceptionThrown":
            details = params["exceptionDetails"]
            report.errors.append("exception: " + str(details.get("exception", {}).get("description", details.get("text"))))
        elif method == "Log.entryAdded" and params["entry"]["level"] == "error":
            report.errors.append("log: " + params["entry"]["text"])
        elif method == "Network.requestWillBeSent" and not params["request"]["url"].startswith(LOCAL_SCHEMES):
            report.remote_requests.append(params["request"]["url"])
    return report
