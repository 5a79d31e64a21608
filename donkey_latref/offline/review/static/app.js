// latref review: one page, no build step, nothing fetched from outside this server.
"use strict";

const TOKEN = new URLSearchParams(location.search).get("t") || "";
const $ = (id) => document.getElementById(id);
window.latrefTimings = {};

const S = {
  tubs: [], tub: 0, overview: {}, state: null, sel: -1, edge: "first",
  drag: null, selection: null, busy: Promise.resolve(), pending: 0, play: null, frames: [], frame: 0, playing: true,
};

// ---------------------------------------------------------------------------------- server
async function api(path, body) {
  const opt = { headers: {} };        // a GET carries the token in its URL (the page preloads the first)
  if (body !== undefined) {
    opt.headers["X-Latref-Token"] = TOKEN;
    opt.method = "POST";
    opt.headers["Content-Type"] = "application/json";
    opt.body = JSON.stringify(body);
  }
  let r, data;
  if (body === undefined) path += "?t=" + encodeURIComponent(TOKEN);    // a GET's cache key is this server's
  try {
    r = await fetch(path, opt);
  } catch (e) {
    throw new Error("the review server does not answer (was `latref review` stopped?)");
  }
  try { data = await r.json(); } catch (e) { throw new Error("the server answered " + r.status); }
  if (!r.ok) throw new Error(data.error || ("error " + r.status));
  return data;
}
const imgUrl = (tub, index) => "/img/" + tub + "/" + index + "?t=" + encodeURIComponent(TOKEN);

function showError(msg) {
  const box = $("error");
  box.textContent = msg;
  box.hidden = false;
  clearTimeout(showError.timer);
  showError.timer = setTimeout(() => { box.hidden = true; }, 8000);
}

// one change at a time, in order; the answer is the tub's new state
function change(what, body, then) {
  S.pending += 1;                      // changes asked for and not answered yet (0: all saved)
  S.busy = S.busy.then(async () => {
    const t0 = performance.now();
    try {
      const state = await api("/api/tub/" + S.tub + "/" + what, body);
      setState(state, then ? then(state) : undefined);
      $("error").hidden = true;
    } catch (e) {
      showError(e.message);
      await loadState();
    }
    window.latrefTimings[what] = performance.now() - t0;
    S.pending -= 1;
  });
  return S.busy;
}

async function loadState() {
  try { setState(await api("/api/tub/" + S.tub + "/state")); } catch (e) { showError(e.message); }
}

// ---------------------------------------------------------------------------------- model
const ov = () => S.overview[S.tub];
const events = () => (S.state ? S.state.events : []);
const current = () => events()[S.sel];

function position(index) {            // _index -> record position (first position >= index)
  const idx = ov().indexes;
  let lo = 0, hi = idx.length;
  while (lo < hi) { const m = (lo + hi) >> 1; if (idx[m] < index) lo = m + 1; else hi = m; }
  return Math.min(lo, idx.length - 1);
}

function setState(state, selectId) {
  const before = current();
  S.state = state;
  let id = selectId !== undefined ? selectId : (state.selected !== undefined && state.selected !== null
    ? state.selected : (before ? before.id : undefined));
  let k = events().findIndex((e) => e.id === id);
  if (k < 0 && before) k = events().findIndex((e) => e.last >= before.first);
  if (k < 0) k = events().length ? 0 : -1;
  const changed = !before || !current() || k !== S.sel || before.first !== events()[k]?.first
    || before.last !== events()[k]?.last;
  S.sel = k;
  renderList();
  drawTimeline();
  if (changed) renderDetail(); else renderHeadline();
}

// ---------------------------------------------------------------------------------- timeline
let curveCache = null;
const MARGIN = 40;                     // the timeline's left margin, for the row labels

