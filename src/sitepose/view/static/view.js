// sitepose view: the page. Plain ES module, no dependencies: a WebSocket for pushed updates, a canvas-2D 3D
// panel (own perspective projection; points written straight into an ImageData buffer), a canvas time plot.
"use strict";

const $ = (s) => document.querySelector(s);
const S = {
  points: null, rgb: null, nPoints: 0, nTotal: 0,
  machines: new Map(),      // id -> {links_m, source, t}
  targets: new Map(),       // source -> [targets]
  distances: new Map(),     // source -> [distances]
  skeletons: new Map(),     // source:person -> {joints_m, bones}
  arms: new Map(),          // source:machine -> last arm msg
  history: new Map(),       // source:machine -> [{t_s, boom_abs_deg, ...}]
  workers: new Map(),       // source:person -> msg
  alerts: [], active: new Map(),
  site: {}, historyS: 300,
  cam: { az: -2.2, el: 0.5, dist: 40, target: [0, 0, 0], fitted: false, user: false },  // fitted to the content until moved
};
// exposed for tests and the load benchmark: counts and record-to-page latencies (epoch-clock records)
window.__view = { messages: 0, arm: 0, points: 0, latencies: [], draw_ms: [], decode_ms: [], errors: [], frames: 0 };

function fmt(v, nd) { return (v === null || v === undefined || Number.isNaN(v)) ? "—" : Number(v).toFixed(nd); }
function esc(s) { return String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" })[c]); }
function el(tag, attrs, text) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}

// ---------- socket ----------
let ws = null, pendingPoints = null;   // a "points" message is followed by its binary payload
function connect() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  ws = new WebSocket(`${proto}//${location.host}/ws${location.search}`);
  ws.onopen = () => { $("#conn").textContent = "live"; $("#conn").className = "badge on"; };
  ws.onclose = () => {
    $("#conn").textContent = "disconnected"; $("#conn").className = "badge off";
    setTimeout(connect, 1000);
  };
  ws.binaryType = "arraybuffer";
  ws.onmessage = (ev) => {
    if (typeof ev.data === "string") {
      const d = JSON.parse(ev.data);
      if (Array.isArray(d)) d.forEach(handle); else handle(d);
    }
    else if (pendingPoints) { onPoints(pendingPoints, ev.data); pendingPoints = null; }
  };
}
function send(op) { if (ws && ws.readyState === 1) ws.send(JSON.stringify({ op })); }
$("#btn-step").onclick = () => send("step");
$("#btn-pause").onclick = () => send("pause");
$("#btn-play").onclick = () => send("play");

function handle(m) {
  window.__view.messages++;
  switch (m.type) {
    case "hello": onHello(m); break;
    case "arm": onArm(m); break;
    case "scene": onScene(m); break;
    case "points": pendingPoints = m; break;
    case "skeleton": S.skeletons.set(`${m.source}:${m.person}`, m); dirty3d(); break;
    case "worker": onWorker(m); break;
    case "alert": onAlert(m); break;
    case "health": onHealth(m.sources); break;
    case "camera": onCamera(m); break;
    case "error": window.__view.errors.push(m.error); break;
    default: break;
  }
}

function onHello(m) {
  S.site = m.site || {}; S.historyS = m.history_s || 300;
  for (const h of m.history || []) S.history.set(`${h.source}:${h.machine}`, h.rows.slice());
  onHealth(m.sources || []);
  dirty3d(); dirtyPlot();
}

// ---------- arm ----------
const ARM_KEYS = [["swing_deg", 1], ["boom_abs_deg", 2], ["stick_abs_deg", 2], ["bucket_abs_deg", 2],
  ["stick_rel_deg", 2], ["bucket_rel_deg", 2], ["tip_height_m", 3], ["tip_std_m", 2], ["tip_depth_m", 3]];
