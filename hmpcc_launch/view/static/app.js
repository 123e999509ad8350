// HMPCC view: draws the frames of /api on a 2-D canvas (no WebGL: it renders headless too).
// Live: long-polls /api/frame?after=SEQ, so it always draws the newest frame and skips the rest.
// Replay: fetches /api/frame?step=K for the step the clock (play, speed, scrubber) points at.
"use strict";

const HUMAN = "#6a3d9a", OBSTACLE = "#595959", BOUNDARY = "#111111";
const CONTACT = "#e00000", INTRUSION = "#ff8c00";
const TRAIL = 60; // steps of trail kept per robot

const S = {
  info: null, map: null, mapVersion: -1, epoch: 0, heat: null, background: null,
  backgroundKey: "", legendKey: "", eventsKey: "", chartAt: 0, frame: null, shown: null,
  points: [], events: [], trails: new Map(), robotsSeen: new Map(),
  draws: 0, frozen: false, playing: true, speed: 1, clock: 0, lastTick: 0, fetching: false,
  pendingSeek: null,
};
const $ = (id) => document.getElementById(id);
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
const on = (id) => $(id).checked;

// the per-session token of the URL the view printed; every API request carries it
const TOKEN = new URLSearchParams(location.search).get("token") || "";

async function getJSON(url) {
  const r = await fetch(url, { cache: "no-store", headers: { "X-HMPCC-Token": TOKEN } });
  if (!r.ok) throw new Error(`${url}: ${r.status}`);
  return r.json();
}

// -- map and heat map ---------------------------------------------------------------------

function buildHeat(map) {
  const d = map.density, bytes = atob(d.data);
  const c = document.createElement("canvas");
  c.width = d.nx; c.height = d.ny;
  const g = c.getContext("2d"), img = g.createImageData(d.nx, d.ny);
  const lo = [247, 252, 245], hi = [0, 109, 44]; // light to dark green
  for (let i = 0; i < bytes.length; i++) {
    const v = bytes.charCodeAt(i);
    if (v === 255) { img.data[4 * i + 3] = 0; continue; } // outside the free space
    const f = Math.sqrt(v / 254);
    for (let k = 0; k < 3; k++) img.data[4 * i + k] = Math.round(lo[k] + f * (hi[k] - lo[k]));
    img.data[4 * i + 3] = Math.round(40 + 120 * f);
  }
  g.putImageData(img, 0, 0);
  return c;
}

async function loadMap() {
  for (;;) {
    try {
      const m = await getJSON("/api/map");
      if (m) { S.map = m; S.mapVersion = m.version ?? 0; S.heat = buildHeat(m); return; }
    } catch (e) { /* the server may be starting */ }
    setStatus("waiting for the run's map…");
    await sleep(500);
  }
}

// -- drawing --------------------------------------------------------------------------------

function transform(W, H) {
  const [x0, y0, x1, y1] = S.map.bounds, m = 14;
  const scale = Math.min((W - 2 * m) / (x1 - x0), (H - 2 * m) / (y1 - y0));
  return { scale, ox: (W - scale * (x1 - x0)) / 2 - scale * x0,
           oy: (H + scale * (y1 - y0)) / 2 + scale * y0 };
}

function path(g, T, pts, close) {
  g.beginPath();
  pts.forEach(([x, y], i) => {
    const px = T.ox + T.scale * x, py = T.oy - T.scale * y;
    if (i) g.lineTo(px, py); else g.moveTo(px, py);
  });
  if (close) g.closePath();
}

function disk(g, T, x, y, r) {
  g.beginPath();
  g.arc(T.ox + T.scale * x, T.oy - T.scale * y, r, 0, 2 * Math.PI);
}

function alpha(hex, a) {
  const n = parseInt(hex.slice(1), 16);
  return `rgba(${n >> 16},${(n >> 8) & 255},${n & 255},${a})`;
}

