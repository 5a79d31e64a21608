"""How fast the review page answers, in a real browser (Debian's headless Chromium, through selenium).

    latref clean ../shared/tubs/ccloud_office_wood --workdir /tmp/office-work      # scores, once
    python benchmarks/review_page.py --workdir /tmp/office-work

Times, for a scored tub (default: the 14,135-frame office tub): the server's start (reading the tub
and its scores), the time to the first drawn timeline (from the navigation's start, over --runs page
loads, the first one cold), and each page action as the owner makes it - a key press until the page
has drawn the answer: next / previous event, an edge moved, and the changes that go through the
ledger (add an event, delete, keep, undo). The changes run on a twin of the tub in a temporary
folder (its manifest and catalogs copied, its images linked), so the tub itself is never written;
events are added there by range (a clean tub may have none flagged). Targets: timeline under 1 s,
every action drawn under 100 ms (the page draws a decision at once; the server's answer, after
the ledger's fsynced writes, is timed beside it). Prints a table; not a test.
"""
import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OFFICE = ROOT.parent / "shared" / "tubs" / "ccloud_office_wood"


def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    chromium, driver = shutil.which("chromium"), shutil.which("chromedriver")
    if not (chromium and driver):
        sys.exit("needs Debian's chromium and chromium-driver (apt-get install chromium chromium-driver)")
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--window-size=1400,1000", "--no-first-run"):
        opts.add_argument(arg)
    return webdriver.Chrome(service=Service(driver), options=opts)


def twin(tub, sidecar, folder):
    """A writable copy of ``tub`` (manifest and catalogs copied, images linked) with its scores."""
    out = Path(folder) / tub.name
    out.mkdir(parents=True)
    for f in tub.iterdir():
        if f.is_file():
            shutil.copyfile(f, out / f.name)          # the data, not a read-only tub's modes
    (out / "images").symlink_to((tub / "images").resolve())
    (out / "latref").mkdir()
    for name in ("scores.csv", "summary.json", "signals.csv"):
        if (sidecar / name).is_file():
            shutil.copyfile(sidecar / name, out / "latref" / name)
    return out


def first_timeline(driver, url, runs):
    out = []
    for k in range(runs):
        driver.get(url)
        out.append(driver.execute_async_script("""
            const done = arguments[arguments.length - 1];
            (function poll() { const t = window.latrefTimings && window.latrefTimings.timeline;
                               if (t) done(t); else setTimeout(poll, 5); })();"""))
    return out


KEY = """
    const [key, shift, what, done] = [arguments[0], arguments[1], arguments[2], arguments[arguments.length - 1]];
    const before = window.latrefTimings[what];
    window.latrefTimings[what] = undefined;
    const t0 = performance.now();
    document.dispatchEvent(new KeyboardEvent("keydown", {key: key, shiftKey: shift, bubbles: true}));
    let drawn = null;
    requestAnimationFrame(() => {            // the frame after the key: what the page drew at once
        drawn = performance.now() - t0;
        if (!what) done([drawn, drawn]);
    });
    if (!what) return;
    (function poll() {                       // a change: until the server's answer is drawn (change() times it)
        if (window.latrefTimings[what] !== undefined && drawn !== null)
            requestAnimationFrame(() => done([drawn, performance.now() - t0]));
        else if (performance.now() - t0 > 10000) done([-1, -1]);
        else setTimeout(poll, 1);
    })();"""


def press(driver, key, what=None, shift=False):
    """(ms until the page drew its first answer, ms until the server's answer was drawn)."""
    return driver.execute_async_script(KEY, key, shift, what)


def actions(driver, url, indexes, repeat):
    """Each action's times (ms) on the twin: events added over the drive, then decided and undone."""
    driver.get(url)
    first_timeline(driver, url, 1)
    times = {}

    def take(name, answer, saved=False):
        drawn, done = answer
        times.setdefault(name, []).append(drawn)
        if saved:
            times.setdefault(name.split(":")[0] + ": saved and drawn", []).append(done)

    n = len(indexes)
    for k in range(repeat):
        a = indexes[int(n * (k + 0.5) / repeat)]
        driver.execute_script("S.selection = [arguments[0], arguments[1]];", a, a + 40)
        take("add an event (a): drawn", press(driver, "a", "add"), saved=True)
    for k in range(repeat):
        take("next event (j)", press(driver, "j"))
    for k in range(repeat):
        take("previous event (k)", press(driver, "k"))
    for k in range(repeat):
        take("move an edge (shift+right)", press(driver, "ArrowRight", shift=True))
        time.sleep(0.3)              # the edge is sent when the keys rest
        press(driver, "u", "undo")
    for k in range(repeat):
        driver.execute_script("select(arguments[0])", k)
        take("delete (d): drawn", press(driver, "d", "decide"), saved=True)
        take("undo (u): drawn", press(driver, "u", "undo"), saved=True)
        driver.execute_script("select(arguments[0])", k)
        take("keep (g): drawn", press(driver, "g", "decide"), saved=True)
        take("undo (u): drawn", press(driver, "u", "undo"), saved=True)
    return times


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--tub", default=str(OFFICE), help="a scored tub (default: the office tub of ../shared)")
    p.add_argument("--workdir", default=None, help="where `latref clean --workdir` put its scores")
    p.add_argument("--runs", type=int, default=5, help="page loads for the timeline (default 5)")
    p.add_argument("--repeat", type=int, default=5, help="times each action is taken (default 5)")
    args = p.parse_args(argv)
    import logging
    logging.basicConfig(level=logging.WARNING)
    from donkey_latref.offline.review.decisions import TubReview
    from donkey_latref.offline.review.server import ReviewServer
    from donkey_latref.sidecar import sidecar_dir

    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    review = TubReview(args.tub, args.workdir)
    start_s = time.perf_counter() - t0
    payload = len(review.overview_json())
    server = ReviewServer([review], port=0)
    server.start_in_thread()
    driver = browser()
    rows = []
    try:
        timeline = first_timeline(driver, server.url, args.runs)
        with tempfile.TemporaryDirectory() as folder:
            copy = twin(review.path, sidecar_dir(review.path, args.workdir, create=False), folder)
            twin_server = ReviewServer([TubReview(copy)], port=0)
            twin_server.start_in_thread()
            try:
                times = actions(driver, twin_server.url, [int(i) for i in review.index.indexes], args.repeat)
            finally:
                twin_server.shutdown()
                twin_server.server_close()
    finally:
        driver.quit()
        server.shutdown()
        server.server_close()
    print("review page: %s, %d records, %d flagged events; Chromium %s" % (
        review.path.name, len(review.index), len(review.detected), shutil.which("chromium")))
    print("server start (tub, scores, timestamps): %.2f s; timeline data %.0f kB; load average %.1f before, "
          "%.1f after, on %d cores" % (start_s, payload / 1e3, load_before, os.getloadavg()[0], os.cpu_count()))
    print()
    print("%-40s %10s %10s %8s %s" % ("", "median ms", "max ms", "target", "n"))
    rows.append(("first drawn timeline (cold, then warm)", timeline, 1000))
    rows += [(name, t, None if "saved" in name else 100) for name, t in times.items()]
    for name, values, target in rows:
        ok = min(values) >= 0 and (target is None or max(values) < target)
        print("%-40s %10.1f %10.1f %8s %d%s" % (name, statistics.median(values), max(values),
                                               "<%d" % target if target else "-", len(values),
                                               "" if ok else "  (missed)"))
    print("(drawn: the page's answer to the key; saved: the server's, after the ledger's journalled, fsynced "
          "write, drawn again)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