// arm rows are written once per animation frame with the newest message of each machine (a burst of records
// costs one DOM update); every message still goes into the plot history
const armPending = new Map(), latPending = [];
let armFrame = false;
function onArm(m) {
  const key = `${m.source}:${m.machine}`;
  S.arms.set(key, m);
  armPending.set(key, m);
  if (!armFrame) { armFrame = true; requestAnimationFrame(flushArms); }
  if (m.boom_abs_deg !== undefined && m.t_s !== null) {
    if (!S.history.has(key)) S.history.set(key, []);
    const h = S.history.get(key);
    h.push({ t_s: m.t_s, boom_abs_deg: m.boom_abs_deg, stick_abs_deg: m.stick_abs_deg,
      bucket_abs_deg: m.bucket_abs_deg, tip_height_m: m.tip_height_m });
    while (h.length && m.t_s - h[0].t_s > S.historyS) h.shift();
    dirtyPlot();
  }
  window.__view.arm++;
  if (m.clock === "epoch" && typeof m.t_s === "number") {
    // record-to-page latency: when the DOM holds the value (next flush), and when that frame is painted
    const L = window.__view.latencies;
    const e = [m.source, null, null, m.t_s];
    L.push(e); if (L.length > 5000) L.shift();
    latPending.push(e);
  }
}
function flushArms() {
  armFrame = false;
  const now = Date.now() / 1000;
  for (const m of armPending.values()) writeArm(m);
  const done = latPending.splice(0);
  for (const e of done) e[1] = now - e[3];
  armPending.clear();
  requestAnimationFrame(() => { const t = Date.now() / 1000; for (const e of done) e[2] = t - e[3]; });
}
function writeArm(m) {
  const key = `${m.source}:${m.machine}`;
  let row = document.querySelector(`#arm tr[data-arm="${CSS.escape(key)}"]`);
  if (!row) {
    row = el("tr", { "data-arm": key });
    row.appendChild(el("td", {}, key));
    for (const [k] of ARM_KEYS) row.appendChild(el("td", { "data-k": k }));
    row.appendChild(el("td", { "data-k": "t_s" }));
    $("#arm tbody").appendChild(row);
  }
  for (const [k, nd] of ARM_KEYS) row.querySelector(`[data-k="${k}"]`).textContent = fmt(m[k], nd);
  row.querySelector('[data-k="t_s"]').textContent = m.reason ? m.reason : fmt(m.t_s, 2);
  row.title = m.reason || "";
}

// ---------- plot ----------
// the plot of the last minutes is redrawn at most 5 times a second (a 30 Hz stream would redraw it 30 times)
let plotDirty = false, plotLast = 0;
function dirtyPlot() {
  if (plotDirty) return;
  plotDirty = true;
  setTimeout(() => requestAnimationFrame(() => { plotLast = performance.now(); drawPlot(); }),
    Math.max(0, 200 - (performance.now() - plotLast)));
}
const SERIES = [["boom_abs_deg", "#4da3ff", "boom"], ["stick_abs_deg", "#ffb84d", "stick"],
  ["bucket_abs_deg", "#9be37b", "bucket"], ["tip_height_m", "#f279ff", "tip height (m, right)"]];
for (const [, c, n] of SERIES) { const s = el("span", {}, `— ${n}`); s.style.color = c; $("#legend").appendChild(s); }
function drawPlot() {
  plotDirty = false;
  const c = $("#plot"), g = c.getContext("2d"), W = c.width, H = c.height;
  g.clearRect(0, 0, W, H);
  const key = S.history.keys().next().value;
  if (key === undefined) return;
  const rows = S.history.get(key).filter((r) => r.t_s !== null);
  if (!rows.length) return;
  const t1 = rows[rows.length - 1].t_s, t0 = Math.max(rows[0].t_s, t1 - S.historyS);
  const L = 40, R = W - 40, T = 8, B = H - 18;
  let lo = Infinity, hi = -Infinity, zlo = Infinity, zhi = -Infinity;
  for (const r of rows) for (const [k] of SERIES) {
    const v = r[k]; if (v === null || v === undefined) continue;
    if (k === "tip_height_m") { zlo = Math.min(zlo, v); zhi = Math.max(zhi, v); } else { lo = Math.min(lo, v); hi = Math.max(hi, v); }
  }
  if (lo === Infinity) { lo = -90; hi = 90; } if (hi - lo < 1) { lo -= 1; hi += 1; }
  if (zlo === Infinity) { zlo = 0; zhi = 1; } if (zhi - zlo < 0.1) { zlo -= 0.1; zhi += 0.1; }
  const X = (t) => L + (R - L) * (t1 > t0 ? (t - t0) / (t1 - t0) : 1);
  g.strokeStyle = "#313743"; g.fillStyle = "#9aa3ad"; g.font = "10px sans-serif"; g.lineWidth = 1;
  for (let i = 0; i <= 4; i++) {
    const y = T + (B - T) * i / 4; g.beginPath(); g.moveTo(L, y); g.lineTo(R, y); g.stroke();
    g.fillText(fmt(hi - (hi - lo) * i / 4, 0), 2, y + 3); g.fillText(fmt(zhi - (zhi - zlo) * i / 4, 1), R + 4, y + 3);
  }
  g.fillText(`last ${fmt(t1 - t0, 0)} s`, L, H - 4);
  for (const [k, col] of SERIES) {
    const isZ = k === "tip_height_m", a = isZ ? zlo : lo, b = isZ ? zhi : hi;
    g.strokeStyle = col; g.lineWidth = 1.5; g.beginPath(); let pen = false;
    for (const r of rows) {
      if (r.t_s < t0) continue;
      const v = r[k]; if (v === null || v === undefined) { pen = false; continue; }
      const x = X(r.t_s), y = B - (B - T) * (v - a) / (b - a);
      if (pen) g.lineTo(x, y); else { g.moveTo(x, y); pen = true; }
    }
    g.stroke();
  }
}

