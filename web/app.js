// fleetloc dashboard: a live map of the fleet in the landmark frame, a robot table, health of
// actors and drivers, mission controls and a plot of position error. Plain JavaScript, no build
// step; it talks to the REST API and the /api/stream WebSocket of the process that serves it.
"use strict";

const COLORS = ["#2f5d9e", "#c05621", "#2f855a", "#805ad5", "#b83280", "#2c7a7b", "#975a16",
  "#4c51bf", "#9b2c2c", "#276749", "#6b46c1", "#c53030", "#2b6cb0"];
const TRAIL_MIN_STEP_M = 0.01;     // a trail point every centimetre of motion
const TRAIL_MAX_POINTS = 6000;
const ERROR_SAMPLE_S = 0.2;        // error plot: one sample per robot every 200 ms, the whole mission
const ERROR_MAX_POINTS = 30000;    // (an hour and a half of them; older ones go first)

const $ = (id) => document.getElementById(id);

// Everything the page knows; `window.fleetloc` exposes it for tests and for curious operators.
const state = {
  token: localStorage.getItem("fleetloc.token") || "",
  mission: null,            // {id, state, scenario, ...}: the mission shown
  pinned: null,             // the id of an ended mission the operator opened (null: follow the latest)
  missions: [],             // GET /api/missions
  alerts: [],               // the latest mission's alerts (GET /api/health), oldest first
  map: null,                // {landmarks, course, arena}
  robots: new Map(),        // id -> {pose, cov, dr, truth, status, trail, truthTrail, drTrail, errors}
  fleet: [],                // the latest GET /api/fleet robots
  color: new Map(),
  view: { scale: 80, cx: 0, cy: 0, fitted: false },
  drawn: {},                // id -> [x, y] last drawn on the map
  frames: 0,
};
window.fleetloc = state;

function colorOf(id) {
  if (!state.color.has(id)) state.color.set(id, COLORS[state.color.size % COLORS.length]);
  return state.color.get(id);
}

function robot(id) {
  let r = state.robots.get(id);
  if (!r) {
    r = { pose: null, cov: null, dr: null, truth: null, status: null, trail: [], truthTrail: [], drTrail: [],
      errors: [], lastErrorT: -Infinity };
    state.robots.set(id, r);
  }
  return r;
}

// ---------------------------------------------------------------- REST

async function api(method, path, body) {
  const headers = {};
  if (state.token) headers["Authorization"] = "Bearer " + state.token;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const resp = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  let data = null;
  try { data = await resp.json(); } catch (_) { /* not JSON */ }
  if (!resp.ok) {
    const msg = data && data.error ? data.error : resp.status + " " + resp.statusText;
    const err = new Error(data && data.field ? msg + " (field " + data.field + ")" : msg);
    err.status = resp.status;
    throw err;
  }
  return data;
}

function say(text, kind) {
  const m = $("message");
  m.textContent = text;
  m.className = kind || "";
}

async function loadScenarios() {
  try {
    const list = await api("GET", "/api/scenarios");
    const sel = $("scenario");
    sel.innerHTML = "";
    for (const s of list) {
      const o = document.createElement("option");
      o.value = s.name;
      o.textContent = s.name + " — " + s.robots + " robots, " + s.duration_s + " s";
      o.title = s.description;
      sel.appendChild(o);
    }
    if (list.some((s) => s.name === "paper")) sel.value = "paper";
  } catch (e) {
    say("cannot list scenarios: " + e.message + (e.status === 401 ? " — enter the token" : ""), "error");
  }
}

async function loadMission(id) {
  const m = await api("GET", "/api/missions/" + id);
  const changed = !state.mission || state.mission.id !== m.id;
  if (changed) resetTracks();
  state.mission = m;
  if (changed || m.map) {
    state.map = m.map || null; // (a mission without one shows none, not the last one's)
    if (state.map && !state.view.fitted) fit();
  }
  showMission();
  if (changed) await loadHistory(m.id);
}

