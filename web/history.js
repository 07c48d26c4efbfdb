// fleetloc dashboard: what a mission did before the page saw it (its tracks so far, or an ended
// one's from the store), the missions list (open an ended mission, replay a recorded one), a
// recorded dataset replayed as a mission, the alerts list and the latency of an observation's way
// by stage. Loaded before app.js, whose state
// and helpers it uses.
"use strict";

const ALERTS_SHOWN = 100;
const MISSIONS_LISTED = 50; // the newest, in the missions list

// One point of the error plot: AR's and (where kept) BR's distance from the truth at time t.
function errorSample(t, ar, truth, br) {
  const off = (p) => Math.hypot(p[0] - truth[0], p[1] - truth[1]);
  return [t, off(ar), br ? off(br) : null];
}

// What the mission did before this page saw it (a running mission's tracks so far, an ended
// one's from the store): the error plot and the trails from its start, the last poses.
async function loadHistory(id) {
  // Once per mission shown (a mission event and the list's refresh may both ask).
  if (state.historyOf === id) return;
  state.historyOf = id;
  let tracks;
  try {
    tracks = await api("GET", "/api/missions/" + id + "/tracks");
  } catch (_) {
    return; // none kept (no store), or the mission is ending: the stream goes on from now
  }
  if (!state.mission || state.mission.id !== id) return;
  for (const t of tracks.robots) {
    const r = robot(t.id);
    const errors = [], trail = [], truthTrail = [], drTrail = [];
    let lastT = -Infinity;
    for (const p of t.samples) {
      if (!p.ar || p.ar[0] === null) continue;
      pushTrail(trail, p.ar[0], p.ar[1]);
      if (p.truth) pushTrail(truthTrail, p.truth[0], p.truth[1]);
      if (p.br) pushTrail(drTrail, p.br[0], p.br[1]);
      if (p.truth && p.t_s - lastT >= ERROR_SAMPLE_S) {
        lastT = p.t_s;
        errors.push(errorSample(p.t_s, p.ar, p.truth, p.br));
      }
    }
    // The history first, then whatever the stream brought while it was asked for.
    r.errors = errors.concat(r.errors.filter((e) => e[0] > lastT)).slice(-ERROR_MAX_POINTS);
    r.trail = trail.concat(r.trail).slice(-TRAIL_MAX_POINTS);
    r.truthTrail = truthTrail.concat(r.truthTrail).slice(-TRAIL_MAX_POINTS);
    r.drTrail = drTrail.concat(r.drTrail).slice(-TRAIL_MAX_POINTS);
    r.lastErrorT = Math.max(r.lastErrorT, lastT);
    const last = t.samples[t.samples.length - 1];
    if (!r.pose && last && last.ar[0] !== null) {
      r.pose = last.ar;
      r.truth = last.truth;
      r.dr = last.br;
    }
  }
  dirty = true;
  drawErrors();
}

// Shows an ended mission (its tracks, map and report) until "follow latest" is pressed.
async function openMission(id) {
  const latest = state.missions[state.missions.length - 1];
  state.pinned = latest && latest.id === id ? null : id;
  try {
    await loadMission(id);
    renderMissions();
  } catch (e) {
    say("cannot open mission " + id + ": " + e.message, "error");
  }
}

// A mission the server started for us: followed live.
async function follow(m, text) {
  say(text, "ok");
  state.pinned = null;
  await loadMission(m.id);
  refreshMissions();
}

async function replayMission(id) {
  try {
    const m = await api("POST", "/api/missions/" + id + "/replay", { time_scale: Number($("time-scale").value) || 1 });
    await follow(m, "mission " + id + " replayed as mission " + m.id);
  } catch (e) {
    say("replay refused: " + e.message, "error");
  }
}

// A recorded dataset (MRCLAM, a directory on the server under its media_dirs) as a mission.
async function replayDataset(ev) {
  ev.preventDefault();
  const body = {
    dataset: $("dataset").value.trim(),
    protocol: $("protocol").value,
    time_scale: Number($("time-scale").value) || 1,
  };
  if ($("window").value) body.window_s = Number($("window").value);
  try {
    const m = await api("POST", "/api/replays/mrclam", body);
    await follow(m, "dataset replay started as mission " + m.id);
  } catch (e) {
    say("dataset replay refused: " + e.message, "error");
  }
}
document.getElementById("dataset-form").addEventListener("submit", replayDataset);

// Stamps from before 1973 are a mission's own clock; later ones a recording's (Unix time).
const RECORDED_CLOCK_FROM_S = 1e8;

