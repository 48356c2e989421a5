// The swarm-gcs web view. No framework, no download: plain DOM and SVG.
// The server's WebSocket /ws sends a snapshot, then updates (~10 Hz); see gcs/web/model.py.
// Drawing is in metres: top view user coordinates (x, -y), side view (x, -z), world ENU.
"use strict";

const NS = "http://www.w3.org/2000/svg";
const $ = (id) => document.getElementById(id);
const S = {
  mode: "live", readOnly: false, mission: null, vehicles: [], status: null, events: [],
  paths: {}, history: [], replay: null, t: 0, ws: null, pending: null, zTouched: false,
  seeking: false,
};
const MAX_PATH = 1500, CHART_WINDOW_S = 60, ARROW_S = 2.0;  // arrow: where in 2 s

function el(tag, attrs, parent) {
  const e = document.createElementNS(NS, tag);
  for (const k in attrs || {}) e.setAttribute(k, attrs[k]);
  if (parent) parent.appendChild(e);
  return e;
}
const fmt = (v, d = 2) => (v === null || v === undefined || !isFinite(v)) ? "–" : Number(v).toFixed(d);
const mmss = (t) => { t = Math.max(0, t || 0); const m = Math.floor(t / 60), s = Math.floor(t % 60);
  return `${m}:${String(s).padStart(2, "0")}`; };

// ---------------------------------------------------------------------------------------------
// Static geometry: arena, walls, obstacles, mission goals (redrawn when the mission changes).
const views = {};
function setupView(svg, vertical) {
  svg.innerHTML = "";
  const m = S.mission, lo = m.arena_lo, hi = m.arena_hi;
  const h0 = vertical ? lo[2] : lo[1], h1 = vertical ? hi[2] : hi[1];
  const pad = 0.35;
  svg.setAttribute("viewBox", `${lo[0] - pad} ${-h1 - pad} ${hi[0] - lo[0] + 2 * pad} ${h1 - h0 + 2 * pad}`);
  const v = { svg, vertical, layers: {} };
  for (const name of ["grid", "arena", "obstacles", "mgoals", "paths", "slots", "livegoal",
                      "pending", "vehicles", "scale"]) v.layers[name] = el("g", { class: name }, svg);
  // 1 m grid, labelled
  const g = v.layers.grid;
  for (let x = Math.ceil(lo[0]); x <= hi[0] + 1e-9; x++) {
    el("line", { x1: x, x2: x, y1: -h1, y2: -h0, class: x % 5 === 0 ? "major" : "" }, g);
    el("text", { x: x + 0.03, y: -h0 + 0.2 }, g).textContent = `${x}`;
  }
  for (let y = Math.ceil(h0); y <= h1 + 1e-9; y++) {
    el("line", { x1: lo[0], x2: hi[0], y1: -y, y2: -y, class: y % 5 === 0 ? "major" : "" }, g);
    if (y > h0) el("text", { x: lo[0] + 0.03, y: -y + 0.17 }, g).textContent = `${y}`;
  }
  el("rect", { x: lo[0], y: -h1, width: hi[0] - lo[0], height: h1 - h0, class: "arena" }, v.layers.arena);
  v.layers.grid.parentNode.insertBefore(v.layers.arena, v.layers.grid); // grid over the floor
  const wm = m.wall_margin_m || 0;
  if (wm > 0) {
    const top = vertical ? h1 - wm : h1 - wm, bottom = vertical ? h0 : h0 + wm;
    el("rect", { x: lo[0] + wm, y: -top, width: hi[0] - lo[0] - 2 * wm, height: top - bottom,
                 class: "wall-margin" }, v.layers.arena);
  }
  const om = m.obstacle_margin_m || 0;
  for (const o of m.obstacles || []) drawObstacle(v.layers.obstacles, o, vertical, om, hi[2]);
  (m.goals || []).forEach((p, k) => {
    const gg = el("g", { class: "mgoal" }, v.layers.mgoals);
    el("circle", { cx: p[0], cy: -(vertical ? p[2] : p[1]), r: m.goal_tolerance_m || 0.3 }, gg);
    el("text", { x: p[0] + 0.12, y: -(vertical ? p[2] : p[1]) - 0.12 }, gg).textContent = `G${k + 1}`;
  });
  // 1 m scale bar, bottom right
  const sb = v.layers.scale, sx = hi[0] - 1.05, sy = -h0 + 0.22;
  el("line", { x1: sx, x2: sx + 1, y1: sy, y2: sy }, sb);
  el("text", { x: sx + 0.38, y: sy + 0.1 }, sb).textContent = "1 m";
  sb.setAttribute("class", "scalebar");
  v.vehicles = {}; v.slots = {}; v.paths = {};
  return v;
}

