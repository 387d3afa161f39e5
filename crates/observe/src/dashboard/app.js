// The dashboard's page: polls the JSON endpoints of `blindswitch dashboard` and draws with
// the canvas API. No library, so the binary serves the whole page with nothing from outside.
"use strict";

const $ = (id) => document.getElementById(id);
const MODALITIES = ["whole tactile", "thumb tactile", "joints", "torques"];
const FINGERS = ["index", "middle", "ring", "thumb"];
const COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f"];

async function get(url) {
  const r = await fetch(url, { cache: "no-store" });
  const body = await r.json();
  if (!r.ok) throw new Error(body.error || `${url}: ${r.status}`);
  return body;
}

function showError(e) {
  const el = $("error");
  if (e) { el.textContent = String(e.message || e); el.hidden = false; } else { el.hidden = true; }
}

function fmt(v, digits) { return v === null || v === undefined ? "-" : Number(v).toFixed(digits); }
function rate(n, of) { return of ? `${(100 * n / of).toFixed(1)}% (${n}/${of})` : "-"; }
function cell(tr, text, cls) { const td = tr.insertCell(); td.textContent = text; if (cls) td.className = cls; return td; }

// A line plot with a title-less frame, axis labels with units, tick labels and a legend.
function linePlot(canvas, series, opts) {
  const ctx = canvas.getContext("2d");
  const W = canvas.width, H = canvas.height;
  const m = { l: 52, r: 120, t: 10, b: 38 };
  ctx.clearRect(0, 0, W, H);
  ctx.font = "12px 'DejaVu Sans', sans-serif";
  let xs = [], ys = [];
  for (const s of series) { xs = xs.concat(s.x); ys = ys.concat(s.y); }
  let [x0, x1] = opts.x || [Math.min(...xs), Math.max(...xs)];
  let [y0, y1] = opts.y || [Math.min(...ys), Math.max(...ys)];
  if (!isFinite(x0) || !isFinite(x1)) { x0 = 0; x1 = 1; }
  if (!isFinite(y0) || !isFinite(y1)) { y0 = 0; y1 = 1; }
  if (x1 === x0) x1 = x0 + 1;
  if (y1 === y0) { y0 -= 0.5; y1 += 0.5; }
  const px = (x) => m.l + (x - x0) / (x1 - x0) * (W - m.l - m.r);
  const py = (y) => H - m.b - (y - y0) / (y1 - y0) * (H - m.t - m.b);
  ctx.strokeStyle = "#999"; ctx.fillStyle = "#333"; ctx.lineWidth = 1;
  ctx.strokeRect(m.l, m.t, W - m.l - m.r, H - m.t - m.b);
  ctx.textAlign = "center"; ctx.textBaseline = "top";
  for (let i = 0; i <= 5; i++) {
    const x = x0 + (x1 - x0) * i / 5;
    ctx.fillText(x.toFixed(Math.abs(x1 - x0) < 5 ? 1 : 0), px(x), H - m.b + 4);
  }
  ctx.fillText(opts.xlabel, m.l + (W - m.l - m.r) / 2, H - 16);
  ctx.textAlign = "right"; ctx.textBaseline = "middle";
  for (let i = 0; i <= 4; i++) {
    const y = y0 + (y1 - y0) * i / 4;
    ctx.fillText(y.toFixed(Math.abs(y1 - y0) < 5 ? 2 : 0), m.l - 4, py(y));
  }
  ctx.save(); ctx.translate(12, m.t + (H - m.t - m.b) / 2); ctx.rotate(-Math.PI / 2);
  ctx.textAlign = "center"; ctx.fillText(opts.ylabel, 0, 0); ctx.restore();
  for (const band of opts.bands || []) {
    ctx.fillStyle = band.colour;
    ctx.fillRect(px(Math.max(band.from, x0)), m.t, px(Math.min(band.to, x1)) - px(Math.max(band.from, x0)), H - m.t - m.b);
  }
  series.forEach((s, k) => {
    ctx.strokeStyle = s.colour || COLOURS[k % COLOURS.length]; ctx.lineWidth = 1.5; ctx.beginPath();
    s.x.forEach((x, i) => { const X = px(x), Y = py(s.y[i]); if (i) ctx.lineTo(X, Y); else ctx.moveTo(X, Y); });
    ctx.stroke();
    ctx.fillStyle = ctx.strokeStyle; ctx.fillRect(W - m.r + 10, m.t + 6 + 16 * k, 14, 3);
    ctx.fillStyle = "#333"; ctx.textAlign = "left"; ctx.fillText(s.name, W - m.r + 28, m.t + 8 + 16 * k);
  });
  // For a test (and a person's devtools): this canvas holds a plot of data.
  canvas.dataset.drawn = series.some((s) => s.x.length) ? "1" : "0";
}