async function refreshMissions() {
  try {
    const list = await api("GET", "/api/missions?limit=" + MISSIONS_LISTED);
    state.missions = list;
    renderMissions();
    const latest = list[list.length - 1];
    const wanted = state.pinned !== null ? list.find((m) => m.id === state.pinned) || latest : latest;
    if (wanted && (!state.mission || wanted.id !== state.mission.id || !state.map)) {
      await loadMission(wanted.id);
    } else if (wanted) {
      // (the list has no reports: keep the one loaded with the mission)
      Object.assign(state.mission, wanted, { report: wanted.report || state.mission.report });
      showMission();
    }
  } catch (e) {
    if (e.status === 401) say("enter the token to see the fleet", "error");
  }
}

function resetTracks() {
  state.robots.clear();
  state.view.fitted = false;
}

function showMission() {
  const m = state.mission;
  const s = m ? m.state : "none";
  document.body.dataset.missionState = s;
  document.body.dataset.missionId = m ? String(m.id) : "";
  const badge = $("mission-badge");
  badge.textContent = m ? "mission " + m.id + " · " + m.scenario + " · " + s : "no mission";
  badge.className = "badge " + s;
  $("mission-clock").textContent = m && m.elapsed_s ? "t = " + m.elapsed_s.toFixed(0) + " s (sim)" : "";
  const active = m && !["done", "failed", "interrupted"].includes(s);
  const latest = state.missions[state.missions.length - 1];
  const latestState = latest && m && latest.id === m.id ? s : latest && latest.state;
  const running = latest && !["done", "failed", "interrupted"].includes(latestState);
  $("start").disabled = !!active || !!running;
  $("stop").disabled = !active;
  $("follow").disabled = state.pinned === null;
}

async function startMission(ev) {
  ev.preventDefault();
  const body = { scenario: $("scenario").value, time_scale: Number($("time-scale").value) || 1 };
  if ($("duration").value) body.duration_s = Number($("duration").value);
  if ($("seed").value) body.seed = Number($("seed").value);
  if ($("record").checked) body.record = true;
  try {
    const m = await api("POST", "/api/missions", body);
    say("mission " + m.id + " started", "ok");
    state.pinned = null;
    resetTracks();
    await loadMission(m.id);
  } catch (e) {
    say("start refused: " + e.message, "error");
  }
}

async function stopMission() {
  if (!state.mission) return;
  try {
    const m = await api("POST", "/api/missions/" + state.mission.id + "/stop");
    say("mission " + m.id + " stopping", "ok");
    Object.assign(state.mission, m);
    showMission();
  } catch (e) {
    say("stop refused: " + e.message, "error");
  }
}

// ---------------------------------------------------------------- stream

let socket = null;
function connect() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  let url = proto + "//" + location.host + "/api/stream?types=pose,status,mission";
  if (state.token) url += "&token=" + encodeURIComponent(state.token);
  socket = new WebSocket(url);
  socket.onopen = () => setConnection(true);
  socket.onclose = () => {
    setConnection(false);
    setTimeout(connect, 1000);
  };
  socket.onmessage = (msg) => {
    let ev;
    try { ev = JSON.parse(msg.data); } catch (_) { return; }
    if (ev.type === "pose") onPose(ev);
    else if (ev.type === "status") { if (state.pinned === null) robot(ev.robot).status = ev; }
    else if (ev.type === "mission") onMissionEvent(ev);
  };
}

function setConnection(up) {
  document.body.dataset.connection = up ? "up" : "down";
  const c = $("connection");
  c.textContent = up ? "live" : "disconnected";
  c.className = "badge conn " + (up ? "up" : "down");
}

function pushTrail(trail, x, y) {
  const last = trail[trail.length - 1];
  if (!last || Math.hypot(x - last[0], y - last[1]) >= TRAIL_MIN_STEP_M) {
    trail.push([x, y]);
    if (trail.length > TRAIL_MAX_POINTS) trail.splice(0, trail.length - TRAIL_MAX_POINTS);
  }
}