// The background (free space and heat map) is drawn once per size and kept: scaling the heat
// map with smoothing is the costliest part of a frame for a software-rendered canvas.
function drawStatic(g, T, W, H, dpr) {
  const key = `${W}x${H}@${dpr}:${S.mapVersion}:${on("t-density")}`;
  if (!S.background || S.backgroundKey !== key) {
    const c = document.createElement("canvas");
    c.width = Math.round(W * dpr); c.height = Math.round(H * dpr);
    const b = c.getContext("2d"), m = S.map;
    b.setTransform(dpr, 0, 0, dpr, 0, 0);
    b.fillStyle = "#f4f4f4"; b.fillRect(0, 0, W, H);
    path(b, T, m.boundary, true);
    b.fillStyle = "#ffffff"; b.fill();
    if (on("t-density")) {
      const [x0, y0, x1, y1] = m.bounds;
      b.imageSmoothingEnabled = true;
      b.drawImage(S.heat, T.ox + T.scale * x0, T.oy - T.scale * y1,
                  T.scale * (x1 - x0), T.scale * (y1 - y0));
    }
    S.background = c; S.backgroundKey = key;
  }
  g.drawImage(S.background, 0, 0, W, H);
}

function drawObstacles(g, T) {
  const m = S.map;
  g.fillStyle = OBSTACLE;
  for (const poly of m.obstacles) { path(g, T, poly, true); g.fill(); }
  for (const [x, y, r] of m.circles) { disk(g, T, x, y, r * T.scale); g.fill(); }
  path(g, T, m.boundary, true);
  g.strokeStyle = BOUNDARY; g.lineWidth = 2; g.stroke();
}

function drawCells(g, T, f) {
  for (const r of f.robots) {
    if (on("t-cells") && r.cell.length) {
      g.beginPath();
      for (const ring of r.cell) {
        ring.forEach(([x, y], i) => {
          const px = T.ox + T.scale * x, py = T.oy - T.scale * y;
          if (i) g.lineTo(px, py); else g.moveTo(px, py);
        });
        g.closePath();
      }
      g.fillStyle = alpha(r.c, 0.13); g.fill("evenodd");
      g.strokeStyle = alpha(r.c, 0.75); g.lineWidth = 1; g.stroke();
    }
    if (on("t-range")) {
      disk(g, T, r.x, r.y, S.map.sensing_range * T.scale);
      g.setLineDash([4, 4]); g.strokeStyle = alpha(r.c, 0.6); g.lineWidth = 1; g.stroke();
      g.setLineDash([]);
    }
  }
}

function drawPredictions(g, T, f) {
  if (!on("t-preds")) return;
  for (const p of f.preds) {
    const n = p.m.length;
    p.m.forEach(([x, y], j) => {
      const [a, b, ang] = p.e[j];
      g.beginPath();
      g.ellipse(T.ox + T.scale * x, T.oy - T.scale * y, Math.max(a * T.scale, 0.5),
                Math.max(b * T.scale, 0.5), -ang, 0, 2 * Math.PI);
      g.strokeStyle = alpha(HUMAN, 0.75 - 0.55 * j / Math.max(n - 1, 1)); g.lineWidth = 1;
      g.stroke();
      disk(g, T, x, y, 1.5); g.fillStyle = alpha(HUMAN, 0.6); g.fill();
    });
  }
}

function drawPlansAndTrails(g, T, f) {
  for (const r of f.robots) {
    const trail = S.trails.get(r.id);
    if (on("t-trails") && trail && trail.length > 1) {
      path(g, T, trail, false);
      g.strokeStyle = alpha(r.c, 0.45); g.lineWidth = 1.2; g.stroke();
    }
    if (on("t-plans") && r.plan.length) {
      path(g, T, [[r.x, r.y], ...r.plan], false);
      g.strokeStyle = r.c; g.lineWidth = 2; g.stroke();
      const [ex, ey] = r.plan[r.plan.length - 1];
      disk(g, T, ex, ey, 2.5); g.fillStyle = r.c; g.fill();
    }
  }
}

