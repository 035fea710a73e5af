"""The tile editor in a real browser: JupyterLab on 127.0.0.1, headless Chromium, a mouse
drag of a handle; the tile changes, the tiling redraws, the saved run folder is valid.

Needs Debian's ``chromium`` and ``chromium-driver`` (``make setup`` installs them with
apt-get where it can) and selenium (the ``dev`` extra); skipped with the reason when one
is missing.
"""

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

import escherkit as ek

ROOT = Path(__file__).resolve().parents[1]
BROWSERS = ("chromium", "chromium-browser", "google-chrome")
DRIVERS = ("chromedriver", "chromium-driver")


def _which(names):
    for n in names:
        path = shutil.which(n) or (f"/usr/bin/{n}" if Path(f"/usr/bin/{n}").is_file() else None)
        if path:
            return path
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(what, predicate, timeout, poll=0.25):
    end = time.monotonic() + timeout
    last = None
    while time.monotonic() < end:
        try:
            last = predicate()
        except Exception as err:  # noqa: BLE001 - the page or server is still coming up
            last = err
        else:
            if last:
                return last
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout} s waiting for {what} (last: {last!r})")


NOTEBOOK = """\
import escherkit as ek
editor = ek.TileEditor("442", resolution=8, folder={folder!r}, size=320)
editor
"""


@pytest.fixture
def browser_parts():
    browser, driver = _which(BROWSERS), _which(DRIVERS)
    if browser is None or driver is None:
        pytest.skip("no browser for the editor's browser test: install Debian's chromium and "
                    "chromium-driver (apt-get install chromium chromium-driver; make setup "
                    "does it where apt-get is available)")
    try:
        import selenium  # noqa: F401
    except ImportError:
        pytest.skip("the editor's browser test needs selenium (pip install 'escherkit[dev]')")
    pytest.importorskip("jupyterlab", reason="the editor's browser test needs JupyterLab "
                        "(the notebooks extra)")
    pytest.importorskip("anywidget", reason="the editor needs anywidget (the notebooks extra)")
    return browser, driver


