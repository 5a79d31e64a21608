"""`latref review` in a real browser: Debian's headless Chromium driven by selenium, on a scored copy
of real office frames, checked through the manifest, the ledger and donkeycar's own TubDataset."""
import contextlib
import json
import shutil
import subprocess
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest

from shared_tubs import deleted_indexes, trained_on, import_donkeycar_tub
from donkey_latref.events import read_events
from donkey_latref.offline import ledger
from donkey_latref.sidecar import read_scores, read_summary, spans, write_scores, write_summary
from donkey_latref.offline.review.decisions import TubReview
from donkey_latref.offline.review.server import ReviewServer
from donkey_latref.offline.tubs import open_tub

CHROMIUM, CHROMEDRIVER = shutil.which("chromium"), shutil.which("chromedriver")
webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (pip install -e '.[test]')")
pytestmark = pytest.mark.skipif(not (CHROMIUM and CHROMEDRIVER),
                                reason="Debian's chromium and chromium-driver are not installed (.ci/run installs them)")

from selenium.webdriver.common.action_chains import ActionChains  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

OWNER = {5, 6, 7}                                          # deleted by the owner in donkey ui before scoring
RUNS = [(40, 59, "frozen"), (120, 134, "sharpness"), (200, 229, "pcc@20")]


@pytest.fixture
def scored_tub(tub_copy, fitted_model):
    """A real scored tub: owner deletions, scored by a real (tiny) model, then three flagged runs chosen
    in scores.csv / summary.json, and `--apply` run on them (so they are latref's soft-deletions)."""
    from donkey_latref.offline import pipeline
    from donkey_latref.offline.estimator import LatrefDetector
    Tub = import_donkeycar_tub()
    tub = Tub(str(tub_copy))
    tub.delete_records(sorted(OWNER))
    tub.close()
    pipeline.score([tub_copy], LatrefDetector.load(fitted_model), progress=False)
    sidecar = tub_copy / "latref"
    scores = read_scores(sidecar)
    flags = np.zeros(len(scores["_index"]), dtype=np.int64)
    for a, b, _ in RUNS:
        flags[(scores["_index"] >= a) & (scores["_index"] <= b)] = 1
    write_scores(sidecar, scores["_index"], scores["pcc"], scores["pcc_smoothed"], flags)
    summary = read_summary(sidecar)
    summary.update(flagged=int(flags.sum()), flagged_spans=spans(scores["_index"], flags),
                   flagged_by={"frames": {}, "spans": [name for _, _, name in RUNS]})
    write_summary(sidecar, summary)
    ledger.apply_tags(open_tub(tub_copy), sidecar, scores["_index"][flags == 1])
    return tub_copy


@pytest.fixture(scope="module")
def browser():
    from selenium.webdriver.chrome.service import Service
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--window-size=1400,1000", "--no-first-run"):
        opts.add_argument(arg)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    driver.set_page_load_timeout(30)
    yield driver
    driver.quit()


@contextlib.contextmanager
def serving(*tubs, host="127.0.0.1"):
    server = ReviewServer([TubReview(t) for t in tubs], host=host, port=0)
    server.start_in_thread()
    try:
        yield server
    finally:
        server.shutdown()
        server.server_close()


def wait(driver, condition, timeout=15):
    return WebDriverWait(driver, timeout).until(lambda d: condition(d))


def listed(driver):
    """The events the page lists: (first, last, decision), read in one go (the list is redrawn on changes)."""
    rows = driver.execute_script("return [...document.querySelectorAll('#events li')].map("
                                 "li => [li.dataset.first, li.dataset.last, li.dataset.decision])")
    return [(int(a), int(b), d) for a, b, d in rows]


def press(driver, *keys):
    """Type ``keys``, then wait until the server has answered every change they asked for (the page draws
    a decision at once, before its answer)."""
    for key in keys:
        ActionChains(driver).send_keys(key).perform()
    wait(driver, lambda d: d.execute_script("return S.pending === 0"))


def open_page(driver, server):
    driver.get(server.url)
    wait(driver, lambda d: d.find_element(By.ID, "timeline").get_attribute("data-drawn") == "1")
    wait(driver, lambda d: len(listed(d)) > 0)