function drawMarks(g, T, f) {
  for (const r of f.robots) {
    if (!r.intr.length) continue;
    disk(g, T, r.x, r.y, S.map.safety_distance * T.scale);
    g.strokeStyle = INTRUSION; g.lineWidth = 2.5; g.stroke();
  }
  g.strokeStyle = CONTACT; g.lineWidth = 3;
  for (const e of S.events) {
    if (e.kind !== "contact" || e.step > f.step || e.x === null) continue;
    const px = T.ox + T.scale * e.x, py = T.oy - T.scale * e.y, k = 7;
    g.beginPath(); g.moveTo(px - k, py - k); g.lineTo(px + k, py + k);
    g.moveTo(px + k, py - k); g.lineTo(px - k, py + k); g.stroke();
  }
}

function drawAgents(g, T, f) {
  const labels = on("t-labels");
  g.font = "11px system-ui, sans-serif";
  const hr = Math.max(S.map.human_radius * T.scale, 4);
  for (const h of f.humans) {
    disk(g, T, h.x, h.y, hr); g.fillStyle = HUMAN; g.fill();
    g.strokeStyle = "#fff"; g.lineWidth = 1.5; g.stroke();
  }
  const rr = Math.max(S.map.robot_radius * T.scale, 6);
  for (const r of f.robots) {
    const px = T.ox + T.scale * r.x, py = T.oy - T.scale * r.y;
    if (S.map.heading) { // a nose outside the disk, so the disk's centre keeps its colour
      const c = Math.cos(r.th), s = Math.sin(r.th);
      g.beginPath();
      g.moveTo(px + (rr + 7) * c, py - (rr + 7) * s);
      g.lineTo(px + rr * c - 4 * s, py - rr * s - 4 * c);
      g.lineTo(px + rr * c + 4 * s, py - rr * s + 4 * c);
      g.closePath(); g.fillStyle = "#222"; g.fill();
    }
    disk(g, T, r.x, r.y, rr); g.fillStyle = r.c; g.fill();
    g.strokeStyle = "#fff"; g.lineWidth = 2; g.stroke();
  }
  if (!labels) return;
  g.fillStyle = "#111";
  for (const r of f.robots) g.fillText(String(r.id), T.ox + T.scale * r.x + rr + 2,
                                       T.oy - T.scale * r.y - rr - 1);
  g.fillStyle = HUMAN;
  for (const h of f.humans) g.fillText(`h${h.id}`, T.ox + T.scale * h.x + hr + 2,
                                       T.oy - T.scale * h.y + hr + 9);
}

function draw() {
  const c = $("scene"), f = S.frame;
  if (!S.map || !f) return;
  const dpr = window.devicePixelRatio || 1, W = c.clientWidth, H = c.clientHeight;
  if (c.width !== Math.round(W * dpr) || c.height !== Math.round(H * dpr)) {
    c.width = Math.round(W * dpr); c.height = Math.round(H * dpr);
  }
  const g = c.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  const T = transform(W, H);
  drawStatic(g, T, W, H, dpr);
  drawCells(g, T, f);
  drawObstacles(g, T);
  drawPredictions(g, T, f);
  drawPlansAndTrails(g, T, f);
  drawMarks(g, T, f);
  drawAgents(g, T, f);
  g.fillStyle = "#111"; g.font = "13px system-ui, sans-serif";
  g.fillText(`t = ${f.t.toFixed(1)} s   step ${f.step}`, 10, 18);
  S.draws += 1;
  const rect = c.getBoundingClientRect();
  S.shown = { step: f.step, t: f.t, scale: T.scale, ox: T.ox + rect.left, oy: T.oy + rect.top,
              dpr, robots: f.robots.length, humans: f.humans.length };
  const t = performance.now();
  if (S.info.mode === "replay" || t - S.chartAt > 500) { S.chartAt = t; drawChart(); } // 2 Hz live
}