function drawObstacle(layer, o, vertical, margin, ceiling) {
  if (o.kind === "sphere") {
    const cx = o.center[0], cy = -(vertical ? o.center[2] : o.center[1]);
    el("circle", { cx, cy, r: o.radius, class: "obstacle" }, layer);
    if (margin > 0) el("circle", { cx, cy, r: o.radius + margin, class: "obstacle-margin" }, layer);
  } else if (o.kind === "cylinder") {
    if (!vertical) {
      el("circle", { cx: o.center[0], cy: -o.center[1], r: o.radius, class: "obstacle" }, layer);
      if (margin > 0) el("circle", { cx: o.center[0], cy: -o.center[1], r: o.radius + margin,
                                     class: "obstacle-margin" }, layer);
    } else {
      const z1 = Math.min(o.z_max, ceiling), z0 = o.z_min;
      el("rect", { x: o.center[0] - o.radius, y: -z1, width: 2 * o.radius, height: z1 - z0,
                   class: "obstacle" }, layer);
      if (margin > 0) el("rect", { x: o.center[0] - o.radius - margin, y: -Math.min(z1 + margin, ceiling),
        width: 2 * (o.radius + margin), height: Math.min(z1 + margin, ceiling) - z0, class: "obstacle-margin" }, layer);
    }
  } else if (o.kind === "box") {
    const a = vertical ? 2 : 1;
    el("rect", { x: o.min[0], y: -o.max[a], width: o.max[0] - o.min[0], height: o.max[a] - o.min[a],
                 class: "obstacle" }, layer);
    if (margin > 0) el("rect", { x: o.min[0] - margin, y: -o.max[a] - margin,
      width: o.max[0] - o.min[0] + 2 * margin, height: o.max[a] - o.min[a] + 2 * margin,
      class: "obstacle-margin" }, layer);
  }
}

function setupMission() {
  const m = S.mission;
  $("mission-name").textContent = m ? m.mission : "(waiting for the planner's mission)";
  if (!m) return;
  views.top = setupView($("top"), false);
  views.side = setupView($("side"), true);
  if (!S.zTouched) $("goal-z").value = fmt(currentGoalZ(), 1);
  for (const vid in S.paths) for (const v of [views.top, views.side]) redrawPath(v, vid);
}

// ---------------------------------------------------------------------------------------------
// Moving things: vehicles, velocity arrows, slots, paths, goal.
function vehicleGlyph(v, vid) {
  let g = v.vehicles[vid];
  if (g) return g;
  g = el("g", { class: "vehicle", "data-vehicle-id": vid }, v.layers.vehicles);
  g._arrow = el("line", { x1: 0, y1: 0, x2: 0, y2: 0 }, g);
  el("circle", { cx: 0, cy: 0, r: 0.09 }, g);
  const label = el("text", { x: 0.12, y: -0.1 }, g);
  label.textContent = vid;
  v.vehicles[vid] = g;
  return g;
}

