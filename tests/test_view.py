"""`dar view`: the live viewer and its static export, driven in headless Chromium with Selenium
(the system chromedriver, never Selenium Manager), and its refusals of bad run directories."""

import contextlib
import io
import json
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from urllib.parse import urlparse

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None or CHROMEDRIVER is None,
    reason="needs Debian's chromium and chromium-driver (apt-get install; .ci/run does)",
)
RUN = ["--set", "time.duration=0.5", "--set", "time.timestep=1e-3", "--set", "time.control_period=1e-3"]
RUN += ["--set", "controller.filter_tau=1e-3"]
PAGE_TIMEOUT = 120  # s: headless Chromium on a software renderer, on shared cores
LOCAL = "127.0.0.1"
REDRAG_S = 15  # s: a seek that changed nothing by then is dragged again


def dar(*args, cwd, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "dar_mujoco", *map(str, args)], cwd=cwd, capture_output=True, text=True,
        timeout=timeout,
    )  # fmt: skip


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("view") / "run"
    out = dar("run", "paper-consistent", "--out", folder, *RUN, cwd=folder.parent)
    assert out.returncode == 0, out.stderr
    return folder


@pytest.fixture
def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1024,768"):
        options.add_argument(arg)
    options.add_argument("--enable-unsafe-swiftshader")  # WebGL on the CPU
    options.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    driver.set_page_load_timeout(PAGE_TIMEOUT)
    try:
        yield driver
    finally:
        driver.quit()


def scene(driver) -> np.ndarray:
    """The middle of the 3D canvas (where the runs are; the GUI and notices sit at its edges)."""
    from PIL import Image
    from selenium.webdriver.common.by import By

    canvases = driver.find_elements(By.TAG_NAME, "canvas")
    canvas = max(canvases, key=lambda c: c.size["width"] * c.size["height"])
    image = np.asarray(Image.open(io.BytesIO(canvas.screenshot_as_png)).convert("RGB"), dtype=float)
    h, w = image.shape[:2]
    return image[h // 4 : 3 * h // 4, w // 4 : 3 * w // 4]


def drawn(image: np.ndarray) -> bool:
    """Not blank: the robot, paths and panel make many distinct colours and some contrast."""
    colours = np.unique(image.reshape(-1, 3).astype(np.uint8), axis=0)
    return len(colours) > 50 and float(image.std()) > 10


def wait(driver, condition, what: str, timeout: float = PAGE_TIMEOUT):
    from selenium.webdriver.support.ui import WebDriverWait

    return WebDriverWait(driver, timeout, poll_frequency=0.5).until(lambda d: condition(d), what)


def slider_to_middle(driver, slider) -> None:
    """Drag a slider from the left end of its track to the middle, as a user does."""
    from selenium.webdriver.common.action_chains import ActionChains

    half = slider.size["width"] // 2 - 2
    chain = ActionChains(driver).move_to_element_with_offset(slider, -half, 0).click_and_hold()
    chain.move_by_offset(half // 2, 0).move_by_offset(half - half // 2, 0).pause(0.2).release().perform()


def severe(logs) -> list[str]:
    return [entry["message"] for entry in logs if entry["level"] == "SEVERE"]


def requests(driver) -> list[str]:
    """Every URL the page asked for (Chromium's performance log: Network.requestWillBeSent)."""
    urls = []
    for entry in driver.get_log("performance"):
        message = json.loads(entry["message"])["message"]
        if message["method"] == "Network.requestWillBeSent":
            urls.append(message["params"]["request"]["url"])
    return urls


def loads_and_seeks(driver, slider_css: str, logs: list) -> None:
    """The page draws a non-blank scene, and a click in the middle of its time slider changes it."""
    from selenium.webdriver.common.by import By

    wait(driver, lambda d: d.find_elements(By.TAG_NAME, "canvas") and drawn(scene(d)), "a drawn scene")
    slider = wait(driver, lambda d: d.find_element(By.CSS_SELECTOR, slider_css), "the time slider")
    time.sleep(1.0)  # the scene settles at its first frame (the condition below compares to it)
    before = scene(driver)
    slider_to_middle(driver, slider)
    dragged = [time.monotonic()]

    def changed(d) -> bool:
        """The scene moved; a drag the page missed while busy (a loaded machine) is made again."""
        if np.abs(scene(d) - before).mean() > 0.5:
            return True
        if time.monotonic() - dragged[0] > REDRAG_S:
            slider_to_middle(d, d.find_element(By.CSS_SELECTOR, slider_css))
            dragged[0] = time.monotonic()
        return False

    wait(driver, changed, "a changed scene after the seek")
    logs.extend(driver.get_log("browser"))


class Viewer:
    """`dar view RUN --no-browser --port 0` (or another port) in a subprocess, with the address it
    printed."""

    def __init__(self, *args, cwd, preexec_fn, port=0):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "dar_mujoco", "view", *map(str, args), "--no-browser", f"--port={port}"],
            cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            preexec_fn=preexec_fn,
        )  # fmt: skip
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        deadline = time.monotonic() + PAGE_TIMEOUT
        while not any("open http" in line for line in self.lines):
            assert self.proc.poll() is None, "".join(self.lines)
            assert time.monotonic() < deadline, "dar view said nothing"
            time.sleep(0.2)
        self.url = re.search(r"open (http://\S+)", "".join(self.lines)).group(1)

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line)

    def interrupt(self) -> int:
        self.proc.send_signal(signal.SIGINT)
        code = self.proc.wait(timeout=30)
        self._reader.join(timeout=5)
        return code

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