def test_review_in_the_browser_deletes_and_keeps_as_the_owner(scored_tub, browser, tmp_path):
    sidecar = scored_tub / "latref"
    flagged = set(i for a, b, _ in RUNS for i in range(a, b + 1))
    assert deleted_indexes(scored_tub) == OWNER | flagged                 # --apply made latref's deletions
    with serving(scored_tub) as server:
        open_page(browser, server)
        runs = spans(read_scores(sidecar)["_index"], read_scores(sidecar)["anomaly"])
        assert [(a, b) for a, b, _ in listed(browser)] == [tuple(r) for r in runs] == [(a, b) for a, b, _ in RUNS]
        assert browser.find_element(By.ID, "reason").text.startswith("Frames repeat: the camera sends one image again and again, for ")
        # the first event is selected: delete it, which moves on to the next undecided; keep that one
        press(browser, "d")
        wait(browser, lambda d: listed(d)[0][2] == "delete")
        assert browser.find_element(By.CSS_SELECTOR, "#events li.sel").get_attribute("data-first") == "120"
        press(browser, "g")
        wait(browser, lambda d: listed(d)[1][2] == "keep")
        # undo the keep, then keep again: u reverts exactly
        press(browser, "u")
        wait(browser, lambda d: listed(d)[1][2] == "")
        assert set(range(120, 135)) <= deleted_indexes(scored_tub)
        press(browser, "g")
        wait(browser, lambda d: listed(d)[1][2] == "keep")
        # widen the third event's last edge by two frames
        press(browser, "j", "e", Keys.ARROW_RIGHT, Keys.ARROW_RIGHT)
        wait(browser, lambda d: listed(d)[2][:2] == (200, 231))
        wait(browser, lambda d: ledger.read_ledger(sidecar)["review"]["events"][2]["last"] == 231)
        browser.save_screenshot(str(tmp_path / "review.png"))
        # a reload shows the decisions the ledger holds
        open_page(browser, server)
        assert listed(browser) == [(40, 59, "delete"), (120, 134, "keep"), (200, 231, "")]
        assert "/img/0/" in browser.find_element(By.ID, "player").get_attribute("src")

    live_flagged_latref = set(range(200, 230))
    # the manifest: the owner's deletions, the review's deletion, latref's remaining one; the kept event is back
    assert deleted_indexes(scored_tub) == OWNER | set(range(40, 60)) | live_flagged_latref
    led = ledger.read_ledger(sidecar, scored_tub)
    assert set(led["deleted_by_latref"]) == live_flagged_latref              # the review's deletion is the owner's
    assert set(range(120, 135)) <= set(led["kept_by_owner"])
    actions = [h["action"] for h in led["history"] if h.get("source") == "review"]
    assert actions[:4] == ["review-delete", "review-keep", "review-undo", "review-keep"]
    assert set(actions[4:]) == {"review-edges"}             # one per pause between the arrow keys
    # donkey train through donkeycar's TubDataset and latref's filter: the kept event is trained on
    everything = set(range(300))
    assert trained_on(scored_tub) == everything - OWNER - set(range(40, 60)) - live_flagged_latref
    # the decided events are labels
    assert [(e.first, e.last, e.kind, e.source) for e in read_events(sidecar / "review_events.csv")] == [
        (40, 59, "frozen", "review"), (120, 134, "clean", "review")]
    # latref restore undoes only latref's deletion; --apply again never deletes the review's keep
    assert ledger.restore(scored_tub, sidecar) == 30
    assert deleted_indexes(scored_tub) == OWNER | set(range(40, 60))
    ledger.apply_tags(open_tub(scored_tub), sidecar, sorted(flagged))
    assert deleted_indexes(scored_tub) == OWNER | set(range(40, 60)) | live_flagged_latref
    assert trained_on(scored_tub) == everything - OWNER - set(range(40, 60)) - live_flagged_latref
    assert (tmp_path / "review.png").stat().st_size > 10000