function curveColumns(width) {
  const o = ov();
  if (curveCache && curveCache.tub === S.tub && curveCache.width === width) return curveCache;
  const n = o.curve.length, lo = new Float32Array(width).fill(NaN), hi = new Float32Array(width).fill(NaN);
  const owner = new Uint8Array(width), latref = new Uint8Array(width);
  for (let p = 0; p < n; p++) {
    const v = o.curve[p];
    if (v === null) continue;
    const x = Math.min(width - 1, Math.floor(p * width / n));
    if (!(lo[x] <= v)) lo[x] = v;
    if (!(hi[x] >= v)) hi[x] = v;
  }
  const vals = o.curve.filter((v) => v !== null).sort((a, b) => a - b);
  let ymin = vals.length ? vals[Math.floor(vals.length * 0.002)] : 0;
  let ymax = vals.length ? vals[Math.ceil(vals.length * 0.998) - 1] : 1;
  if (o.threshold !== null) { ymin = Math.min(ymin, o.threshold); ymax = Math.max(ymax, o.threshold); }
  if (vals.length) { ymin = Math.min(ymin, vals[0]); }
  if (ymax - ymin < 1e-6) { ymax += 0.5; ymin -= 0.5; }
  curveCache = { tub: S.tub, width, lo, hi, ymin, ymax, owner, latref };
  return curveCache;
}

function drawTimeline() {
  const o = ov();
  if (!o || !S.state) return;
  const cv = $("timeline"), W = cv.clientWidth || 1000, H = 170;
  if (cv.width !== W) cv.width = W;
  const g = cv.getContext("2d"), n = o.indexes.length, top = 6, bottom = H - 34, L = MARGIN, w = W - L;
  const X = (p) => L + p * w / n;
  const c = curveColumns(w);
  const Y = (v) => bottom - (v - c.ymin) / (c.ymax - c.ymin) * (bottom - top);
  g.clearRect(0, 0, W, H);
  // gaps in time
  g.strokeStyle = "#999"; g.setLineDash([2, 3]); g.lineWidth = 1;
  for (const [a, b] of o.gaps) { const x = X(position(b)); g.beginPath(); g.moveTo(x, 0); g.lineTo(x, H); g.stroke(); }
  g.setLineDash([]);
  // events
  events().forEach((e, k) => {
    const x0 = X(position(e.first)), x1 = Math.max(x0 + 2, X(position(e.last) + 1));
    g.fillStyle = e.decision === "delete" ? "rgba(40,40,40,.45)" : e.decision === "keep" ? "rgba(44,160,44,.35)"
      : "rgba(214,39,40,.35)";
    g.fillRect(x0, top, x1 - x0, bottom - top);
    if (k === S.sel) { g.strokeStyle = "#1f4e8c"; g.lineWidth = 2; g.strokeRect(x0 - 2, 1, x1 - x0 + 4, bottom); }
  });
  // the decision curve and its threshold
  g.strokeStyle = "#1f4e8c"; g.lineWidth = 1; g.beginPath();
  let pen = false;
  if (n <= 2 * w) {                                  // few records: a line through each
    for (let p = 0; p < n; p++) {
      const v = o.curve[p];
      if (v === null) { pen = false; continue; }
      if (!pen) { g.moveTo(X(p + 0.5), Y(v)); pen = true; } else g.lineTo(X(p + 0.5), Y(v));
    }
  } else {                                           // many: each pixel column's lowest and highest
    for (let x = 0; x < w; x++) {
      if (isNaN(c.lo[x])) { pen = false; continue; }
      if (!pen) { g.moveTo(L + x, Y(c.hi[x])); pen = true; } else g.lineTo(L + x, Y(c.hi[x]));
      if (c.lo[x] !== c.hi[x]) g.lineTo(L + x, Y(c.lo[x]));
    }
  }
  g.stroke();
  if (o.threshold !== null) {
    g.strokeStyle = "#d62728"; g.setLineDash([6, 4]); g.beginPath();
    g.moveTo(L, Y(o.threshold)); g.lineTo(W, Y(o.threshold)); g.stroke(); g.setLineDash([]);
  }
  // deletions: the owner's (row 1) and latref's (row 2)
  const rows = [[S.state.owner_deleted, "#555", H - 28], [S.state.latref_deleted, "#ff7f0e", H - 16]];
  for (const [list, colour, y] of rows) {
    g.fillStyle = colour;
    let last = -1;
    for (const i of list) {
      const x = Math.floor(X(position(i)));
      if (x !== last) { g.fillRect(x, y, Math.max(1, w / n), 9); last = x; }
    }
  }
  g.fillStyle = "#777"; g.font = "10px sans-serif";
  g.fillText("yours", 2, H - 20); g.fillText("latref", 2, H - 8);
  g.fillText(c.ymax.toFixed(2), 2, top + 8); g.fillText(c.ymin.toFixed(2), 2, bottom);
  if (S.drag || S.selection) {
    const [a, b] = S.drag ? [S.drag.a, S.drag.b] : [position(S.selection[0]), position(S.selection[1])];
    g.fillStyle = "rgba(31,78,140,.25)";
    g.fillRect(X(Math.min(a, b)), 0, Math.max(2, X(Math.max(a, b) + 1) - X(Math.min(a, b))), H);
  }
  if (!window.latrefTimings.timeline) {
    window.latrefTimings.timeline = performance.now();
    cv.dataset.drawn = "1";
  }
}