function drawVehicles() {
  const slots = (S.status && S.status.slots) || {};
  for (const v of [views.top, views.side]) {
    if (!v) continue;
    const seen = new Set();
    for (const row of S.vehicles) {
      const p = row.position;
      if (!p) continue;
      seen.add(row.id);
      const g = vehicleGlyph(v, row.id);
      const sx = p[0], sy = -(v.vertical ? p[2] : p[1]);
      g.setAttribute("transform", `translate(${sx},${sy})`);
      g.setAttribute("data-x", p[0]); g.setAttribute("data-y", p[1]); g.setAttribute("data-z", p[2]);
      g.classList.toggle("lost", !row.ok);
      const vel = row.velocity || [0, 0, 0];
      g._arrow.setAttribute("x2", ARROW_S * vel[0]);
      g._arrow.setAttribute("y2", -ARROW_S * (v.vertical ? vel[2] : vel[1]));
      // the slot it steers to, linked to it
      const s = slots[row.id];
      let sg = v.slots[row.id];
      if (s) {
        if (!sg) {
          sg = v.slots[row.id] = el("g", { class: "slot", "data-vehicle-id": row.id }, v.layers.slots);
          sg._line = el("line", {}, sg); sg._c = el("circle", { r: 0.07 }, sg);
        }
        const qx = s[0], qy = -(v.vertical ? s[2] : s[1]);
        sg._c.setAttribute("cx", qx); sg._c.setAttribute("cy", qy);
        sg._line.setAttribute("x1", qx); sg._line.setAttribute("y1", qy);
        sg._line.setAttribute("x2", sx); sg._line.setAttribute("y2", sy);
      } else if (sg) { sg.remove(); delete v.slots[row.id]; }
    }
    for (const vid in v.vehicles) if (!seen.has(vid)) { v.vehicles[vid].remove(); delete v.vehicles[vid]; }
  }
}

function redrawPath(v, vid) {
  if (!v) return;
  let pl = v.paths[vid];
  if (!pl) pl = v.paths[vid] = el("polyline", { class: "path", "data-vehicle-id": vid }, v.layers.paths);
  const pts = S.paths[vid] || [];
  pl.setAttribute("points", pts.map((p) => `${p[0]},${-(v.vertical ? p[2] : p[1])}`).join(" "));
}

function drawGoal() {
  const goal = S.status && S.status.goal;
  for (const v of [views.top, views.side]) {
    if (!v) continue;
    const layer = v.layers.livegoal;
    layer.innerHTML = "";
    if (!goal) continue;
    const gx = goal[0], gy = -(v.vertical ? goal[2] : goal[1]), r = 0.13;
    const g = el("g", { class: "livegoal", "data-x": goal[0], "data-y": goal[1], "data-z": goal[2] }, layer);
    if (!v.vertical) g.setAttribute("id", "live-goal");
    el("circle", { cx: gx, cy: gy, r: (S.mission && S.mission.goal_tolerance_m) || 0.3 }, g);
    el("path", { d: `M${gx},${gy - r} L${gx + r},${gy} L${gx},${gy + r} L${gx - r},${gy} Z` }, g);
  }
}

function drawPending() {
  for (const v of [views.top, views.side]) {
    if (!v) continue;
    v.layers.pending.innerHTML = "";
    const p = S.pending;
    if (!p) continue;
    const z = Number($("goal-z").value);
    const px = p[0], py = -(v.vertical ? z : p[1]), r = 0.16;
    const g = el("g", { class: "pending" }, v.layers.pending);
    el("circle", { cx: px, cy: py, r: 0.3 }, g);
    el("path", { d: `M${px - r},${py} L${px + r},${py} M${px},${py - r} L${px},${py + r}` }, g);
  }
}

// ---------------------------------------------------------------------------------------------
// Panels: header, safety numbers and charts, vehicle table, events, replay bar.
function currentGoalZ() {
  if (S.status && S.status.goal) return S.status.goal[2];
  if (S.mission && S.mission.altitude_m) return S.mission.altitude_m;
  return 1.0;
}