@pytest.mark.slow
def test_a_mouse_drag_in_jupyterlab_reshapes_the_tile_and_the_saved_run_is_valid(
        browser_parts, tmp_path):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    browser, driver_path = browser_parts
    run_dir = tmp_path / "run"
    cell = NOTEBOOK.format(folder=str(run_dir))
    nb = {"cells": [{"cell_type": "code", "execution_count": None, "id": "editor",
                     "metadata": {}, "outputs": [], "source": cell}],
          "metadata": {"kernelspec": {"display_name": "Python 3", "language": "python",
                                      "name": "python3"}},
          "nbformat": 4, "nbformat_minor": 5}
    (tmp_path / "editor.ipynb").write_text(json.dumps(nb))
    for d in ("config", "data", "runtime", "workspaces", "profile"):  # nothing in ~
        (tmp_path / d).mkdir()
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "JUPYTER_CONFIG_DIR": str(tmp_path / "config"),
           "JUPYTER_RUNTIME_DIR": str(tmp_path / "runtime"),
           "JUPYTER_DATA_DIR": str(tmp_path / "data"),
           "JUPYTERLAB_WORKSPACES_DIR": str(tmp_path / "workspaces"),
           "IPYTHONDIR": str(tmp_path / "profile"), "MPLBACKEND": "Agg"}
    port, token = _free_port(), "ek" + os.urandom(8).hex()
    log = open(tmp_path / "lab.log", "w")
    lab = subprocess.Popen(
        [sys.executable, "-m", "jupyter", "lab", "--no-browser", f"--port={port}",
         "--ServerApp.ip=127.0.0.1", f"--IdentityProvider.token={token}",
         f"--ServerApp.root_dir={tmp_path}", "--ServerApp.port_retries=0",
         "--LabApp.expose_app_in_browser=True", "--LabApp.news_url=None",
         "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate",
         "--ServerApp.terminals_enabled=False"]
        + (["--allow-root"] if hasattr(os, "geteuid") and os.geteuid() == 0 else []),
        cwd=tmp_path, env=env, stdout=log, stderr=subprocess.STDOUT)
    driver = None
    try:
        log_path = tmp_path / "lab.log"
        base = f"http://127.0.0.1:{port}"
        opts = webdriver.ChromeOptions()
        opts.binary_location = browser
        for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                     "--no-first-run", "--disable-background-networking",
                     "--disable-component-update", "--disable-sync",
                     "--disable-dev-shm-usage", "--window-size=1400,1000",
                     f"--user-data-dir={tmp_path / 'chrome'}"):
            opts.add_argument(flag)
        driver = webdriver.Chrome(service=Service(driver_path), options=opts)  # meanwhile
        _wait("JupyterLab to start", lambda: urllib.request.urlopen(
            f"{base}/api/status?token={token}", timeout=2).status == 200, 60)
        driver.set_script_timeout(30)
        driver.get(f"{base}/lab/tree/editor.ipynb?token={token}")
        _wait("the notebook to open", lambda: driver.execute_script(
            "const a = window.jupyterapp; return !!(a && a.shell.currentWidget && "
            "a.shell.currentWidget.sessionContext && "
            "a.shell.currentWidget.sessionContext.session && "
            "a.shell.currentWidget.sessionContext.session.kernel);"), 60)
        driver.execute_async_script(
            "const done = arguments[arguments.length - 1];"
            "window.jupyterapp.commands.execute('notebook:run-all-cells')"
            ".then(() => done(true), (e) => done(String(e)));")
        _wait("the editor's handles", lambda: driver.find_elements(
            By.CSS_SELECTOR, ".ek-tile-panel circle.ek-handle"), 120)

        def snapshot():
            return driver.execute_script(
                "const r = document.querySelector('.ek-editor');"
                "const h = [...document.querySelectorAll('.ek-tile-panel circle.ek-handle')]"
                ".map(c => [Number(c.getAttribute('cx')), Number(c.getAttribute('cy'))]);"
                "const u = [...document.querySelectorAll('.ek-tiling use')].map("
                "x => x.getAttribute('transform'));"
                "const d = document.querySelector('.ek-tiling-panel defs path')"
                ".getAttribute('d');"
                "return {version: Number(r.dataset.version), handles: h, uses: u, tile: d,"
                " sent: r.dataset.sent, acked: r.dataset.acked};")

        before = snapshot()
        assert len(before["uses"]) > 4 and before["tile"]
        # a side handle (corners come first; the last handle lies on a side)
        k = len(before["handles"]) - 1
        handle = driver.find_elements(By.CSS_SELECTOR, ".ek-tile-panel circle.ek-handle")[k]
        chain = ActionChains(driver, duration=40).move_to_element(handle).click_and_hold()
        for _ in range(8):
            chain = chain.move_by_offset(4, -3)
        chain.release().perform()
        after = _wait("the kernel to follow the drag", lambda: (lambda s: s if (
            s["version"] > before["version"] and s["sent"] and s["sent"] == s["acked"])
            else None)(snapshot()), 60)
        moved = [abs(a[0] - b[0]) + abs(a[1] - b[1])
                 for a, b in zip(after["handles"], before["handles"])]
        assert moved[k] > 1e-3, "the dragged handle did not move"
        assert after["tile"] != before["tile"], "the tiling's tile outline was not redrawn"
        status = driver.find_element(By.CSS_SELECTOR, ".ek-status").text
        assert status.startswith("handle "), status

        save = driver.find_element(By.XPATH, "//button[contains(., 'save run')]")
        save.click()
        _wait("the saved run folder", lambda: "saved" in driver.find_element(
            By.CSS_SELECTOR, ".ek-status").text, 60)
        run = ek.load_run(run_dir)
        assert ek.check_tile(run.mesh, run.group, run.V).ok
        rest = ek.OrbifoldTutte(run.mesh, run.group.base)().detach().numpy()
        assert abs(run.V - rest).max() > 1e-3, "the saved tile is the basic tile, not the edit"
    except AssertionError as err:
        log.flush()
        tail = log_path.read_text(errors="replace")[-3000:]
        raise AssertionError(f"{err}\n--- JupyterLab's log (end) ---\n{tail}") from None
    finally:
        if driver is not None:
            driver.quit()
        lab.terminate()
        try:
            lab.wait(timeout=20)
        except subprocess.TimeoutExpired:
            lab.kill()
        log.close()
