// navstack view: the page's side. Events come on /ws (src/view_cmd.rs, `Event`): first a batch of
// everything so far (JSON arrays), then one event a message. The map is drawn on a canvas (ellipses and
// rays are not a chart's); the errors over time are a uPlot chart.
"use strict";

const COLORS = {
  beacon: "#ff8c00",
  auv: "#3380ff",
  estimate: "#1ad94d",
  ping: "#ffe533",
  path: "rgba(255, 140, 0, 0.75)",
  track: "rgba(51, 128, 255, 0.55)",
  estimateTrack: "rgba(26, 217, 77, 0.6)",
};
// How long a ping's rays stay drawn (mission seconds).
const PING_SHOWN_S = 3;
const SERIES_COLORS = ["#3380ff", "#ff5c8a", "#b38cff", "#4dd0e1", "#ffb74d", "#aed581"];

const state = {
  mission: "",
  t: 0,
  truths: new Map(),      // node -> {x, y}
  tracks: new Map(),      // auv -> {truth: [{x, y}], estimate: [{x, y}]}
  estimates: new Map(),   // auv -> {x, y, cov, n}
  beaconPath: [],         // [{x, y}]
  pings: [],              // [{t, x, y}] (recent)
  pingCount: 0,
  receptions: 0,
  errors: new Map(),      // auv -> {t: [], trueM: [], sigmaM: []}
  latestError: new Map(), // auv -> {trueM, sigmaM}
  bounds: null,
  missed: 0,
  stopped: null,
};

function grow(x, y) {
  const b = state.bounds;
  if (!b) {
    state.bounds = { minX: x, maxX: x, minY: y, maxY: y };
  } else {
    b.minX = Math.min(b.minX, x); b.maxX = Math.max(b.maxX, x);
    b.minY = Math.min(b.minY, y); b.maxY = Math.max(b.maxY, y);
  }
}

function track(auv) {
  let t = state.tracks.get(auv);
  if (!t) {
    t = { truth: [], estimate: [] };
    state.tracks.set(auv, t);
  }
  return t;
}

function apply(e) {
  if (typeof e.t === "number" && e.t > state.t) state.t = e.t;
  switch (e.k) {
    case "hello":
      state.mission = e.mission;
      break;
    case "truth":
      state.truths.set(e.node, { x: e.x, y: e.y });
      grow(e.x, e.y);
      if (e.node !== "beacon") track(e.node).truth.push({ x: e.x, y: e.y });
      if (e.node === "beacon") {
        const last = state.beaconPath[state.beaconPath.length - 1];
        if (!last || last.x !== e.x || last.y !== e.y) state.beaconPath.push({ x: e.x, y: e.y });
      }
      break;
    case "estimate": {
      const prev = state.estimates.get(e.auv);
      state.estimates.set(e.auv, { x: e.x, y: e.y, cov: e.cov, n: (prev ? prev.n : 0) + 1 });
      grow(e.x, e.y);
      track(e.auv).estimate.push({ x: e.x, y: e.y });
      break;
    }
    case "ping":
      state.pingCount += 1;
      state.pings.push({ t: e.t, x: e.x, y: e.y });
      break;
    case "reception":
      state.receptions += 1;
      break;
    case "error": {
      let s = state.errors.get(e.auv);
      if (!s) {
        s = { t: [], trueM: [], sigmaM: [] };
        state.errors.set(e.auv, s);
        chartDirty = true;
      }
      s.t.push(e.t); s.trueM.push(e.true_m); s.sigmaM.push(e.sigma_m);
      state.latestError.set(e.auv, { t: e.t, trueM: e.true_m, sigmaM: e.sigma_m });
      break;
    }
    case "stop":
      state.stopped = e;
      break;
    case "missed":
      state.missed += e.n;
      break;
  }
}

// The 1-sigma ellipse of covariance [xx, xy, yy]: semi-axes and the major axis's angle.
function ellipse(cov) {
  const [xx, xy, yy] = cov;
  const mean = (xx + yy) / 2;
  const spread = Math.sqrt(((xx - yy) / 2) ** 2 + xy * xy);
  return {
    major: Math.sqrt(Math.max(mean + spread, 0)),
    minor: Math.sqrt(Math.max(mean - spread, 0)),
    angle: 0.5 * Math.atan2(2 * xy, xx - yy),
  };
}