function drawHeader() {
  const st = S.status;
  const mode = $("mode");
  mode.textContent = S.mode === "replay" ? "replay" : (S.readOnly ? "live · read-only" : "live");
  mode.dataset.mode = S.mode;
  const ph = $("phase");
  ph.dataset.phase = st ? st.phase : "";
  ph.textContent = st ? `phase ${st.phase}` : "phase –";
  const gi = st && st.goal_index !== null && st.goal_index !== undefined ? st.goal_index + 1 : null;
  const live = st && st.goal_source ? ` (live, ${st.goal_source})` : "";
  $("goal-index").textContent = st && st.goal ? `goal ${gi ?? "–"}/${st.goals_total ?? "–"}${live}` : "goal –";
  $("clock").textContent = `t ${mmss(S.t)}`;
  const ok = S.vehicles.filter((r) => r.ok).length;
  const active = st ? (st.vehicles_active || []).length : 0;
  $("counts").textContent = `${ok}/${S.vehicles.length} heard · ${active} in formation`;
}

const METRICS = [
  ["m-sep", 1, "min_separation_m", "lowest_separation_m", "min_separation_m"],
  ["m-obs", 2, "obstacle_distance_m", "lowest_obstacle_distance_m", "obstacle_margin_m"],
  ["m-wall", 3, "wall_distance_m", "lowest_wall_distance_m", "wall_margin_m"],
];
function drawSafety() {
  const st = S.status || {}, m = S.mission || {};
  const tEnd = S.history.length ? S.history[S.history.length - 1][0] : S.t;
  const tStart = tEnd - CHART_WINDOW_S;
  const win = S.history.filter((h) => h[0] >= tStart);
  for (const [id, col, now, lowest, marginKey] of METRICS) {
    const box = $(id), margin = m[marginKey];
    const val = box.querySelector(".m-val");
    const v = st[now];
    val.textContent = `${fmt(v)} · ${fmt(st[lowest])} · ${fmt(margin)} m`;
    val.dataset.state = (v !== null && v !== undefined && margin !== undefined)
      ? (v < margin ? "bad" : (v < 1.5 * margin ? "near" : "ok")) : "";
    const svg = box.querySelector(".chart");
    svg.innerHTML = "";
    const vals = win.map((h) => h[col]).filter((x) => x !== null && isFinite(x));
    if (m.mission === undefined && !vals.length) continue;
    const top = Math.max(2.5 * (margin || 0.1), ...(vals.length ? vals : [0])) * 1.1;
    const Y = (x) => 54 - 50 * Math.min(x, top) / top;
    const X = (t) => 300 * (t - tStart) / CHART_WINDOW_S;
    if (margin !== undefined) {
      el("line", { x1: 0, x2: 300, y1: Y(margin), y2: Y(margin), class: "margin" }, svg);
    }
    const pts = win.filter((h) => h[col] !== null).map((h) => `${X(h[0]).toFixed(1)},${Y(h[col]).toFixed(1)}`);
    if (pts.length) el("polyline", { points: pts.join(" "), class: "line" }, svg);
    svg.dataset.top = fmt(top, 2);
  }
}

function drawTable() {
  const tb = $("vehicles").querySelector("tbody");
  const rows = S.vehicles;
  while (tb.rows.length > rows.length) tb.deleteRow(-1);
  rows.forEach((r, k) => {
    const tr = tb.rows[k] || tb.insertRow();
    tr.dataset.vehicleId = r.id;
    const speed = r.velocity ? Math.hypot(r.velocity[0], r.velocity[1], r.velocity[2]) : null;
    const batt = r.battery_v === null || r.battery_v === undefined ? "–"
      : `${fmt(r.battery_v, 1)} V` + (r.battery_remaining !== null && r.battery_remaining !== undefined
        ? ` ${Math.round(100 * r.battery_remaining)}%` : "");
    const armed = r.armed === null || r.armed === undefined ? "–" : (r.armed ? "yes" : "no");
    const cells = [r.id, r.ok ? "OK" : (r.position ? "LOST" : "–"), r.mode || "–", armed, batt,
                   fmt(r.link_quality), fmt(r.age_s), fmt(speed), r.position ? fmt(r.position[2]) : "–"];
    while (tr.cells.length < cells.length) tr.insertCell();
    cells.forEach((c, i) => { if (tr.cells[i].textContent !== c) tr.cells[i].textContent = c; });
    tr.cells[1].className = r.ok ? "ok" : "bad";
  });
}