// Selected joints of a hand-state history: the three base joints that slide the bottle and the
// thumb's abduction and flexion, the ones that tell the sub-tasks apart.
function jointSeries(t, rad) {
  const picks = [[0, "index j0"], [4, "middle j0"], [8, "ring j0"], [12, "thumb j0"], [13, "thumb j1"], [15, "thumb j3"]];
  return picks.map(([j, name], k) => ({ name, x: t, y: rad.map((q) => q[j]), colour: COLOURS[k] }));
}

function heat(x) {
  x = Math.max(0, Math.min(1, x || 0));
  const c = (v) => Math.round(Math.max(0, Math.min(1, v)) * 255);
  return `rgb(${c(3 * x)},${c(3 * x - 1)},${c(3 * x - 2)})`;
}

function drawSkin(canvas, skin) {
  const ctx = canvas.getContext("2d");
  const legend = 24, s = Math.floor(Math.min(canvas.width / skin.width, (canvas.height - legend) / skin.height));
  ctx.fillStyle = "#141830"; ctx.fillRect(0, 0, canvas.width, canvas.height);
  for (const p of skin.patches) {
    for (let k = 0; k < p.cols * p.rows; k++) {
      const v = skin.values.length ? skin.values[p.first + k] / skin.full_scale : 0;
      ctx.fillStyle = heat(v);
      ctx.fillRect((p.x + k % p.cols) * s, (p.y + Math.floor(k / p.cols)) * s, s - 1, s - 1);
    }
  }
  ctx.font = "11px 'DejaVu Sans', sans-serif"; ctx.fillStyle = "#cfd6ff"; ctx.textBaseline = "top";
  FINGERS.forEach((f, i) => ctx.fillText(f, i * 7 * s, 21.2 * s - 12));
  ctx.fillText("palm", 0, skin.height * s - 14);
  const y = skin.height * s + 6, w = 160;
  for (let i = 0; i < w; i++) { ctx.fillStyle = heat(i / w); ctx.fillRect(8 + i, y, 1, 10); }
  ctx.fillStyle = "#cfd6ff";
  ctx.fillText(`0 .. ${skin.full_scale} counts above baseline (z)`, 8 + w + 8, y);
}

function drawAttention(canvas, weights) {
  const ctx = canvas.getContext("2d"), W = canvas.width, H = canvas.height, l = 110;
  ctx.clearRect(0, 0, W, H);
  ctx.font = "12px 'DejaVu Sans', sans-serif"; ctx.textBaseline = "middle";
  MODALITIES.forEach((name, k) => {
    const y = 16 + k * 40, v = weights ? weights[k] : 0;
    ctx.fillStyle = "#333"; ctx.textAlign = "right"; ctx.fillText(name, l - 8, y + 12);
    ctx.fillStyle = "#e3e6eb"; ctx.fillRect(l, y, W - l - 50, 24);
    ctx.fillStyle = COLOURS[k]; ctx.fillRect(l, y, (W - l - 50) * v, 24);
    ctx.fillStyle = "#333"; ctx.textAlign = "left"; ctx.fillText(weights ? v.toFixed(3) : "-", W - 44, y + 12);
  });
  ctx.textAlign = "center"; ctx.fillText("attention weight (0 .. 1, the four sum to 1)", l + (W - l - 50) / 2, H - 10);
}

// Where the operator puts the bottle: the base seen from above, the index finger at 0 mm, the
// ruler in millimetres, the asked marker and the bottle on it.
function drawMarker(canvas, placement) {
  const g = canvas.getContext("2d");
  g.clearRect(0, 0, canvas.width, canvas.height);
  if (!placement) return;
  const span = Math.max(100, Math.ceil((placement.marker_mm + 20) / 10) * 10);
  const x0 = 40, x1 = canvas.width - 20, y = 55;
  const at = mm => x0 + (x1 - x0) * mm / span;
  g.strokeStyle = "#1b1f24"; g.fillStyle = "#1b1f24"; g.font = "11px DejaVu Sans, sans-serif";
  g.beginPath(); g.moveTo(x0, y); g.lineTo(x1, y); g.stroke();
  for (let mm = 0; mm <= span; mm += 10) {
    g.beginPath(); g.moveTo(at(mm), y); g.lineTo(at(mm), y + (mm % 50 ? 5 : 9)); g.stroke();
    if (mm % 20 === 0) g.fillText(`${mm}`, at(mm) - 6, y + 22);
  }
  g.fillText("index finger", 2, y - 30);
  g.fillRect(at(0) - 2, y - 26, 4, 26);
  const x = at(placement.marker_mm);
  g.fillStyle = "rgba(58, 123, 213, 0.35)";
  g.beginPath(); g.arc(x, y - 16, 14, 0, 2 * Math.PI); g.fill();
  g.fillStyle = "#b3261e";
  g.beginPath(); g.moveTo(x, y); g.lineTo(x - 6, y - 10); g.lineTo(x + 6, y - 10); g.closePath(); g.fill();
  g.fillText(`${placement.marker} ${placement.marker_mm.toFixed(1)} mm: ${placement.object}`, Math.min(x + 18, x1 - 170), y - 30);
}