def test_a_missed_event_is_added_by_selecting_a_range(scored_tub, browser):
    with serving(scored_tub) as server:
        open_page(browser, server)
        canvas = browser.find_element(By.ID, "timeline")
        width = canvas.size["width"]
        n = len(open_tub(scored_tub).indexes)
        margin = browser.execute_script("return MARGIN")                    # the row labels' margin
        x0, x1 = [int(margin + (width - margin) * p / n) - width // 2 for p in (260, 280)]   # from the centre
        ActionChains(browser).move_to_element_with_offset(canvas, x0, 0).click_and_hold() \
            .move_to_element_with_offset(canvas, x1, 0).release().perform()
        wait(browser, lambda d: "press a" in d.find_element(By.ID, "selection").text)
        press(browser, "a")
        wait(browser, lambda d: len(listed(d)) == 4)
        first, last, decision = listed(browser)[3]
        assert 255 <= first <= 262 and 275 <= last <= 285 and decision == ""
        assert browser.find_element(By.ID, "reason").text.startswith("Marked by the owner")
        press(browser, "d")
        wait(browser, lambda d: listed(d)[3][2] == "delete")
    assert set(range(first, last + 1)) <= deleted_indexes(scored_tub)
    assert set(range(first, last + 1)).isdisjoint(ledger.read_ledger(scored_tub / "latref")["deleted_by_latref"])
    kinds = [(e.first, e.kind) for e in read_events(scored_tub / "latref" / "review_events.csv")]
    assert kinds == [(first, "missed")]


def test_a_decision_is_refused_while_another_program_holds_the_manifest(scored_tub, browser):
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; f = open(sys.argv[1], 'r+'); "
                               "print('open', flush=True); time.sleep(60)", str(scored_tub / "manifest.json")],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "open"
        before = (scored_tub / "manifest.json").read_text()
        with serving(scored_tub) as server:
            open_page(browser, server)
            press(browser, "d")
            wait(browser, lambda d: d.find_element(By.ID, "error").is_displayed())
            text = browser.find_element(By.ID, "error").text
            assert "is open for writing in another program (pid %d" % holder.pid in text
            assert listed(browser)[0][2] == ""
        assert (scored_tub / "manifest.json").read_text() == before
    finally:
        holder.kill()
        holder.wait()


class _OtherSite(BaseHTTPRequestHandler):
    def do_GET(self):
        body = b"<!doctype html><title>another site</title>"
        self.send_response(200)
        self.send_header("Content-Type", "text/html")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args):
        pass


def test_a_write_from_another_site_is_refused(scored_tub, browser):
    other = ThreadingHTTPServer(("127.0.0.1", 0), _OtherSite)
    threading.Thread(target=other.serve_forever, daemon=True).start()
    before = (scored_tub / "manifest.json").read_text()
    try:
        with serving(scored_tub) as server:
            browser.get("http://127.0.0.1:%d/" % other.server_address[1])
            target = server.url.replace("/?t=", "/api/tub/0/decide?t=")      # even knowing the token
            status = browser.execute_async_script("""
                const done = arguments[arguments.length - 1];
                Promise.all([
                  fetch(arguments[0], {method: "POST", headers: {"Content-Type": "application/json"},
                        body: JSON.stringify({event: 1, action: "delete"})}).then(r => r.status, e => "blocked"),
                  fetch(arguments[0], {method: "POST", mode: "no-cors", headers: {"Content-Type": "text/plain"},
                        body: JSON.stringify({event: 1, action: "delete"})}).then(r => r.type, e => "blocked"),
                ]).then(done);""", target)
            assert status[0] in ("blocked", 403)
            time.sleep(0.3)
    finally:
        other.shutdown()
        other.server_close()
    assert (scored_tub / "manifest.json").read_text() == before
    assert "review" not in ledger.read_ledger(scored_tub / "latref")


def _ask(method, url):
    import urllib.error
    import urllib.request
    try:
        with urllib.request.urlopen(urllib.request.Request(url, method=method), timeout=10) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()


def test_every_request_needs_the_token_and_this_host(scored_tub):
    import urllib.error
    import urllib.request

    def get(url, headers=None, data=None):
        req = urllib.request.Request(url, headers=headers or {}, data=data)
        try:
            with urllib.request.urlopen(req, timeout=10) as r:
                return r.status, r.read()
        except urllib.error.HTTPError as exc:
            return exc.code, exc.read()

    with serving(scored_tub) as server:
        base, token = server.url.split("/?t=")
        assert get(server.url)[0] == 200
        assert get(base + "/img/0/45?t=" + token)[1][:2] == b"\xff\xd8"            # a JPEG of the tub
        for url in (base + "/", base + "/img/0/45", base + "/api/tub/0/state?t=wrong"):
            status, body = get(url)
            assert status == 403 and "token" in json.loads(body)["error"]
        status, body = get(server.url, headers={"Host": "evil.example:%d" % server.port})      # DNS rebinding
        assert status == 403 and "Host" in json.loads(body)["error"]
        for path in ("/img/0/99999", "/img/0/..%2F..%2Fmanifest.json", "/static/..%2F..%2Fserver.py", "/img/7/1"):
            status, body = get(base + path + "?t=" + token)
            assert status == 404 and set(json.loads(body)) == {"error"}
        status, body = get(base + "/api/tub/0/decide?t=" + token, data=b"{not json",
                           headers={"Content-Type": "application/json"})
        assert status == 400 and "not JSON" in json.loads(body)["error"]
        status, body = get(base + "/api/tub/0/decide?t=" + token, data=b'{"event": 1, "action": "delete"}',
                           headers={"Content-Type": "text/plain"})
        assert status == 415
        status, body = get(base + "/api/tub/0/decide?t=" + token, data=b'{"event": 99, "action": "delete"}',
                           headers={"Content-Type": "application/json"})
        assert status == 409 and "no event 99" in json.loads(body)["error"]
        assert b"Traceback" not in body
        for method, code in (("OPTIONS", 403), ("PUT", 501)):   # a preflight, a method it does not serve
            status, body = _ask(method, base + "/api/tub/0/decide?t=" + token)
            assert status == code and "error" in json.loads(body)