function onPose(ev) {
  if (state.pinned !== null) return; // an ended mission is shown, not the live one
  const r = robot(ev.robot);
  r.pose = [ev.x_m, ev.y_m, ev.heading_rad];
  r.cov = ev.cov;
  r.dr = ev.dead_reckoning;
  r.truth = ev.truth;
  pushTrail(r.trail, ev.x_m, ev.y_m);
  if (ev.truth) pushTrail(r.truthTrail, ev.truth[0], ev.truth[1]);
  if (ev.dead_reckoning) pushTrail(r.drTrail, ev.dead_reckoning[0], ev.dead_reckoning[1]);
  // Plotted against the pose's own stamp (the robot's clock: mission time within milliseconds).
  // (a new mission's tracks were reset when it was loaded; an older stamp is history's)
  const t = ev.stamp_ns / 1e9;
  if (ev.truth && t - r.lastErrorT >= ERROR_SAMPLE_S) {
    r.lastErrorT = t;
    r.errors.push(errorSample(t, [ev.x_m, ev.y_m], ev.truth, ev.dead_reckoning));
    if (r.errors.length > ERROR_MAX_POINTS) r.errors.splice(0, r.errors.length - ERROR_MAX_POINTS);
  }
  dirty = true;
}

function onMissionEvent(ev) {
  if (state.pinned !== null) {  // an ended mission is shown: the list says what else happens
    refreshMissions();
    return;
  }
  if (!state.mission || state.mission.id !== ev.mission_id) {
    loadMission(ev.mission_id).catch(() => {});
    return;
  }
  state.mission.state = ev.state;
  showMission();
  if (ev.state === "done" || ev.state === "failed") loadMission(ev.mission_id).catch(() => {});
}

// ---------------------------------------------------------------- map

const canvas = $("map");
const ctx = canvas.getContext("2d");
let dirty = true;

function toScreen(x, y) {
  const v = state.view;
  return [canvas.width / 2 + (x - v.cx) * v.scale, canvas.height / 2 - (y - v.cy) * v.scale];
}

function toWorld(px, py) {
  const v = state.view;
  return [v.cx + (px - canvas.width / 2) / v.scale, v.cy - (py - canvas.height / 2) / v.scale];
}

function fit() {
  const pts = [];
  if (state.map) {
    state.map.course.forEach((p) => pts.push(p));
    state.map.landmarks.forEach((l) => pts.push([l.x_m, l.y_m]));
  }
  state.robots.forEach((r) => r.pose && pts.push(r.pose));
  if (!pts.length) return;
  const xs = pts.map((p) => p[0]), ys = pts.map((p) => p[1]);
  const [x0, x1, y0, y1] = [Math.min(...xs) - 1, Math.max(...xs) + 1, Math.min(...ys) - 1, Math.max(...ys) + 1];
  const v = state.view;
  v.cx = (x0 + x1) / 2;
  v.cy = (y0 + y1) / 2;
  v.scale = Math.max(5, Math.min(canvas.width / (x1 - x0), canvas.height / (y1 - y0)));
  v.fitted = true;
  dirty = true;
}

function resize() {
  const dpr = window.devicePixelRatio || 1;
  for (const c of [canvas, $("errors")]) {
    const rect = c.getBoundingClientRect();
    c.width = Math.max(1, Math.round(rect.width * dpr));
    c.height = Math.max(1, Math.round(rect.height * dpr));
  }
  if (!state.view.fitted) fit();
  dirty = true;
}

function polyline(points, color, width, dash) {
  if (points.length < 2) return;
  ctx.beginPath();
  points.forEach((p, i) => {
    const [sx, sy] = toScreen(p[0], p[1]);
    if (i === 0) ctx.moveTo(sx, sy); else ctx.lineTo(sx, sy);
  });
  ctx.strokeStyle = color;
  ctx.lineWidth = width;
  ctx.setLineDash(dash || []);
  ctx.stroke();
  ctx.setLineDash([]);
}