function drawChart() {
  const c = $("chart"), dpr = window.devicePixelRatio || 1;
  const W = c.clientWidth, H = c.clientHeight;
  if (c.width !== Math.round(W * dpr)) { c.width = Math.round(W * dpr); c.height = Math.round(H * dpr); }
  const g = c.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, W, H);
  const every = Math.max(1, Math.ceil(S.points.length / 1500)); // at most ~1500 points drawn
  const pts = S.points.filter((p, i) => p[2] !== null && (i % every === 0
                                                          || i === S.points.length - 1));
  if (pts.length < 1) return;
  const t0 = pts[0][1], t1 = Math.max(pts[pts.length - 1][1], t0 + 1e-9);
  let hmin = Infinity, hmax = -Infinity;
  for (const p of pts) { hmin = Math.min(hmin, p[2]); hmax = Math.max(hmax, p[2]); }
  const panes = [["H", 2, hmin, hmax, "#1f77b4", 4], ["E", 3, 0, 1, "#2ca02c", H / 2 + 4]];
  g.font = "10px system-ui, sans-serif";
  for (const [name, k, lo, hi, color, top] of panes) {
    const h = H / 2 - 14, left = 30, w = W - left - 4;
    const y = (v) => top + h - (h * (v - lo)) / Math.max(hi - lo, 1e-9);
    g.strokeStyle = "#ccc"; g.strokeRect(left, top, w, h);
    g.fillStyle = "#555";
    g.fillText(name, 2, top + 10);
    g.fillText(hi.toFixed(2), 2, top + 20); g.fillText(lo.toFixed(2), 2, top + h);
    g.beginPath();
    pts.forEach((p, i) => {
      const x = left + (w * (p[1] - t0)) / (t1 - t0);
      if (i) g.lineTo(x, y(p[k])); else g.moveTo(x, y(p[k]));
    });
    g.strokeStyle = color; g.lineWidth = 1.5; g.stroke();
    for (const e of S.events) { // contacts and intrusions as ticks on the time axis
      if (e.kind !== "contact" && e.kind !== "intrusion") continue;
      const x = left + (w * (e.t - t0)) / (t1 - t0);
      g.strokeStyle = e.kind === "contact" ? CONTACT : INTRUSION;
      g.beginPath(); g.moveTo(x, top + h - 5); g.lineTo(x, top + h); g.stroke();
    }
    if (S.frame) {
      const x = left + (w * (S.frame.t - t0)) / (t1 - t0);
      g.strokeStyle = "#888"; g.beginPath(); g.moveTo(x, top); g.lineTo(x, top + h); g.stroke();
    }
  }
  g.fillStyle = "#555"; g.fillText(`t [s]  ${t0.toFixed(0)} … ${t1.toFixed(1)}`, 30, H - 1);
}

// -- side panel ----------------------------------------------------------------------------

// Text from the run (names, event kinds, ids) only ever goes in through textContent: a run
// folder's strings are never markup (the server's Content-Security-Policy backs this up).
function node(tag, cls, text) {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (text !== undefined) e.textContent = String(text);
  return e;
}
function setStatus(text, badges = []) { $("status").replaceChildren(...badges, text); }