function positionAt(evt) {
  const cv = $("timeline"), r = cv.getBoundingClientRect();
  const f = Math.max(0, Math.min(1, (evt.clientX - r.left - MARGIN) / (r.width - MARGIN)));
  return Math.min(ov().indexes.length - 1, Math.floor(f * ov().indexes.length));
}

function setupTimeline() {
  const cv = $("timeline");
  cv.addEventListener("mousedown", (evt) => { const p = positionAt(evt); S.drag = { a: p, b: p, x: evt.clientX }; });
  window.addEventListener("mousemove", (evt) => {
    if (!S.drag) return;
    S.drag.b = positionAt(evt);
    drawTimeline();
  });
  window.addEventListener("mouseup", (evt) => {
    if (!S.drag) return;
    const d = S.drag; S.drag = null;
    if (Math.abs(evt.clientX - d.x) < 4) {           // a click: the event under it, or the nearest
      const index = ov().indexes[d.a];
      let best = -1, dist = Infinity;
      events().forEach((e, k) => {
        const dd = index < e.first ? e.first - index : index > e.last ? index - e.last : 0;
        if (dd < dist) { dist = dd; best = k; }
      });
      S.selection = null; $("selection").textContent = "";
      if (best >= 0) select(best); else drawTimeline();
      return;
    }
    const idx = ov().indexes, a = Math.min(d.a, d.b), b = Math.max(d.a, d.b);
    S.selection = [idx[a], idx[b]];
    $("selection").textContent = "selected " + idx[a] + "-" + idx[b] + ": press a to add it as a missed event";
    drawTimeline();
  });
  window.addEventListener("resize", () => { curveCache = null; drawTimeline(); });
}

// ---------------------------------------------------------------------------------- list and detail
function renderList() {
  const ol = $("events");
  const evs = events();
  const undecided = evs.filter((e) => !e.decision).length;
  $("list-title").textContent = "Events: " + evs.length + " (" + undecided + " undecided)";
  const html = evs.map((e, k) => '<li data-k="' + k + '" data-id="' + e.id + '" data-first="' + e.first +
    '" data-last="' + e.last + '" data-decision="' + (e.decision || "") + '" class="' + (k === S.sel ? "sel" : "") +
    '"><b>' + e.first + "-" + e.last + "</b> " + (e.seconds !== null ? e.seconds.toFixed(1) + " s " : "") +
    (e.decision ? '<span class="badge ' + e.decision + '">' + (e.decision === "keep" ? "kept" : "deleted") +
      "</span> " : "") + '<span class="what">' + escapeHtml(e.reason) + "</span></li>").join("");
  ol.innerHTML = html;
  const li = ol.querySelector("li.sel");
  if (li) li.scrollIntoView({ block: "nearest" });
}

function escapeHtml(s) {
  return String(s).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
}