// The 2σ ellipse of the 2×2 position block (closed-form eigen-decomposition, as in the model).
function ellipse(cov) {
  const a = cov[0], b = 0.5 * (cov[1] + cov[3]), d = cov[4];
  const mid = 0.5 * (a + d), r = Math.sqrt(0.25 * (a - d) * (a - d) + b * b);
  return { major: 2 * Math.sqrt(Math.max(mid + r, 0)), minor: 2 * Math.sqrt(Math.max(mid - r, 0)),
    angle: 0.5 * Math.atan2(2 * b, a - d) };
}

function drawGrid() {
  const [wx0, wy1] = toWorld(0, 0), [wx1, wy0] = toWorld(canvas.width, canvas.height);
  const step = state.view.scale > 40 ? 1 : state.view.scale > 8 ? 5 : 20;
  ctx.lineWidth = 1;
  ctx.strokeStyle = "#eef0f4";
  ctx.fillStyle = "#9aa3b5";
  ctx.font = (11 * (window.devicePixelRatio || 1)) + "px system-ui";
  for (let x = Math.ceil(wx0 / step) * step; x <= wx1; x += step) {
    const [sx] = toScreen(x, 0);
    ctx.beginPath(); ctx.moveTo(sx, 0); ctx.lineTo(sx, canvas.height); ctx.stroke();
    ctx.fillText(x + " m", sx + 3, canvas.height - 4);
  }
  for (let y = Math.ceil(wy0 / step) * step; y <= wy1; y += step) {
    const [, sy] = toScreen(0, y);
    ctx.beginPath(); ctx.moveTo(0, sy); ctx.lineTo(canvas.width, sy); ctx.stroke();
    ctx.fillText(y + " m", 3, sy - 3);
  }
}

function drawRobot(id, r) {
  const color = colorOf(id);
  const dpr = window.devicePixelRatio || 1;
  const showTruth = $("show-truth").checked, showBr = $("show-br").checked, trails = $("show-trails").checked;
  if (trails) {
    polyline(r.trail, color, 2 * dpr);
    if (showTruth) polyline(r.truthTrail, "#1d2330", 1 * dpr, [2 * dpr, 3 * dpr]);
    if (showBr) polyline(r.drTrail, color, 1 * dpr, [6 * dpr, 4 * dpr]);
  }
  if (!r.pose) return;
  const [x, y, th] = r.pose;
  const [sx, sy] = toScreen(x, y);
  if (r.cov) {
    const e = ellipse(r.cov);
    // Never thinner than a pixel, so that a precise robot still shows an outline.
    ctx.beginPath();
    ctx.ellipse(sx, sy, Math.max(e.major * state.view.scale, 1), Math.max(e.minor * state.view.scale, 1),
      -e.angle, 0, 2 * Math.PI);
    ctx.strokeStyle = color;
    ctx.lineWidth = 1.5 * dpr;
    ctx.stroke();
    ctx.fillStyle = color + "22";
    ctx.fill();
  }
  const blocked = r.status && r.status.blocked;
  const radius = 7 * dpr;
  ctx.beginPath();
  ctx.arc(sx, sy, radius, 0, 2 * Math.PI);
  ctx.fillStyle = color;
  ctx.fill();
  ctx.beginPath();
  ctx.moveTo(sx, sy);
  ctx.lineTo(sx + Math.cos(th) * radius * 2.2, sy - Math.sin(th) * radius * 2.2);
  ctx.strokeStyle = color;
  ctx.lineWidth = 2.5 * dpr;
  ctx.stroke();
  if (blocked) {
    // A hidden member: a pulsing red ring an operator cannot miss.
    const pulse = 1 + 0.3 * Math.sin(performance.now() / 150);
    ctx.beginPath();
    ctx.arc(sx, sy, radius * 2.2 * pulse, 0, 2 * Math.PI);
    ctx.strokeStyle = "#c53030";
    ctx.lineWidth = 3 * dpr;
    ctx.setLineDash([5 * dpr, 3 * dpr]);
    ctx.stroke();
    ctx.setLineDash([]);
    dirty = true;
  }
  if (showTruth && r.truth) {
    const [tx, ty] = toScreen(r.truth[0], r.truth[1]);
    ctx.strokeStyle = "#1d2330";
    ctx.lineWidth = 1.5 * dpr;
    ctx.beginPath();
    ctx.moveTo(tx - 5 * dpr, ty - 5 * dpr); ctx.lineTo(tx + 5 * dpr, ty + 5 * dpr);
    ctx.moveTo(tx - 5 * dpr, ty + 5 * dpr); ctx.lineTo(tx + 5 * dpr, ty - 5 * dpr);
    ctx.stroke();
  }
  if (showBr && r.dr) {
    const [bx, by] = toScreen(r.dr[0], r.dr[1]);
    ctx.strokeStyle = color;
    ctx.lineWidth = 1.5 * dpr;
    ctx.strokeRect(bx - 4 * dpr, by - 4 * dpr, 8 * dpr, 8 * dpr);
  }
  ctx.fillStyle = blocked ? "#c53030" : "#1d2330";
  ctx.font = (blocked ? "bold " : "") + (12 * dpr) + "px system-ui";
  ctx.fillText(id + (blocked ? " · BLOCKED" : ""), sx + radius + 4 * dpr, sy - radius);
  state.drawn[id] = [x, y];
}