// ---------- workers, alerts, health, camera ----------
function onWorker(m) {
  const key = `${m.source}:${m.person}`;
  let row = document.querySelector(`#workers tr[data-worker="${CSS.escape(key)}"]`);
  if (!row) {
    row = el("tr", { "data-worker": key });
    for (const k of ["id", "reba", "reba_risk", "reba_worst", "rula", "rula_action", "rula_worst", "t_s"]) row.appendChild(el("td", { "data-k": k }));
    $("#workers tbody").appendChild(row);
  }
  const set = (k, v, cls) => { const c = row.querySelector(`[data-k="${k}"]`); c.textContent = v; c.className = cls || ""; };
  const w = (x) => x && x.worst ? `${x.worst.part.replace("_", " ")} ${x.worst.score}/${x.worst.max}` : "—";
  set("id", m.person === null || m.person === undefined ? `${m.source}: ${m.status || ""}` : key);
  set("reba", m.reba ? m.reba.score : "—", m.reba ? `lvl${m.reba.action_level}` : "");
  set("reba_risk", m.reba ? m.reba.risk : (m.status || "—"));
  set("reba_worst", w(m.reba));
  set("rula", m.rula ? m.rula.score : "—", m.rula ? `lvl${Math.min(4, m.rula.action_level + 1)}` : "");
  set("rula_action", m.rula ? m.rula.risk : "—");
  set("rula_worst", w(m.rula));
  set("t_s", fmt(m.t_s, 2));
}

function alertKey(a) { return [a.source, a.machine, a.alert, a.worker, a.utility].join("|"); }
function onAlert(a) {
  const key = alertKey(a);
  if (a.event === "end") S.active.delete(key); else S.active.set(key, a);
  if (a.event === "continue") { const li = document.querySelector(`#alerts li[data-key="${CSS.escape(key)}"]`); if (li) { li.textContent = alertText(a); li.className = `sev-${a.severity}`; return; } }
  const li = el("li", { "data-key": a.event === "end" ? "" : key, class: `sev-${a.severity}` }, alertText(a));
  const ul = $("#alerts"); ul.insertBefore(li, ul.firstChild);
  while (ul.children.length > 100) ul.removeChild(ul.lastChild);
  $("#alert-count").textContent = `${S.active.size} active`;
  dirty3d();
}
function alertText(a) {
  const who = a.worker !== null && a.worker !== undefined ? ` worker ${a.worker}` : "";
  const what = a.utility ? ` ${a.utility}` : "";
  const part = a.part ? ` (${a.part}${a.joint ? "–" + a.joint : ""})` : "";
  return `${fmt(a.t_s, 2)} s  ${a.severity.toUpperCase()}  ${a.alert.replace("_", " ")} ${a.event}: machine ${a.machine}${who}${what}${part}, ${fmt(a.distance_m, 2)} m (threshold ${fmt(a.threshold_m, 2)} m)`;
}