function showOperator(op) {
  const active = op.subject !== "" || op.finished + op.aborted > 0;
  $("operator-card").hidden = !active;
  if (!active) return;
  const p = op.placement;
  const progress = p && p.of ? `demonstration ${p.number} of ${p.of}` : op.subject;
  $("operator-progress").textContent = `${progress}; ${op.finished} finished, ${op.aborted} aborted while watched`;
  $("operator-question").textContent = op.question || "waiting for the next question";
  $("operator-answered").textContent = op.answered ? `last: ${op.answered}` : "";
  drawMarker($("operator-marker"), op.question ? p : null);
  $("operator-buttons").hidden = !op.buttons;
}

async function judge(verdict) {
  const r = await fetch("/api/judge", { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify({ verdict }) });
  const body = await r.json();
  if (!r.ok) throw new Error(body.error);
  $("operator-answered").textContent = `${body.subject}: ${body.message}`;
}

document.addEventListener("click", e => {
  const v = e.target.dataset && e.target.dataset.verdict;
  if (v) judge(v).catch(showError);
});
document.addEventListener("keydown", e => {
  const keys = { p: "placed", o: "opened", n: "not-opened", a: "abort" };
  if (!$("operator-buttons").hidden && keys[e.key] && !e.target.closest("input, select, textarea")) judge(keys[e.key]).catch(showError);
});

async function refreshLive() {
  const live = await get("/api/live");
  showOperator(live.operator);
  const t = live.trial;
  $("trial-id").textContent = t ? t.id : "-";
  $("trial-object").textContent = live.object || "-";
  $("trial-offset").textContent = `${fmt(live.slide_offset_mm, 1)} mm`;
  $("trial-phase").textContent = t ? (t.outcome ? `${t.phase}: ${t.outcome}` : t.phase) + (live.subtask ? ` (${live.subtask})` : "") : (live.subtask || "-");
  $("trial-lid").textContent = `${fmt(live.lid_angle_deg, 0)} deg${live.opened ? ", open" : ""}`;
  $("trial-model").textContent = live.model_id || "-";
  const time = t && t.time_s !== null ? t.time_s : null;
  $("trial-time").textContent = time === null ? "-" : `${time.toFixed(1)} s of ${live.limit_s} s`;
  $("trial-bar").style.width = time === null ? "0" : `${Math.min(100, 100 * time / live.limit_s)}%`;
  const j = live.joints;
  linePlot($("joints"), jointSeries(j.t_s, j.rad), { xlabel: "time before now (s)", ylabel: "joint angle (rad)", x: [-30, 0] });
  drawSkin($("skin"), live.skin);
  drawAttention($("attention"), live.attention);
}

async function refreshTable() {
  const t = await get("/api/table");
  const body = $("table1").tBodies[0];
  body.innerHTML = "";
  for (const r of t.rows) {
    const tr = body.insertRow();
    tr.dataset.variant = r.variant;
    cell(tr, r.variant); cell(tr, r.model_name);
    const counts = [];
    for (const c of [r.trained, r.untrained]) {
      cell(tr, rate(c.complete, c.trials), "num");
      cell(tr, rate(c.opened, c.trials), "num");
      counts.push(`${c.complete}/${c.trials}`, `${c.opened}/${c.trials}`);
    }
    // The row's counts in one attribute, for a test and for copying: t complete, t opened,
    // u complete, u opened.
    tr.dataset.counts = JSON.stringify(counts);
    const p = r.paper ? r.paper.map(([n, of]) => (100 * n / of).toFixed(1)) : null;
    cell(tr, p ? `${p[0]}/${p[1]}, ${p[2]}/${p[3]}` : "-");
  }
  $("table-note").textContent = `${t.stored} trials stored`;
}