function drawMap() {
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  drawGrid();
  const dpr = window.devicePixelRatio || 1;
  if (state.map) {
    const a = state.map.arena;
    const [ax0, ay0] = toScreen(a[0], a[3]), [ax1, ay1] = toScreen(a[2], a[1]);
    ctx.strokeStyle = "#c3c9d4";
    ctx.lineWidth = 2 * dpr;
    ctx.strokeRect(ax0, ay0, ax1 - ax0, ay1 - ay0);
    polyline(state.map.course, "#b8c0cc", 1.5 * dpr, [8 * dpr, 6 * dpr]);
    for (const l of state.map.landmarks) {
      const [sx, sy] = toScreen(l.x_m, l.y_m);
      ctx.beginPath();
      ctx.arc(sx, sy, Math.max(l.radius_m * state.view.scale, 4 * dpr), 0, 2 * Math.PI);
      ctx.fillStyle = "#1d2330";
      ctx.fill();
      ctx.font = "bold " + (12 * dpr) + "px system-ui";
      ctx.fillText("LM " + l.id, sx + 8 * dpr, sy + 16 * dpr);
    }
  }
  [...state.robots.keys()].sort().forEach((id) => drawRobot(id, state.robots.get(id)));
  state.frames += 1;
}

function renderLegend() {
  const ids = [...state.robots.keys()].sort();
  $("legend").innerHTML = ids.map((id) => `<span style="--swatch:${colorOf(id)}">${escapeHtml(id)}</span>`).join("") +
    '<span style="--swatch:#1d2330">× truth (dotted trail)</span><span style="--swatch:#9aa3b5">□ BR (dashed trail)</span>';
}

// Pan and zoom.
let drag = null;
canvas.addEventListener("pointerdown", (e) => {
  drag = { x: e.clientX, y: e.clientY, cx: state.view.cx, cy: state.view.cy };
  canvas.setPointerCapture(e.pointerId);
  canvas.classList.add("dragging");
});
canvas.addEventListener("pointermove", (e) => {
  if (!drag) return;
  const dpr = window.devicePixelRatio || 1;
  state.view.cx = drag.cx - (e.clientX - drag.x) * dpr / state.view.scale;
  state.view.cy = drag.cy + (e.clientY - drag.y) * dpr / state.view.scale;
  dirty = true;
});
canvas.addEventListener("pointerup", () => { drag = null; canvas.classList.remove("dragging"); });
canvas.addEventListener("wheel", (e) => {
  e.preventDefault();
  const dpr = window.devicePixelRatio || 1;
  const rect = canvas.getBoundingClientRect();
  const px = (e.clientX - rect.left) * dpr, py = (e.clientY - rect.top) * dpr;
  const [wx, wy] = toWorld(px, py);
  const f = Math.exp(-e.deltaY * 0.0015);
  state.view.scale = Math.min(5000, Math.max(2, state.view.scale * f));
  // Keep the point under the cursor where it is.
  const [nx, ny] = toWorld(px, py);
  state.view.cx += wx - nx;
  state.view.cy += wy - ny;
  dirty = true;
}, { passive: false });