def test_latref_review_with_host_prints_a_token_url_and_stops_on_ctrl_c(scored_tub):
    import signal
    import urllib.error
    import urllib.request
    # Ctrl-C as at a terminal: a shell without job control (CI, `cmd &`) starts children with SIGINT ignored
    proc = subprocess.Popen([sys.executable, "-m", "donkey_latref", "review", str(scored_tub), "--host", "127.0.0.1",
                             "--port", "0", "--no-browser"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        lines = [proc.stdout.readline(), proc.stdout.readline()]
        assert "3 event(s) to review" in lines[0]
        url = lines[1].split()[2]
        base, token = url.split("/?t=")
        assert len(token) >= 24
        with urllib.request.urlopen(base + "/api/tubs?t=" + token, timeout=10) as r:
            assert json.loads(r.read())["tubs"][0]["name"] == scored_tub.name
        with pytest.raises(urllib.error.HTTPError) as exc:
            urllib.request.urlopen(base + "/api/tubs", timeout=10)
        assert exc.value.code == 403
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0 and "review stopped" in out and "Traceback" not in err
    finally:
        if proc.poll() is None:
            proc.kill()


def test_latref_review_of_an_unscored_tub_is_one_line(tub_copy):
    from shared_tubs import latref
    rc, out, err = latref("review", tub_copy, "--no-browser")
    assert rc == 2 and err.strip().startswith("latref: error: no scores at") and "Traceback" not in err


def test_the_static_report_shows_each_flagged_event_as_a_filmstrip_from_disk(scored_tub, browser, tmp_path):
    from donkey_latref.offline.report import write_report
    out = write_report(scored_tub)
    page = out.read_text()
    assert page.count('<div class="ev">') == len(RUNS)
    assert "frames repeat: the camera sends one image again and again, for" in page
    assert "the picture is blurred" in page and "latref review" in page
    browser.get(out.as_uri())                                       # a static page, opened from disk
    sizes = browser.execute_script("return [...document.querySelectorAll('.strip img')].map(i => i.naturalWidth)")
    assert len(sizes) == 3 * 8 and all(w == 160 for w in sizes)    # the tub's own 160x120 frames, embedded
    if read_summary(scored_tub / "latref")["pcc_median"] < 0.5:      # a 2-epoch fit: grey reconstructions
        assert "No reconstruction gallery" in page and "report_gallery.png" not in page
    browser.execute_script("document.querySelector('.ev').scrollIntoView()")
    browser.save_screenshot(str(tmp_path / "report.png"))


def test_several_tubs_switch_by_number_key(scored_tub, office_300, tmp_path, browser):
    from donkey_latref.sidecar import tub_identity
    second = tmp_path / "second"
    shutil.copytree(office_300, second, ignore=shutil.ignore_patterns("latref"))
    index = open_tub(second)
    flags = ((index.indexes >= 100) & (index.indexes <= 119)).astype(np.int64)
    (second / "latref").mkdir()
    write_scores(second / "latref", index.indexes, np.full(len(flags), 0.9), np.full(len(flags), 0.9), flags)
    write_summary(second / "latref", {"tub": str(second), "threshold": 0.5, "decision_config": {"signal": "pcc"},
                                              "flagged_spans": [[100, 119]], "flagged_by": {"spans": ["spots"]},
                                              "tub_id": tub_identity(second)})
    with serving(scored_tub, second) as server:
        open_page(browser, server)
        assert len(listed(browser)) == 3
        press(browser, "2")
        wait(browser, lambda d: listed(d) == [(100, 119, "")])
        assert "second" in browser.find_element(By.ID, "tubinfo").text
        assert browser.find_element(By.ID, "reason").text.startswith("Round static spots sit on the lens")
        press(browser, "d")
        wait(browser, lambda d: listed(d) == [(100, 119, "delete")])
        press(browser, "1")
        wait(browser, lambda d: [x[:2] for x in listed(d)] == [(a, b) for a, b, _ in RUNS])
    assert deleted_indexes(second) == set(range(100, 120)) and deleted_indexes(scored_tub) == OWNER | set(
        i for a, b, _ in RUNS for i in range(a, b + 1))