function updatePanel() {
  const f = S.frame, live = S.info.mode === "live";
  const badges = [live ? node("span", "badge live", "LIVE") : node("span", "badge replay", "REPLAY")];
  if (live && f && f.world_alive === false) badges[0] = node("span", "badge ended", "RUN ENDED");
  if (S.frozen) badges.push(node("span", "badge ended", "PAUSED"));
  const he = f && f.H !== null ? ` · H ${f.H.toFixed(3)} · E ${f.E.toFixed(3)}` : "";
  setStatus(f ? ` step ${f.step} · t ${f.t.toFixed(1)} s · ${f.robots.length} robots · `
                + `${f.humans.length} humans${he}` : "", badges);
  if (!f) return;
  // the legend and the events change rarely: rebuild them only then (a layout per frame
  // costs more than the canvas)
  const now = new Set(f.robots.map((r) => r.id));
  for (const r of f.robots) S.robotsSeen.set(r.id, r.c);
  const ids = [...S.robotsSeen.keys()].sort((a, b) => a - b);
  const legendKey = ids.map((id) => (now.has(id) ? id : -1 - id)).join(",");
  if (legendKey !== S.legendKey) {
    S.legendKey = legendKey;
    $("robots").replaceChildren(...ids.map((id) => {
      const row = node("div", now.has(id) ? "" : "gone"), sw = node("span", "sw");
      sw.style.background = String(S.robotsSeen.get(id));
      row.append(sw, `robot ${id}`);
      return row;
    }));
  }
  const shown = S.events.filter((e) => live || e.step <= f.step).slice(-40).reverse();
  const eventsKey = `${S.events.length}:${shown.length}`;
  if (eventsKey === S.eventsKey) return;
  S.eventsKey = eventsKey;
  const text = { join: "joined", leave: "left", contact: "contact with", intrusion: "inside D_s of" };
  $("events").replaceChildren(...(shown.length ? shown.map((e) =>
    node("div", "", `t ${Number(e.t).toFixed(1)} s: robot ${e.robot} ${text[e.kind] ?? e.kind} ${e.what}`))
    : ["none yet"]));
}

function showFrame(f) {
  if (S.frame && f.step < S.frame.step) S.trails.clear(); // a seek back
  for (const r of f.robots) {
    const tr = S.trails.get(r.id) || [];
    if (!tr.length || tr[tr.length - 1][0] !== r.x || tr[tr.length - 1][1] !== r.y) tr.push([r.x, r.y]);
    if (tr.length > TRAIL) tr.shift();
    S.trails.set(r.id, tr);
  }
  S.frame = f;
  if (S.info.mode === "replay") $("scrub").value = f.step;
  draw();
  updatePanel();
}

// -- data loops ------------------------------------------------------------------------------

async function seriesLoop() {
  for (;;) {
    try {
      const s = await getJSON(`/api/series?points=${S.points.length}&events=${S.events.length}`);
      S.points.push(...s.points); S.events.push(...s.events);
      if (s.complete) { drawChart(); return; }
    } catch (e) { /* retry */ }
    await sleep(1000);
  }
}

async function liveLoop() {
  let seq = 0;
  for (;;) {
    if (S.frozen) { await sleep(100); continue; }
    try {
      const r = await getJSON(`/api/frame?after=${seq}&wait=2`);
      if (r && !S.frozen) {
        seq = r.seq;
        if ((r.frame.epoch ?? 0) !== S.epoch) { // a new run on the same key space
          S.epoch = r.frame.epoch ?? 0;
          S.points = []; S.events = []; S.trails.clear(); S.robotsSeen.clear(); S.frame = null;
          S.mapVersion = -1;
        }
        if ((r.frame.map_version ?? 0) !== S.mapVersion) await loadMap();
        showFrame(r.frame);
      } else if (!S.frame) setStatus(" waiting for the run…", [node("span", "badge live", "LIVE")]);
    } catch (e) {
      setStatus(" the view server stopped", [node("span", "badge ended", "VIEWER GONE")]);
      await sleep(1000);
    }
  }
}

async function fetchStep(step) {
  S.fetching = true;
  try {
    const r = await getJSON(`/api/frame?step=${step}`);
    if (r) showFrame(r.frame);
  } finally { S.fetching = false; }
}