// ---------------------------------------------------------------- error plot

function drawErrors() {
  const c = $("errors"), g = c.getContext("2d");
  const dpr = window.devicePixelRatio || 1;
  g.clearRect(0, 0, c.width, c.height);
  const series = [...state.robots.entries()].filter(([, r]) => r.errors.length);
  const pad = { l: 48 * dpr, r: 8 * dpr, t: 8 * dpr, b: 20 * dpr };
  g.font = (11 * dpr) + "px system-ui";
  g.fillStyle = "#6b7385";
  if (!series.length) {
    g.fillText("appears when ground truth is known (simulation, recorded data)", pad.l, c.height / 2);
    return;
  }
  const tMax = Math.max(...series.map(([, r]) => r.errors[r.errors.length - 1][0]));
  const tMin = Math.max(0, Math.min(...series.map(([, r]) => r.errors[0][0])));
  let eMax = 0.01;
  for (const [, r] of series) for (const [t, ar, br] of r.errors) if (t >= tMin) eMax = Math.max(eMax, ar, br || 0);
  eMax = Math.min(eMax, 1.0) * 1.1;
  const X = (t) => pad.l + (t - tMin) / Math.max(tMax - tMin, 1) * (c.width - pad.l - pad.r);
  const Y = (e) => c.height - pad.b - Math.min(e, eMax) / eMax * (c.height - pad.t - pad.b);
  g.strokeStyle = "#dde1e8";
  g.lineWidth = 1;
  for (let i = 0; i <= 4; i++) {
    const e = eMax * i / 4;
    g.beginPath(); g.moveTo(pad.l, Y(e)); g.lineTo(c.width - pad.r, Y(e)); g.stroke();
    g.fillText((e * 1000).toFixed(0) + " mm", 2, Y(e) + 4 * dpr);
  }
  g.fillText(timeSpan(tMin, tMax), pad.l, c.height - 4 * dpr);
  for (const [id, r] of series) {
    for (const [k, dash] of [[1, []], [2, [5 * dpr, 4 * dpr]]]) {
      g.beginPath();
      let started = false;
      for (const p of r.errors) {
        if (p[0] < tMin || p[k] === null) continue;
        if (!started) { g.moveTo(X(p[0]), Y(p[k])); started = true; } else g.lineTo(X(p[0]), Y(p[k]));
      }
      g.strokeStyle = colorOf(id);
      g.lineWidth = (k === 1 ? 1.8 : 1) * dpr;
      g.setLineDash(dash);
      g.stroke();
      g.setLineDash([]);
    }
  }
}

// ---------------------------------------------------------------- tables

function escapeHtml(s) {
  return String(s).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
}

const num = (v, digits) => (v === null || v === undefined || !isFinite(v) ? "–" : Number(v).toFixed(digits));