function onHealth(list) {
  const tb = $("#health tbody"), now = Date.now() / 1000;
  for (const h of list) {
    let row = document.querySelector(`#health tr[data-source="${CSS.escape(h.name)}"]`);
    if (!row) {
      row = el("tr", { "data-source": h.name });
      for (const k of ["name", "kind", "age", "rate", "records", "failures", "reason", "process"]) row.appendChild(el("td", { "data-k": k }));
      row.querySelector('[data-k="reason"]').className = "reason";
      tb.appendChild(row);
    }
    const age = h.last_wall_s ? now - h.last_wall_s : null;
    const set = (k, v) => { row.querySelector(`[data-k="${k}"]`).textContent = v; };
    set("name", h.name); set("kind", h.kind || "?");
    set("age", age === null ? "never" : `${fmt(age, 1)} s ago`);
    row.querySelector('[data-k="age"]').className = age !== null && age > 5 ? "stale" : "";
    set("rate", `${fmt(h.rate_hz, 1)} /s`); set("records", h.records); set("failures", h.failures);
    set("reason", h.last_reason || ""); set("process", h.process || "");
  }
}

function onCamera(m) {
  const img = $("#camera");
  img.onload = () => { window.__view.frames++; };
  img.src = m.url + (location.search ? "&" + location.search.slice(1) : "");
  $("#cam-info").textContent = `${m.source}: ${m.file}`;
}

// ---------- 3D ----------
function onPoints(m, buf) {
  const t0 = performance.now();
  if (buf.byteLength !== m.n * 15) { window.__view.errors.push(`points: ${buf.byteLength} bytes for ${m.n} points`); return; }
  S.points = new Float32Array(buf, 0, 3 * m.n);
  const rgb = new Uint8Array(buf, 12 * m.n, 3 * m.n), packed = new Uint32Array(m.n);
  for (let i = 0; i < m.n; i++) packed[i] = 0xff000000 | (rgb[3 * i + 2] << 16) | (rgb[3 * i + 1] << 8) | rgb[3 * i];
  S.rgb = packed; S.nPoints = m.n; S.nTotal = m.n_total;
  $("#pts-info").textContent = `${m.source}: ${m.n} of ${m.n_total} points`;
  window.__view.points++;
  window.__view.decode_ms.push(performance.now() - t0);
  if (!S.cam.user) fit();
  dirty3d();
}
function onScene(m) {
  for (const [id, v] of S.machines) if (v.source === m.source) S.machines.delete(id);
  for (const mc of m.machines || []) S.machines.set(mc.id, { ...mc, source: m.source });
  if (m.targets) S.targets.set(m.source, m.targets);
  if (m.distances) S.distances.set(m.source, m.distances);
  const d = [];
  for (const [src, list] of S.distances) for (const x of list) {
    d.push(`${esc(src)} machine ${esc(x.excavator ?? "")} → target ${esc(x.target ?? "—")}: d1 ${fmt(x.d1_m, 2)} m, d2 ${fmt(x.d2_m, 2)} m, d3 ${fmt(x.d3_m, 2)} m`);
  }
  $("#dists").innerHTML = d.join("<br>");
  if (!S.cam.user) fit();
  dirty3d();
}

function bounds() {
  // 2nd to 98th percentile of every drawn thing's coordinates: a few far returns do not shrink the scene
  const xs = [[], [], []];
  const add = (p) => { for (let k = 0; k < 3; k++) xs[k].push(p[k]); };
  // the machines, targets and workers when there are any (the cloud's far returns are not the work), else the cloud
  for (const m of S.machines.values()) for (const p of m.links_m || []) add(p);
  for (const ts of S.targets.values()) for (const t of ts) if (t.centroid_m) add(t.centroid_m);
  for (const s of S.skeletons.values()) for (const p of s.joints_m) if (p) add(p);
  if (!xs[0].length && S.points) { const st = Math.max(1, Math.floor(S.nPoints / 4000)); for (let i = 0; i < S.nPoints; i += st) add([S.points[3 * i], S.points[3 * i + 1], S.points[3 * i + 2]]); }
  if (!xs[0].length) return null;
  const q = (a, f) => a[Math.min(a.length - 1, Math.floor(f * a.length))];
  xs.forEach((a) => a.sort((u, v) => u - v));
  return [xs.map((a) => q(a, 0.02)), xs.map((a) => q(a, 0.98))];
}
function fit() {
  const b = bounds(); if (!b) return;
  const [lo, hi] = b;
  S.cam.target = [0, 1, 2].map((k) => (lo[k] + hi[k]) / 2);
  S.cam.dist = Math.max(12, 1.4 * Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]));
  S.cam.fitted = true;
}