function renderHeadline() {
  const e = current();
  if (!e) {
    $("reason").textContent = events().length ? "" : "No events: nothing was flagged in this tub. Drag on the " +
      "timeline and press a to mark a stretch the detector missed.";
    $("range").textContent = "";
    return;
  }
  $("reason").textContent = e.reason[0].toUpperCase() + e.reason.slice(1);
  const d = e.decision ? '<span class="badge ' + e.decision + '">' + (e.decision === "keep" ? "kept by you" :
    "deleted by you") + "</span>" : '<span class="badge">undecided</span>';
  $("range").innerHTML = "records <b>" + e.first + "-" + e.last + "</b> (" + e.frames + " frames" +
    (e.source === "owner" ? ", added by you" : "") + ") " + d + (S.state.undo ? " &middot; u undoes " +
    escapeHtml(S.state.undo) : "");
  $("edge").textContent = S.edge;
}

function renderDetail() {
  renderHeadline();
  const e = current();
  stopPlayer();
  $("filmstrip").innerHTML = "";
  const cg = $("controls").getContext("2d");
  cg.clearRect(0, 0, 420, 120);
  if (!e) { $("player").removeAttribute("src"); return; }
  const o = ov(), ctx = Math.max(3, Math.round(o.rate));
  const pa = position(e.first), pb = position(e.last);
  const p0 = Math.max(0, pa - ctx), p1 = Math.min(o.indexes.length - 1, pb + ctx);
  S.frames = []; for (let p = p0; p <= p1; p++) S.frames.push(p);
  S.window = [p0, p1, pa, pb];
  // filmstrip: up to 12 frames of the event, one before and one after
  const inside = pb - pa + 1, count = Math.min(12, inside), picks = [];
  if (pa > p0) picks.push(pa - 1);
  for (let k = 0; k < count; k++) picks.push(pa + Math.round(k * (inside - 1) / Math.max(1, count - 1)));
  if (pb < p1) picks.push(pb + 1);
  $("filmstrip").innerHTML = [...new Set(picks)].map((p) => '<figure data-p="' + p + '" class="' +
    (p < pa || p > pb ? "outside" : "") + '"><img loading="lazy" src="' + imgUrl(S.tub, o.indexes[p]) +
    '" alt="record ' + o.indexes[p] + '"><figcaption>' + o.indexes[p] + "</figcaption></figure>").join("");
  S.frame = 0;
  startPlayer();
}

function drawControls() {
  const o = ov(), [p0, p1, pa, pb] = S.window, g = $("controls").getContext("2d"), W = 420, H = 120;
  const n = p1 - p0 + 1, X = (p) => (p - p0 + 0.5) * W / n, Y = (v) => H / 2 - v * (H / 2 - 8);
  g.clearRect(0, 0, W, H);
  g.fillStyle = "rgba(214,39,40,.15)"; g.fillRect(X(pa - 0.5), 0, X(pb + 0.5) - X(pa - 0.5), H);
  g.strokeStyle = "#ccc"; g.beginPath(); g.moveTo(0, H / 2); g.lineTo(W, H / 2); g.stroke();
  for (const [arr, colour] of [[o.angles, "#1f4e8c"], [o.throttles, "#ff7f0e"]]) {
    g.strokeStyle = colour; g.lineWidth = 1.5; g.beginPath();
    for (let p = p0; p <= p1; p++) { const v = arr[p] === null ? 0 : arr[p]; if (p === p0) g.moveTo(X(p), Y(v)); else g.lineTo(X(p), Y(v)); }
    g.stroke();
  }
  const p = S.frames[S.frame];
  g.strokeStyle = "#000"; g.lineWidth = 1; g.beginPath(); g.moveTo(X(p), 0); g.lineTo(X(p), H); g.stroke();
  g.fillStyle = "#1f4e8c"; g.font = "11px sans-serif"; g.fillText("steering " + fmt(o.angles[p]), 4, 12);
  g.fillStyle = "#ff7f0e"; g.fillText("throttle " + fmt(o.throttles[p]), 110, 12);
}
const fmt = (v) => (v === null ? "-" : v.toFixed(2));