let lastEvent = -1;
function drawEvents() {
  const newest = S.events.length ? S.events[S.events.length - 1].n : -1;
  if (newest === lastEvent) return;
  lastEvent = newest;
  const ol = $("events");
  ol.innerHTML = "";
  for (const e of [...S.events].reverse()) {
    const li = document.createElement("li");
    li.dataset.kind = e.kind;
    li.innerHTML = `<span class="t mono"></span><span class="k"></span><span class="d"></span>`;
    li.children[0].textContent = mmss(e.t);
    li.children[1].textContent = e.kind + (e.vehicle ? ` ${e.vehicle}` : "");
    li.children[2].textContent = e.detail;
    ol.appendChild(li);
  }
}

function drawReplay() {
  const r = S.replay;
  $("replay-bar").hidden = !r;
  if (!r) return;
  $("play").textContent = r.playing ? "❚❚ Pause" : "▶ Play";
  $("play").dataset.playing = r.playing ? "1" : "0";
  const seek = $("seek");
  seek.max = r.duration;
  if (!S.seeking) seek.value = r.t;
  $("replay-time").textContent = `${mmss(r.t)} / ${mmss(r.duration)}`;
  const sp = $("speed");
  if (document.activeElement !== sp) sp.value = String(r.speed);
}

function drawActions() {
  const off = S.mode === "replay" || S.readOnly;
  $("actions-live").hidden = off;
  $("actions-off").hidden = !off;
  $("actions-off").textContent = S.mode === "replay" ? "replay: goals and land requests are off"
    : "read-only view: goals and land requests are off";
  $("click-hint").hidden = off;
  $("top").classList.toggle("nogoal", off);
}

function render() {
  drawHeader(); drawVehicles(); drawGoal(); drawSafety(); drawTable(); drawEvents();
  drawReplay();
}

// ---------------------------------------------------------------------------------------------
// Messages from the server.
function appendPaths(add) {
  for (const vid in add) {
    const p = S.paths[vid] || (S.paths[vid] = []);
    p.push(...add[vid]);
    if (p.length > MAX_PATH) p.splice(0, p.length - MAX_PATH);
    for (const v of [views.top, views.side]) redrawPath(v, vid);
  }
}

function common(msg) {
  S.vehicles = msg.vehicles || []; S.status = msg.status; S.events = msg.events || [];
  S.replay = msg.replay; S.t = msg.t;
}

function onMessage(msg) {
  if (msg.type === "snapshot") {
    S.mode = msg.mode; S.readOnly = msg.read_only;
    S.mission = msg.mission; S.paths = msg.paths || {}; S.history = msg.history || [];
    common(msg);
    setupMission();  // cheap; a replay's seek rebuilds the paths
    drawActions();
    render();
  } else if (msg.type === "update") {
    common(msg);
    if (msg.mission !== undefined) { S.mission = msg.mission; setupMission(); }
    appendPaths(msg.append.paths || {});
    S.history.push(...(msg.append.history || []));
    if (S.history.length > 2400) S.history.splice(0, S.history.length - 2400);
    render();
  } else if (msg.type === "goal_reply") {
    const r = $("goal-result");
    r.hidden = false;
    r.dataset.state = msg.accepted ? "accepted" : "refused";
    const p = msg.position ? `[${msg.position.map((x) => fmt(x)).join(", ")}]` : "";
    r.textContent = msg.accepted ? `goal ${p} accepted by the planner`
      : `goal ${p} refused: ${msg.reason}`;
    $("goal-send").disabled = false;
  } else if (msg.type === "land_reply") {
    const r = $("land-result");
    r.hidden = false;
    r.dataset.state = msg.ok ? "ok" : "error";
    r.textContent = msg.ok ? msg.detail : `land request not sent: ${msg.detail}`;
  } else if (msg.type === "error") {
    console.warn("server:", msg.detail);
  }
}

function send(obj) {
  if (S.ws && S.ws.readyState === WebSocket.OPEN) { S.ws.send(JSON.stringify(obj)); return true; }
  return false;
}