function renderRobots() {
  const rows = state.fleet.map((f) => {
    const live = state.robots.get(f.id);
    const pose = live && live.pose ? live.pose : f.pose ? [f.pose.x_m, f.pose.y_m, f.pose.heading_rad] : null;
    const s = (live && live.status) || f.status || {};
    const twoSigma = f.ellipse_1sigma ? 2 * f.ellipse_1sigma.semi_major_m * 1000 : null;
    const rejected = s.rejected ? Object.values(s.rejected).reduce((a, b) => a + b, 0) : null;
    const down = Object.entries(f.health || {}).filter(([, h]) => !h.alive).map(([k]) => k.split("/")[1]);
    const restarts = Object.values(f.health || {}).reduce((a, h) => a + h.restarts, 0);
    const health = down.length ? "down: " + down.join(", ") : "ok" + (restarts ? " (" + restarts + " restarts)" : "");
    return `<tr data-robot="${escapeHtml(f.id)}" class="${s.blocked ? "blocked" : ""}">
      <td><span class="dot" style="background:${colorOf(f.id)}"></span>${escapeHtml(f.id)}${s.blocked ? " ⚠ blocked" : ""}${s.uncorrected ? " ⚠ uncorrected" : ""}</td>
      <td class="x">${pose ? num(pose[0], 3) : "–"}</td><td class="y">${pose ? num(pose[1], 3) : "–"}</td>
      <td>${pose ? num(pose[2] * 180 / Math.PI, 1) : "–"}</td>
      <td>${num(twoSigma, 1)}</td>
      <td class="q-${f.quality}">${f.quality}</td>
      <td>${num(f.error_m === null ? null : f.error_m * 1000, 1)}</td>
      <td>${num(s.last_fix_age_s, 2)}</td>
      <td>${s.fused ?? "–"}</td><td>${rejected ?? "–"}</td>
      <td>${num(s.clock_offset_ms, 2)}</td><td>${num(s.link_rtt_ms, 1)}</td>
      <td class="${down.length ? "down" : ""}">${escapeHtml(health)}</td></tr>`;
  });
  $("robots").querySelector("tbody").innerHTML = rows.join("");
  renderLegend();
}

function renderHealth(h) {
  renderAlerts(h.alerts);
  renderLatency(h.latency);
  const rows = Object.entries(h.sources).map(([name, s]) => `<tr data-source="${escapeHtml(name)}">
    <td>${escapeHtml(name)}</td><td class="${s.alive ? "" : "down"}">${s.alive ? "alive" : "DOWN"}</td>
    <td>${s.restarts}</td><td>${s.warnings ?? 0}</td><td>${num(s.rate_hz, 1)}</td><td>${num(s.last_sample_age_s, 2)}</td>
    <td>${s.backlog ?? "–"}</td><td title="${escapeHtml(s.last_message)}">${escapeHtml(s.last_message)}</td></tr>`);
  $("health").querySelector("tbody").innerHTML = rows.join("") ||
    '<tr><td colspan="8" class="muted">no mission running</td></tr>';
}

// ---------------------------------------------------------------- wiring

$("token").value = state.token;
$("token").addEventListener("change", () => {
  state.token = $("token").value.trim();
  localStorage.setItem("fleetloc.token", state.token);
  if (socket) socket.close();
  loadScenarios();
  refreshMissions();
});
$("mission-form").addEventListener("submit", startMission);
$("stop").addEventListener("click", stopMission);
$("fit").addEventListener("click", fit);
$("follow").addEventListener("click", () => {
  state.pinned = null;
  refreshMissions();
});
$("missions").addEventListener("click", (ev) => {
  const b = ev.target.closest("button");
  if (!b) return;
  if (b.dataset.open) openMission(Number(b.dataset.open));
  else if (b.dataset.replay) replayMission(Number(b.dataset.replay));
});
for (const id of ["show-truth", "show-br", "show-trails"]) $(id).addEventListener("change", () => { dirty = true; });
window.addEventListener("resize", resize);

function frame() {
  if (dirty) {
    dirty = false;
    drawMap();
  }
  requestAnimationFrame(frame);
}

resize();
showMission();
loadScenarios();
refreshMissions();
refreshFleet();
refreshHealth();
connect();
setInterval(refreshFleet, 1000);
setInterval(refreshHealth, 2000);
setInterval(refreshMissions, 2000);
setInterval(drawErrors, 500);
requestAnimationFrame(frame);