function showFrame() {
  const o = ov(), p = S.frames[S.frame], [, , pa, pb] = S.window;
  const pl = $("player");
  pl.src = imgUrl(S.tub, o.indexes[p]);
  pl.className = p >= pa && p <= pb ? "inside" : "";
  const t = o.seconds[p];
  $("frameinfo").textContent = "record " + o.indexes[p] + (t !== null ? " at " + t.toFixed(2) + " s" : "") +
    (p < pa ? " (before the event)" : p > pb ? " (after the event)" : "") + (S.playing ? "" : " - paused");
  drawControls();
  const ahead = S.frames[(S.frame + 3) % S.frames.length];        // keep a few frames in flight
  new Image().src = imgUrl(S.tub, o.indexes[ahead]);
}

function startPlayer() {
  stopPlayer();
  showFrame();
  if (!S.playing) return;
  S.play = setInterval(() => { S.frame = (S.frame + 1) % S.frames.length; showFrame(); }, 1000 / Math.max(1, ov().rate));
}
function stopPlayer() { if (S.play) clearInterval(S.play); S.play = null; }

// ---------------------------------------------------------------------------------- actions
function select(k) {
  if (k < 0 || k >= events().length) return;
  S.sel = k;
  renderList(); drawTimeline(); renderDetail();
}

function nextUndecided(from) {
  const evs = events();
  for (let j = 1; j <= evs.length; j++) { const k = (from + j) % evs.length; if (!evs[k].decision) return k; }
  return -1;
}

function decide(action) {
  const e = current();
  if (!e) return;
  const k = S.sel;
  e.decision = action;                              // drawn at once; the server's answer then replaces it
  const next = nextUndecided(k), target = next >= 0 ? events()[next].id : e.id;
  S.sel = next >= 0 ? next : k;
  renderList(); drawTimeline(); renderDetail();
  window.latrefTimings.drawn = performance.now();
  change("decide", { event: e.id, action }, () => target);    // a refusal: the error shown, the state reloaded
}

let edgeTimer = null;
function moveEdge(step) {
  const e = current();
  if (!e) return;
  if (e.decision) { showError("this event is decided; press u to undo it before moving its edges"); return; }
  const idx = ov().indexes, pa = position(e.first), pb = position(e.last);
  let a = pa, b = pb;
  if (S.edge === "first") a = Math.max(0, Math.min(pb, pa + step)); else b = Math.min(idx.length - 1, Math.max(pa, pb + step));
  const evs = events(), prev = evs[S.sel - 1], next = evs[S.sel + 1];
  if (prev && idx[a] <= prev.last) a = position(prev.last + 1);
  if (next && idx[b] >= next.first) b = position(next.first) - 1;
  e.first = idx[a]; e.last = idx[b];                // drawn at once; sent when the keys rest
  drawTimeline(); renderList(); renderDetail();
  clearTimeout(edgeTimer);
  const id = e.id, first = e.first, last = e.last;
  edgeTimer = setTimeout(() => { edgeTimer = null; change("edges", { event: id, first, last }); }, 250);
}

function addSelection() {
  if (!S.selection) { showError("drag on the timeline first to select the stretch the detector missed"); return; }
  const [first, last] = S.selection;
  S.selection = null; $("selection").textContent = "";
  if (!events().some((e) => e.first <= last && first <= e.last)) {     // drawn at once (the server may refuse)
    const e = { id: null, first, last, decision: null, source: "owner", frames: position(last) - position(first) + 1,
      seconds: null, reason: "marked by the owner in the review (saving...)" };
    S.state.events.push(e);
    S.state.events.sort((x, y) => x.first - y.first);
    S.sel = events().indexOf(e);
    renderList(); drawTimeline(); renderDetail();
  }
  change("add", { first, last });
}

function undo() {
  if (edgeTimer) {                                   // an edge move not sent yet: undoing it is forgetting it
    clearTimeout(edgeTimer); edgeTimer = null;
    loadState();
    return;
  }
  const op = S.state && S.state.undo_op;
  if (op) {                                          // drawn at once; the server's answer then replaces it
    const k = events().findIndex((e) => e.id === op.event), e = events()[k];
    if (e && (op.op === "keep" || op.op === "delete")) e.decision = null;
    if (e && op.op === "edges") { e.first = op.before[0]; e.last = op.before[1]; }
    if (e && op.op === "add") S.state.events.splice(k, 1);
    if (e && op.op !== "add") S.sel = k;
    S.sel = Math.min(S.sel, events().length - 1);
    renderList(); drawTimeline(); renderDetail();
  }
  change("undo", {});
}