function connect() {
  const conn = $("conn");
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  S.ws = ws;
  conn.dataset.state = "connecting"; conn.textContent = "connecting…";
  ws.onopen = () => { conn.dataset.state = "open"; conn.textContent = "connected"; };
  ws.onmessage = (ev) => { try { onMessage(JSON.parse(ev.data)); } catch (e) { console.error(e); } };
  ws.onclose = () => {
    conn.dataset.state = "closed"; conn.textContent = "disconnected: retrying";
    setTimeout(connect, 1000);
  };
}

// ---------------------------------------------------------------------------------------------
// The operator: a goal by clicking the top view (then confirm), land all (then confirm).
function worldOf(svg, evt) {
  const pt = svg.createSVGPoint();
  pt.x = evt.clientX; pt.y = evt.clientY;
  const p = pt.matrixTransform(svg.getScreenCTM().inverse());
  return [p.x, -p.y];
}

function insideArena(x, y) {
  const m = S.mission;
  return m && x >= m.arena_lo[0] && x <= m.arena_hi[0] && y >= m.arena_lo[1] && y <= m.arena_hi[1];
}

$("top").addEventListener("click", (evt) => {
  if (S.mode === "replay" || S.readOnly || !S.mission) return;
  const [x, y] = worldOf($("top"), evt);
  if (!insideArena(x, y)) return;
  S.pending = [Math.round(x * 100) / 100, Math.round(y * 100) / 100];
  if (!S.zTouched) $("goal-z").value = fmt(currentGoalZ(), 1);
  $("goal-pending").textContent = `x ${fmt(S.pending[0])}, y ${fmt(S.pending[1])}, z ${fmt(Number($("goal-z").value))} m`;
  $("goal-confirm").hidden = false;
  drawPending();
});
$("top").addEventListener("mousemove", (evt) => {
  if (!S.mission) return;
  const [x, y] = worldOf($("top"), evt);
  $("cursor-pos").textContent = insideArena(x, y) ? `x ${fmt(x)}  y ${fmt(y)} m` : "";
});
$("goal-z").addEventListener("input", () => {
  S.zTouched = true;
  if (S.pending) {
    $("goal-pending").textContent = `x ${fmt(S.pending[0])}, y ${fmt(S.pending[1])}, z ${fmt(Number($("goal-z").value))} m`;
    drawPending();
  }
});
$("goal-send").addEventListener("click", () => {
  if (!S.pending) return;
  const z = Number($("goal-z").value);
  const r = $("goal-result");
  r.hidden = false;
  if (!isFinite(z)) { r.dataset.state = "refused"; r.textContent = "z: expected a number (m)"; return; }
  if (send({ type: "goal", position: [S.pending[0], S.pending[1], z] })) {
    r.dataset.state = "sending"; r.textContent = "goal sent; waiting for the planner's answer…";
    $("goal-send").disabled = true;
  } else { r.dataset.state = "refused"; r.textContent = "not connected"; }
  S.pending = null; $("goal-confirm").hidden = true; drawPending();
});
$("goal-cancel").addEventListener("click", () => {
  S.pending = null; $("goal-confirm").hidden = true; drawPending();
});
$("land-all").addEventListener("click", () => { $("land-modal").hidden = false; });
$("land-cancel").addEventListener("click", () => { $("land-modal").hidden = true; });
$("land-confirm").addEventListener("click", () => {
  $("land-modal").hidden = true;
  const r = $("land-result");
  r.hidden = false;
  if (send({ type: "land" })) { r.dataset.state = "sending"; r.textContent = "land request sent…"; }
  else { r.dataset.state = "error"; r.textContent = "not connected"; }
});

// Replay controls.
$("play").addEventListener("click", () => send({ type: S.replay && S.replay.playing ? "pause" : "play" }));
$("speed").addEventListener("change", () => send({ type: "speed", value: Number($("speed").value) }));
$("seek").addEventListener("input", () => { S.seeking = true; });
$("seek").addEventListener("change", () => { S.seeking = false; send({ type: "seek", t: Number($("seek").value) }); });

connect();