function replayTick(now) {
  const dt = Math.min((now - S.lastTick) / 1000, 0.5);
  S.lastTick = now;
  if (S.playing && !S.frozen) {
    S.clock = Math.min(S.clock + (dt * S.speed) / S.info.dt, S.info.last);
    if (S.clock >= S.info.last) setPlaying(false);
  }
  const want = S.pendingSeek ?? Math.floor(S.clock);
  if (!S.fetching && (!S.frame || want !== S.frame.step)) {
    S.pendingSeek = null;
    fetchStep(want).catch(() => setStatus("the view server stopped"));
  }
  requestAnimationFrame(replayTick);
}

function setPlaying(p) {
  S.playing = p;
  $("play").textContent = p ? "pause" : "play";
  if (p && S.info.mode === "replay" && S.clock >= S.info.last) S.clock = S.info.first;
  if (S.info.mode === "live") { S.frozen = !p; updatePanel(); }
}

function seek(step) {
  S.clock = Math.max(S.info.first, Math.min(step, S.info.last));
  S.pendingSeek = Math.floor(S.clock);
}

// A replayed run without plans.csv / predictions.csv (run without --record-plans) has nothing
// for those boxes to draw: they are turned off and greyed, and a note says why.
function markNotRecorded() {
  const missing = [["t-plans", "plans", S.info.has_plans], ["t-preds", "predictions", S.info.has_predictions]]
    .filter(([, , has]) => has === false);
  for (const [id] of missing) {
    const box = $(id);
    box.checked = false; box.disabled = true;
    box.parentElement.classList.add("off");
    box.parentElement.title = "not recorded in this run";
  }
  const note = $("not-recorded");
  if (missing.length) {
    note.textContent = `${missing.map(([, what]) => what).join(" and ")} not recorded in this run `
      + "(run it with --record-plans to see them)";
    note.hidden = false;
  }
}

function setupControls() {
  const replay = S.info.mode === "replay";
  $("scrub").style.display = replay ? "" : "none";
  $("speed").parentElement.style.display = replay ? "" : "none";
  $("play").onclick = () => setPlaying(!S.playing);
  $("speed").onchange = (e) => { S.speed = parseFloat(e.target.value); };
  if (replay) {
    $("scrub").min = S.info.first; $("scrub").max = S.info.last;
    $("scrub").oninput = (e) => { setPlaying(false); seek(parseInt(e.target.value, 10)); };
  }
  for (const el of document.querySelectorAll("fieldset input[type=checkbox]")) {
    el.onchange = () => draw();
  }
  markNotRecorded();
  window.addEventListener("resize", () => draw());
  window.addEventListener("keydown", (e) => {
    if (e.target.tagName === "SELECT") return;
    if (e.key === " ") { setPlaying(!S.playing); e.preventDefault(); }
    if (replay && (e.key === "ArrowRight" || e.key === "ArrowLeft")) {
      setPlaying(false); seek((S.frame ? S.frame.step : 0) + (e.key === "ArrowRight" ? 1 : -1));
    }
  });
}

// What tests (and curious users, from the console) can ask the page.
window.hmpccView = {
  shown: () => S.shown,
  frame: () => S.frame,
  info: () => S.info,
  draws: () => S.draws,
  freeze: () => { S.frozen = true; S.playing = false; return S.shown; },
  seek: async (step) => {
    setPlaying(false);
    seek(step);
    const target = Math.floor(S.clock);
    for (let i = 0; i < 400; i++) {
      if (S.shown && S.shown.step === target && S.pendingSeek === null && !S.fetching) break;
      await sleep(25);
    }
    return S.shown;
  },
};

async function boot() {
  for (;;) {
    try { S.info = await getJSON("/api/info"); break; } catch (e) { await sleep(500); }
  }
  $("title").textContent = S.info.title || `HMPCC · run ${S.info.run_id}`;
  setupControls();
  await loadMap();
  if (S.info.mode === "live") {
    if (S.map.title) $("title").textContent = S.map.title;
    liveLoop();
  } else {
    S.clock = S.info.first;
    S.lastTick = performance.now();
    requestAnimationFrame(replayTick);
  }
  seriesLoop();
}

boot();