function viewBasis() {
  const { az, el: e } = S.cam;
  const fwd = [-Math.cos(e) * Math.cos(az), -Math.cos(e) * Math.sin(az), -Math.sin(e)];   // camera looks along fwd
  const right = [-Math.sin(az), Math.cos(az), 0];
  const up = [right[1] * fwd[2] - right[2] * fwd[1], right[2] * fwd[0] - right[0] * fwd[2], right[0] * fwd[1] - right[1] * fwd[0]];
  const eye = [0, 1, 2].map((k) => S.cam.target[k] - fwd[k] * S.cam.dist);
  return { fwd, right, up, eye };
}

let sceneDirty = false, imgCache = null;
function dirty3d() { if (!sceneDirty) { sceneDirty = true; requestAnimationFrame(draw3d); } }
function draw3d() {
  const t0 = performance.now();
  draw3dInner();
  const D = window.__view.draw_ms; D.push(performance.now() - t0); if (D.length > 2000) D.shift();
}
function draw3dInner() {
  sceneDirty = false;
  const c = $("#scene"), g = c.getContext("2d"), W = c.width, H = c.height;
  const { fwd, right, up, eye } = viewBasis();
  const f = 0.5 * H / Math.tan(0.5 * 50 * Math.PI / 180);
  const proj = (p) => {
    const d0 = p[0] - eye[0], d1 = p[1] - eye[1], d2 = p[2] - eye[2];
    const z = d0 * fwd[0] + d1 * fwd[1] + d2 * fwd[2];
    if (z < 0.1) return null;
    return [W / 2 + f * (d0 * right[0] + d1 * right[1] + d2 * right[2]) / z,
      H / 2 - f * (d0 * up[0] + d1 * up[1] + d2 * up[2]) / z, z];
  };
  if (!imgCache || imgCache.width !== W || imgCache.height !== H) imgCache = g.createImageData(W, H);
  const img = imgCache, px = new Uint32Array(img.data.buffer);
  px.fill(0xff100d0b);   // background rgb(11, 13, 16), little-endian ABGR
  if (S.points) {
    const P = S.points, C = S.rgb, n = S.nPoints;
    const fx = fwd[0], fy = fwd[1], fz = fwd[2], rx = right[0], ry = right[1], rz = right[2], ux = up[0], uy = up[1], uz = up[2];
    const ex = eye[0], ey = eye[1], ez = eye[2], cx = W / 2, cy = H / 2;
    for (let i = 0; i < n; i++) {
      const d0 = P[3 * i] - ex, d1 = P[3 * i + 1] - ey, d2 = P[3 * i + 2] - ez;
      const z = d0 * fx + d1 * fy + d2 * fz; if (z < 0.1) continue;
      const x = (cx + f * (d0 * rx + d1 * ry + d2 * rz) / z) | 0, y = (cy - f * (d0 * ux + d1 * uy + d2 * uz) / z) | 0;
      if (x < 0 || y < 0 || x >= W - 1 || y >= H - 1) continue;
      const k = y * W + x, c = C[i];
      px[k] = c; px[k + 1] = c; px[k + W] = c; px[k + W + 1] = c;
    }
  }
  g.putImageData(img, 0, 0);
  const line = (a, b, col, w) => {
    const p = proj(a), q = proj(b); if (!p || !q) return null;
    g.strokeStyle = col; g.lineWidth = w; g.beginPath(); g.moveTo(p[0], p[1]); g.lineTo(q[0], q[1]); g.stroke(); return [p, q];
  };
  // ground grid around the target
  const t = S.cam.target, step = 5, n = 6;
  const gx = Math.round(t[0] / step) * step, gy = Math.round(t[1] / step) * step, gz = 0;
  for (let i = -n; i <= n; i++) {
    line([gx + i * step, gy - n * step, gz], [gx + i * step, gy + n * step, gz], "#232831", 1);
    line([gx - n * step, gy + i * step, gz], [gx + n * step, gy + i * step, gz], "#232831", 1);
  }
  line([0, 0, 0], [2, 0, 0], "#d04040", 2); line([0, 0, 0], [0, 2, 0], "#40c040", 2); line([0, 0, 0], [0, 0, 2], "#4060ff", 2);
  // utilities from the site file
  for (const u of (S.site.utilities || [])) {
    const col = "#ffd400";
    if (u.line_m) for (let i = 0; i + 1 < u.line_m.length; i++) line(u.line_m[i], u.line_m[i + 1], col, 3);
    if (u.box_min_m) boxEdges(u.box_min_m, u.box_max_m, 0).forEach(([a, b]) => line(a, b, col, 1.5));
  }
  // targets
  for (const ts of S.targets.values()) for (const tg of ts) {
    if (!tg.centroid_m || !tg.size_m) continue;
    const h = tg.size_m.map((v) => v / 2), c0 = tg.centroid_m;
    boxEdges([c0[0] - h[0], c0[1] - h[1], c0[2] - h[2]], [c0[0] + h[0], c0[1] + h[1], c0[2] + h[2]], (tg.yaw_deg || 0) * Math.PI / 180, c0)
      .forEach(([a, b]) => line(a, b, "#e04040", 1.5));
  }
  // machines: links and bucket tip
  const hot = new Set([...S.active.values()].map((a) => String(a.machine)));
  for (const [id, m] of S.machines) {
    const L = m.links_m || []; const mid = id.split(":").slice(1).join(":");
    const col = hot.has(mid) ? "#ff5050" : "#5aa0ff";
    for (let i = 0; i + 1 < L.length; i++) line(L[i], L[i + 1], i === 2 ? "#ffb84d" : col, 4);
    if (L.length) {
      const base = [L[0][0], L[0][1], 0]; line(base, L[0], "#8090a0", 3);
      const p = proj(L[L.length - 1]); if (p) { g.fillStyle = "#ff40ff"; g.beginPath(); g.arc(p[0], p[1], 5, 0, 2 * Math.PI); g.fill(); }
      const q = proj(L[0]); if (q) { g.fillStyle = "#dde"; g.font = "11px sans-serif"; g.fillText(id, q[0] + 6, q[1] - 6); }
    }
  }
  // d1/d2/d3 segments with values
  for (const ds of S.distances.values()) for (const d of ds) {
    if (!d.segment_m) continue;
    const r = line(d.segment_m[0], d.segment_m[1], "#f6a8ff", 1.5);
    if (r) { g.fillStyle = "#f6a8ff"; g.font = "12px sans-serif"; g.fillText(`d1 ${fmt(d.d1_m, 2)} m`, (r[0][0] + r[1][0]) / 2 + 4, (r[0][1] + r[1][1]) / 2); }
  }
  // worker skeletons
  for (const s of S.skeletons.values()) for (const [a, b] of s.bones) if (s.joints_m[a] && s.joints_m[b]) line(s.joints_m[a], s.joints_m[b], "#7bd88f", 2);
}
function boxEdges(lo, hi, yaw, centre) {
  const c = centre || [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0];
  const cs = Math.cos(yaw), sn = Math.sin(yaw);
  const P = [];
  for (const x of [lo[0], hi[0]]) for (const y of [lo[1], hi[1]]) for (const z of [lo[2], hi[2]]) {
    const dx = x - c[0], dy = y - c[1]; P.push([c[0] + cs * dx - sn * dy, c[1] + sn * dx + cs * dy, z]);
  }
  return [[0, 1], [2, 3], [4, 5], [6, 7], [0, 2], [1, 3], [4, 6], [5, 7], [0, 4], [1, 5], [2, 6], [3, 7]].map(([i, j]) => [P[i], P[j]]);
}