function onKey(evt) {
  if (evt.target && /INPUT|TEXTAREA|SELECT/.test(evt.target.tagName)) return;
  if (evt.ctrlKey || evt.metaKey || evt.altKey) return;
  const key = evt.key;
  const rate = Math.max(1, Math.round(ov() ? ov().rate : 20));
  const acts = {
    j: () => select(Math.min(events().length - 1, S.sel + 1)), ArrowDown: () => select(Math.min(events().length - 1, S.sel + 1)),
    k: () => select(Math.max(0, S.sel - 1)), ArrowUp: () => select(Math.max(0, S.sel - 1)),
    n: () => { const k = nextUndecided(S.sel); if (k >= 0) select(k); },
    d: () => decide("delete"), g: () => decide("keep"), u: () => undo(),
    e: () => { S.edge = S.edge === "first" ? "last" : "first"; $("edge").textContent = S.edge; },
    ArrowLeft: () => moveEdge(evt.shiftKey ? -rate : -1), ArrowRight: () => moveEdge(evt.shiftKey ? rate : 1),
    a: () => addSelection(),
    " ": () => { S.playing = !S.playing; if (S.playing) startPlayer(); else { stopPlayer(); showFrame(); } },
  };
  let act = acts[key];
  if (!act && /^[1-9]$/.test(key) && Number(key) <= S.tubs.length) act = () => openTub(Number(key) - 1);
  if (!act) return;
  evt.preventDefault();
  act();
}

async function openTub(k) {
  S.tub = k; S.sel = -1; S.selection = null; curveCache = null;
  document.querySelectorAll("#tubs button").forEach((b, j) => b.classList.toggle("on", j === k));
  try {
    const asked = k === 0 && S.first ? S.first : null;
    S.first = null;
    const [o, st] = await Promise.all([S.overview[k] ? S.overview[k] : asked ? asked[0] : api("/api/tub/" + k + "/overview"),
      asked ? asked[1] : api("/api/tub/" + k + "/state")]);
    if (!o.indexes) o.indexes = Array.from({ length: o.records }, (_, j) => o.first_index + j);  // 0..n-1 unsent
    S.overview[k] = o;
    if (!window.latrefTimings.data) window.latrefTimings.data = performance.now();
    $("tubinfo").textContent = o.path + " - " + o.records + " records at " + o.rate.toFixed(1) + " Hz" +
      (o.writable ? "" : " - read-only: decisions are refused");
    $("curve-label").textContent = o.curve_label;
    S.state = null;
    setState(st, st.events.length ? st.events[0].id : undefined);
  } catch (e) { showError(e.message); }
}

async function main() {
  window.latrefTimings.script = performance.now();
  setupTimeline();
  document.addEventListener("keydown", onKey);
  $("events").addEventListener("click", (evt) => { const li = evt.target.closest("li"); if (li) select(Number(li.dataset.k)); });
  $("filmstrip").addEventListener("click", (evt) => {
    const f = evt.target.closest("figure");
    if (!f) return;
    S.frame = Math.max(0, S.frames.indexOf(Number(f.dataset.p))); S.playing = false; stopPlayer(); showFrame();
  });
  const first = [api("/api/tub/0/overview"), api("/api/tub/0/state")];    // asked at once, not after the list
  first.forEach((p) => p.catch(() => {}));
  try {
    S.tubs = (await api("/api/tubs")).tubs;
  } catch (e) { showError(e.message); $("reason").textContent = e.message; return; }
  S.first = first;
  $("tubs").innerHTML = S.tubs.map((t, k) => '<button type="button" tabindex="-1" title="' + escapeHtml(t.path) +
    '">' + (k + 1) + " " + escapeHtml(t.name) + "</button>").join("");
  document.querySelectorAll("#tubs button").forEach((b, k) => b.addEventListener("click", () => openTub(k)));
  await openTub(0);
}

main();