const canvas = document.getElementById("map");
const ctx = canvas.getContext("2d");

function drawMap() {
  // Draw at the size the canvas is shown at (one canvas pixel a CSS pixel).
  const r = canvas.getBoundingClientRect();
  if (r.width >= 1 && (canvas.width !== Math.round(r.width) || canvas.height !== Math.round(r.height))) {
    canvas.width = Math.round(r.width);
    canvas.height = Math.round(r.height);
  }
  const w = canvas.width, h = canvas.height;
  ctx.fillStyle = "#0e2539";
  ctx.fillRect(0, 0, w, h);
  const b = state.bounds;
  if (!b) return;
  const pad = 40;
  const spanX = Math.max(b.maxX - b.minX, 50), spanY = Math.max(b.maxY - b.minY, 50);
  const scale = Math.min((w - 2 * pad) / spanX, (h - 2 * pad) / spanY);
  const cx = (b.minX + b.maxX) / 2, cy = (b.minY + b.maxY) / 2;
  const X = (x) => w / 2 + (x - cx) * scale;
  const Y = (y) => h / 2 - (y - cy) * scale; // north up

  // A 100 m grid.
  ctx.strokeStyle = "#1b3a55";
  ctx.lineWidth = 1;
  ctx.beginPath();
  for (let gx = Math.floor((cx - w / 2 / scale) / 100) * 100; gx < cx + w / 2 / scale; gx += 100) {
    ctx.moveTo(X(gx), 0); ctx.lineTo(X(gx), h);
  }
  for (let gy = Math.floor((cy - h / 2 / scale) / 100) * 100; gy < cy + h / 2 / scale; gy += 100) {
    ctx.moveTo(0, Y(gy)); ctx.lineTo(w, Y(gy));
  }
  ctx.stroke();

  const polyline = (points, color, width) => {
    if (points.length < 2) return;
    ctx.strokeStyle = color;
    ctx.lineWidth = width;
    ctx.beginPath();
    points.forEach((p, i) => (i ? ctx.lineTo(X(p.x), Y(p.y)) : ctx.moveTo(X(p.x), Y(p.y))));
    ctx.stroke();
  };
  // The AUVs' true and estimated tracks, then the beacon's path.
  for (const [, t] of state.tracks) {
    polyline(t.truth, COLORS.track, 1.5);
    polyline(t.estimate, COLORS.estimateTrack, 1);
  }
  polyline(state.beaconPath, COLORS.path, 2);

  // Pings of the last seconds: rays from where the beacon sent each to every AUV now.
  state.pings = state.pings.filter((p) => state.t - p.t <= PING_SHOWN_S);
  ctx.strokeStyle = COLORS.ping;
  ctx.lineWidth = 1.5;
  for (const p of state.pings) {
    ctx.globalAlpha = 1 - (state.t - p.t) / (PING_SHOWN_S + 1);
    ctx.beginPath();
    for (const [node, q] of state.truths) {
      if (node === "beacon") continue;
      ctx.moveTo(X(p.x), Y(p.y)); ctx.lineTo(X(q.x), Y(q.y));
    }
    ctx.stroke();
  }
  ctx.globalAlpha = 1;

  // The vehicles, labelled.
  ctx.font = "13px system-ui, sans-serif";
  for (const [node, p] of state.truths) {
    const beacon = node === "beacon";
    ctx.fillStyle = beacon ? COLORS.beacon : COLORS.auv;
    ctx.beginPath();
    ctx.arc(X(p.x), Y(p.y), beacon ? 8 : 7, 0, 2 * Math.PI);
    ctx.fill();
    ctx.fillStyle = "#e8eef4";
    ctx.fillText(node, X(p.x) + 10, Y(p.y) - 10);
  }
  // Estimates and their 1-sigma ellipses (at least 3 px, to stay visible).
  for (const [, e] of state.estimates) {
    const el = ellipse(e.cov);
    ctx.strokeStyle = COLORS.estimate;
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.ellipse(X(e.x), Y(e.y), Math.max(el.major * scale, 3), Math.max(el.minor * scale, 3), -el.angle, 0, 2 * Math.PI);
    ctx.stroke();
    ctx.fillStyle = COLORS.estimate;
    ctx.beginPath();
    ctx.arc(X(e.x), Y(e.y), 3, 0, 2 * Math.PI);
    ctx.fill();
  }

  canvas.dataset.vehicles = String(state.truths.size);
  canvas.dataset.estimates = String(state.estimates.size);
  canvas.dataset.rect = [r.left, r.top, r.width, r.height].map(Math.round).join(",");
}