async function refreshHealth() {
  const h = await get("/api/health");
  $("rig").textContent = `rig ${h.rig}`;
  const body = $("health").tBodies[0];
  body.innerHTML = "";
  for (const s of h.services) {
    const tr = body.insertRow(), c = s.counters || {};
    cell(tr, s.service);
    for (const k of ["received", "published", "malformed", "overflow"]) cell(tr, c[k] === undefined ? "-" : c[k], "num");
  }
}

async function showTrials() {
  const form = new FormData($("filters"));
  const q = new URLSearchParams([...form].filter(([, v]) => v));
  const rows = await get(`/api/trials?${q}`);
  const body = $("trials").tBodies[0];
  body.innerHTML = "";
  for (const r of rows) {
    const tr = body.insertRow();
    const a = document.createElement("a");
    a.href = `#/trial/${encodeURIComponent(r.trial_id)}`; a.textContent = r.trial_id;
    tr.insertCell().appendChild(a);
    cell(tr, r.variant); cell(tr, r.object); cell(tr, r.object_set);
    cell(tr, (r.position_m * 1000).toFixed(1), "num"); cell(tr, r.repetition, "num");
    cell(tr, r.outcome, r.outcome); cell(tr, fmt(r.opened_s, 1), "num"); cell(tr, fmt(r.rest_s, 1), "num");
    cell(tr, r.reason);
  }
  $("trials-count").textContent = `${rows.length} trials`;
}

async function showTrial(id) {
  const { record: r, series: s } = await get(`/api/trial/${encodeURIComponent(id)}`);
  $("one-title").textContent = `Trial ${r.trial_id}`;
  const facts = $("one-facts");
  facts.innerHTML = "";
  const add = (k, v) => { const dt = document.createElement("dt"), dd = document.createElement("dd"); dt.textContent = k; dd.textContent = v; facts.append(dt, dd); };
  add("model", r.model_id); add("bottle", `${r.object} (${r.object_set})`); add("position", `${(r.position_m * 1000).toFixed(1)} mm, repetition ${r.repetition}`);
  add("outcome", r.outcome); add("reason", r.reason); add("opened / at rest", `${fmt(r.opened_s, 1)} s / ${fmt(r.rest_s, 1)} s`);
  add("duration", `${fmt(r.duration_s, 1)} s`); add("finished", r.finished_at); add("seed", r.seed);
  $("one-mcap").href = `/api/trial/${encodeURIComponent(r.trial_id)}/recording.mcap`;
  if (s.error) { showError(`recording: ${s.error}`); return; }
  const bands = r.opened_s !== null ? [{ from: r.opened_s, to: 1e9, colour: "rgba(148,103,189,0.12)" }] : [];
  linePlot($("one-joints"), jointSeries(s.joints.t_s, s.joints.rad), { xlabel: "trial time (s); shaded: after the cap opened", ylabel: "joint angle (rad)", bands });
  linePlot($("one-lid"), [{ name: "lid", x: s.lid.t_s, y: s.lid.deg }], { xlabel: "trial time (s)", ylabel: "lid angle (deg)", bands });
  linePlot($("one-attention"), MODALITIES.map((name, k) => ({ name, x: s.attention.t_s, y: s.attention.weights.map((w) => w[k]) })), { xlabel: "trial time (s)", ylabel: "attention weight", y: [0, 1], bands });
}

let timers = [];
function every(ms, f) {
  const run = () => f().then(() => showError(null), showError);
  run(); timers.push(setInterval(run, ms));
}

function route() {
  timers.forEach(clearInterval); timers = [];
  const hash = location.hash || "#/";
  for (const v of ["live", "trials", "trial"]) $(`view-${v}`).hidden = true;
  $("nav-live").classList.toggle("active", hash === "#/");
  $("nav-trials").classList.toggle("active", hash.startsWith("#/trial"));
  if (hash.startsWith("#/trial/")) {
    $("view-trial").hidden = false;
    showTrial(decodeURIComponent(hash.slice("#/trial/".length))).then(() => showError(null), showError);
  } else if (hash === "#/trials") {
    $("view-trials").hidden = false;
    showTrials().then(() => showError(null), showError);
  } else {
    $("view-live").hidden = false;
    every(250, refreshLive); every(2000, refreshTable); every(2000, refreshHealth);
  }
}

$("filters").addEventListener("submit", (e) => { e.preventDefault(); showTrials().then(() => showError(null), showError); });
window.addEventListener("hashchange", route);
route();