// The error plot's time axis: mission seconds, or a recorded dataset's clock in UTC.
function timeSpan(tMin, tMax) {
  if (tMin < RECORDED_CLOCK_FROM_S) return "mission time " + tMin.toFixed(0) + "–" + tMax.toFixed(0) + " s";
  const utc = (t) => new Date(t * 1000).toISOString().slice(11, 19);
  return "recorded " + utc(tMin) + "–" + utc(tMax) + " UTC";
}

// An ended mission opened: its robots as it left them (the last tracked pose, the last error
// against the truth, what each fused and rejected by its report), not the live fleet.
function endedFleet() {
  const report = state.mission && state.mission.report;
  const reported = new Map(((report && report.robots) || []).map((r) => [r.id, r]));
  return [...state.robots.keys()].sort().map((id) => {
    const last = state.robots.get(id).errors.slice(-1)[0];
    const r = reported.get(id);
    const status = r ? { fused: r.observations.fused, rejected: r.observations.rejected } : {};
    return { id, pose: null, ellipse_1sigma: null, quality: "ended", error_m: last ? last[1] : null, status, health: {} };
  });
}

async function refreshFleet() {
  if (state.pinned !== null) {
    state.fleet = endedFleet();
    renderRobots();
    return;
  }
  try {
    const f = await api("GET", "/api/fleet");
    state.fleet = f.robots;
    renderRobots();
  } catch (_) { /* shown by the other refreshers */ }
}

async function refreshHealth() {
  try {
    renderHealth(await api("GET", "/api/health"));
  } catch (_) { /* idem */ }
}

function renderMissions() {
  const shown = state.mission ? state.mission.id : null;
  const rows = state.missions.slice().reverse().map((m) => {
    const ended = ["done", "failed", "interrupted"].includes(m.state);
    const started = m.started_unix_ms ? new Date(m.started_unix_ms).toLocaleString() : "–";
    const replay = ended && m.recording
      ? `<button type="button" data-replay="${m.id}" title="Run its recording through the fleet again">replay</button>` : "";
    return `<tr data-mission="${m.id}" class="${m.id === shown ? "shown" : ""}">
      <td>${m.id}</td><td>${escapeHtml(m.scenario)}</td><td>${escapeHtml(m.state)}${m.recording ? " · rec" : ""}</td>
      <td>${escapeHtml(started)}</td>
      <td><button type="button" data-open="${m.id}">open</button>${replay}</td></tr>`;
  });
  $("missions").querySelector("tbody").innerHTML = rows.join("") ||
    '<tr><td colspan="5" class="muted">no mission yet</td></tr>';
}

// Alerts of the latest mission, newest first, timed from its start.
function renderAlerts(alerts) {
  state.alerts = alerts || [];
  const latest = state.missions[state.missions.length - 1];
  const t0 = latest ? latest.started_unix_ms : null;
  const items = state.alerts.slice(-ALERTS_SHOWN).reverse().map((a) => {
    const clock = new Date(a.unix_ms).toLocaleTimeString();
    const since = t0 ? " (+" + ((a.unix_ms - t0) / 1000).toFixed(1) + " s)" : "";
    return `<li data-kind="${escapeHtml(a.kind)}"><span class="when">${escapeHtml(clock + since)}</span>` +
      `<span class="kind kind-${escapeHtml(a.kind)}">${escapeHtml(a.kind)}</span>` +
      `<b>${escapeHtml(a.source)}</b> ${escapeHtml(a.message)}</li>`;
  });
  $("alerts").innerHTML = items.join("") || '<li class="muted">none</li>';
  $("alert-count").textContent = state.alerts.length ? "(" + state.alerts.length + ")" : "";
}

// An observation's way, stage by stage, then the end-to-end spans (as /api/health names them).
const LATENCY_STAGES = [
  ["capture_to_detection", "capture → detection"],
  ["detection_to_observation", "detection → observation sent"],
  ["observation_to_member", "sent → taken by the member"],
  ["member_to_published", "taken → estimate published"],
  ["published_to_streamed", "published → streamed (this server)"],
  ["capture_to_observation", "capture → sent (the leader's part)"],
  ["observed_to_member", "observed → taken by the member"],
];

function renderLatency(latency) {
  const rows = LATENCY_STAGES.filter(([key]) => latency && latency[key]).map(([key, label]) => {
    const l = latency[key];
    return `<tr data-stage="${key}"><td>${escapeHtml(label)}</td><td>${num(l.p50_ms, 1)}</td>` +
      `<td>${num(l.p99_ms, 1)}</td><td>${num(l.max_ms, 1)}</td><td>${l.count}</td></tr>`;
  });
  $("latency").querySelector("tbody").innerHTML = rows.join("") ||
    '<tr><td colspan="5" class="muted">nothing timed yet</td></tr>';
}