let chart = null;
let chartDirty = true;

function chartData() {
  // One x axis: the union of the AUVs' error times (they are the step times, shared in practice).
  const auvs = [...state.errors.keys()].sort();
  const times = [...new Set(auvs.flatMap((a) => state.errors.get(a).t))].sort((a, b) => a - b);
  const index = new Map(times.map((t, i) => [t, i]));
  const data = [times];
  for (const a of auvs) {
    const s = state.errors.get(a);
    const trueM = new Array(times.length).fill(null), sigmaM = new Array(times.length).fill(null);
    s.t.forEach((t, i) => { trueM[index.get(t)] = s.trueM[i]; sigmaM[index.get(t)] = s.sigmaM[i]; });
    data.push(trueM, sigmaM);
  }
  return { auvs, data };
}

function drawChart() {
  const { auvs, data } = chartData();
  if (!auvs.length) return;
  if (chartDirty || !chart) {
    if (chart) chart.destroy();
    const series = [{ label: "t (s)" }];
    auvs.forEach((a, i) => {
      const color = SERIES_COLORS[i % SERIES_COLORS.length];
      series.push({ label: `${a} true error (m)`, stroke: color, width: 1.5 });
      series.push({ label: `${a} EKF 1-σ (m)`, stroke: "#1ad94d", width: 2, dash: [6, 4] });
    });
    const el = document.getElementById("errors");
    chart = new uPlot({
      width: Math.max(el.clientWidth, 360),
      height: 300,
      scales: { x: { time: false } },
      axes: [
        { stroke: "#c8d4df", grid: { stroke: "#1b3a55" }, label: "mission time (s)" },
        { stroke: "#c8d4df", grid: { stroke: "#1b3a55" }, label: "error (m)" },
      ],
      series,
    }, data, el);
    chartDirty = false;
  } else {
    chart.setData(data);
  }
}

function drawTable() {
  const body = document.querySelector("#auvs tbody");
  const auvs = [...new Set([...state.estimates.keys(), ...state.latestError.keys()])].sort();
  body.replaceChildren(...auvs.map((a) => {
    const row = document.createElement("tr");
    row.dataset.auv = a;
    const err = state.latestError.get(a);
    if (err) row.dataset.t = String(err.t);
    const est = state.estimates.get(a);
    for (const text of [a, err ? err.trueM.toFixed(2) : "–", err ? err.sigmaM.toFixed(2) : "–", est ? est.n : 0]) {
      const cell = document.createElement("td");
      cell.textContent = String(text);
      row.appendChild(cell);
    }
    return row;
  }));
}

function drawHeader() {
  document.getElementById("mission").textContent = state.mission;
  const time = document.getElementById("time");
  time.textContent = state.t.toFixed(0);
  time.dataset.t = String(state.t);
  document.getElementById("pings").textContent = String(state.pingCount);
  document.getElementById("receptions").textContent = String(state.receptions);
  const status = document.getElementById("status");
  if (state.stopped) {
    status.dataset.state = "stopped";
    status.textContent = state.stopped.completed ? "completed" : `stopped: ${state.stopped.reason}`;
  } else if (status.dataset.state !== "disconnected") {
    status.dataset.state = "live";
    status.textContent = "live";
  }
  document.getElementById("missed").textContent =
    state.missed ? `${state.missed} event(s) missed (the page could not keep up)` : "";
}

let dirty = false;
function frame() {
  if (dirty) {
    dirty = false;
    drawHeader();
    drawMap();
    drawTable();
    drawChart();
  }
  requestAnimationFrame(frame);
}

function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  ws.onmessage = (m) => {
    const data = JSON.parse(m.data);
    if (Array.isArray(data)) data.forEach(apply); else apply(data);
    dirty = true;
  };
  ws.onclose = () => {
    const status = document.getElementById("status");
    if (!state.stopped) {
      status.dataset.state = "disconnected";
      status.textContent = "disconnected";
    }
  };
}

connect();
// requestAnimationFrame does not run in a hidden page: draw on a timer too.
setInterval(() => { if (dirty) { dirty = false; drawHeader(); drawMap(); drawTable(); drawChart(); } }, 250);
requestAnimationFrame(frame);