// orbit / pan / zoom
(function controls() {
  const c = $("#scene"); let drag = null;
  c.addEventListener("mousedown", (e) => { drag = { x: e.clientX, y: e.clientY, pan: e.shiftKey }; S.cam.user = true; });
  window.addEventListener("mouseup", () => { drag = null; });
  window.addEventListener("mousemove", (e) => {
    if (!drag) return;
    const dx = e.clientX - drag.x, dy = e.clientY - drag.y; drag.x = e.clientX; drag.y = e.clientY;
    if (drag.pan) {
      const { right, up } = viewBasis(), s = S.cam.dist / 600;
      S.cam.target = S.cam.target.map((v, k) => v - s * (dx * right[k] - dy * up[k]));
    } else { S.cam.az -= dx * 0.01; S.cam.el = Math.max(-0.2, Math.min(1.5, S.cam.el + dy * 0.01)); }
    dirty3d();
  });
  c.addEventListener("wheel", (e) => { e.preventDefault(); S.cam.user = true; S.cam.dist *= Math.exp(e.deltaY * 0.001); dirty3d(); }, { passive: false });
  c.addEventListener("dblclick", () => { S.cam.user = false; fit(); dirty3d(); });
})();

setInterval(() => { $("#clock").textContent = new Date().toLocaleTimeString(); }, 1000);
dirty3d();
connect();