@needs_chromium
def test_the_live_viewer_draws_seeks_and_stops_on_ctrl_c(run_dir, browser, as_in_a_terminal):
    viewer = Viewer(run_dir, cwd=run_dir.parent, preexec_fn=as_in_a_terminal)
    try:
        assert urlparse(viewer.url).hostname == LOCAL  # bound to this machine by default
        browser.get(viewer.url)
        logs: list = []
        loads_and_seeks(browser, ".mantine-Slider-root", logs)
        assert not severe(logs)
        # The slider's own number field says where it went: the middle of the 0.5 s run.
        fields = [e.get_attribute("value") for e in browser.find_elements("css selector", "input")]
        times = [float(v) for v in fields if v and re.fullmatch(r"-?[0-9.]+", v)]
        assert any(abs(t - 0.25) < 0.06 for t in times), fields
        assert viewer.interrupt() == 0
        assert viewer.lines[-1] == "dar: view: stopped\n", viewer.lines
        assert len(viewer.lines) == 2, viewer.lines
    finally:
        viewer.close()


@needs_chromium
def test_the_export_plays_from_a_static_server_with_no_request_leaving_the_machine(
    run_dir, browser, tmp_path
):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    out = dar("view", run_dir, "--export", tmp_path / "site", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert sorted(p.name for p in (tmp_path / "site").iterdir()) == [
        "index.html",
        "recording.viser",
        "viewer.html",
    ]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary folder left
    server = subprocess.Popen(
        [sys.executable, "-m", "http.server", "0", "--bind", LOCAL, "-d", str(tmp_path / "site")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        line = server.stdout.readline()  # "Serving HTTP on 127.0.0.1 port N (http://127.0.0.1:N/) ..."
        url = re.search(r"\((http://[^)]+)\)", line).group(1)
        browser.get(url)
        from selenium.webdriver.common.by import By

        wait(browser, lambda d: d.find_elements(By.CSS_SELECTOR, ".mantine-Slider-root"), "the playback bar")
        ActionChains(browser).send_keys(Keys.SPACE).perform()  # pause the playback (it starts playing)
        logs: list = []
        loads_and_seeks(browser, ".mantine-Slider-root", logs)
        assert not severe(logs)
        outside = [
            u
            for u in requests(browser)
            if not u.startswith(("data:", "blob:")) and urlparse(u).hostname != LOCAL
        ]
        assert not outside
    finally:
        server.terminate()
        server.wait()


@pytest.mark.parametrize("export", [False, True])
def test_view_refuses_a_missing_or_corrupt_run_directory_in_one_line(tmp_path, export):
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    for name in ("scenario.toml", "log.npz", "metrics.json"):
        (corrupt / name).write_text("not a run")
    extra = ["--export", tmp_path / "site"] if export else ["--no-browser", "--port", "0"]
    for folder, message in ((tmp_path / "missing", "it does not exist"), (corrupt, "corrupt run directory")):
        out = dar("view", folder, *extra, cwd=tmp_path, timeout=120)
        assert out.returncode == 2, out.stderr
        lines = out.stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith("dar: error: ") and message in lines[0], lines
    assert sorted(p.name for p in tmp_path.iterdir()) == ["corrupt"]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--export", "site"], "--export site: already exists (give a new folder)"),
        (["--port", "70000"], "--port: expected a port number from 0 (any free one) to 65535, got 70000"),
        (["--host", "192.0.2.1", "--no-browser"], "--host 192.0.2.1 --port 8080: cannot listen there ("),
    ],
    ids=["export over a folder", "port out of range", "host not ours"],
)
def test_view_refuses_bad_options_in_one_line(run_dir, tmp_path, args, message):
    (tmp_path / "site").mkdir()
    out = dar("view", run_dir, *args, cwd=tmp_path, timeout=120)
    assert out.returncode == 2, out.stderr
    assert out.stderr.startswith(f"dar: error: {message}") and len(out.stderr.splitlines()) == 1, out.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["site"] and not any((tmp_path / "site").iterdir())


def test_a_taken_port_is_served_on_the_next_free_one_and_refused_at_the_top_in_one_line(run_dir, tmp_path):
    with socket.socket() as held:
        held.bind((LOCAL, 0))
        held.listen()
        port = held.getsockname()[1]
        viewer = Viewer(run_dir, cwd=tmp_path, preexec_fn=None, port=port)
        try:
            assert urlparse(viewer.url).port > port
        finally:
            viewer.close()
    with socket.socket() as top:
        with contextlib.suppress(OSError):  # held by another already: taken all the same
            top.bind((LOCAL, 65535))
            top.listen()
        out = dar("view", run_dir, "--no-browser", "--port", "65535", cwd=tmp_path, timeout=120)
    assert out.returncode == 2, out.stderr
    assert out.stderr == (
        "dar: error: --port 65535: taken, and no port above it is free; give another --port "
        "(0: any free one)\n"
    )


def test_an_export_that_fails_while_written_leaves_nothing(run_dir, tmp_path, monkeypatch):
    import errno

    from dar_mujoco.tools import view

    def disk_full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(view.shutil, "copyfile", disk_full)
    with pytest.raises(view.ViewError, match=r"site: cannot write \(No space left on device; .* free\)"):
        view.export([run_dir], tmp_path / "site")
    assert list(tmp_path.iterdir()) == []  # neither the folder nor its hidden temporary one


def test_the_export_page_escapes_what_comes_from_the_runs():
    from dar_mujoco.tools.view import index_page

    page = index_page('<script>alert("x")</script> & co')
    assert (
        "<script>alert" not in page and "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt; &amp; co" in page
    )
    assert page.count("<script>") == 1  # the page's own redirect, nothing else
