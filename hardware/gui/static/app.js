// The operator's page: the four areas of the paper's Fig. 5 (velocity, progress, compass,
// distance to the closest obstacle), a top view, a status banner and, in interactive
// simulation, the flying controls. Every value shown also sits in its element's data-value.
"use strict";

const SVGNS = "http://www.w3.org/2000/svg";
const $ = (id) => document.getElementById(id);
const STATUS_TEXT = {
  free: "FREE",
  braking: "BRAKING",
  hold: "HOLDING",
  emergency: "EMERGENCY",
  late_obstacle_stop: "HARD STOP",
  stale_map_stop: "STOPPING: MAP",
  estimate_lost_stop: "STOPPING: STATE",
  law_failed_stop: "STOPPING: LAW",
};

const state = {
  cfg: null,
  mission: null,
  last: null,
  lastAt: 0,
  track: [],
  ros: null,
  operatorTopic: null,
  me: null, // this page's client id on the ground station
  holder: null, // the client id of the page that has control (null: nobody)
  tokenTried: false,
  view: null, // the top view's world -> canvas maps {X, Y}
  authorized: false,
  token: "",
  cmd: { speed: 0, yaw_rate: 0, yaw_mode: "absolute" },
  keys: new Set(),
  link: "down",
};

function fmt(v, digits = 2) {
  if (v === null || v === undefined || !Number.isFinite(v)) return "–";
  const s = v.toFixed(digits);
  return /^-0(\.0*)?$/.test(s) ? s.slice(1) : s; // a value that rounds to zero is "0.00", never "-0.00"
}
function setValue(id, value, text) {
  const el = $(id);
  el.dataset.value = value === null || value === undefined ? "" : String(value);
  el.textContent = text;
}
function deg(rad) { return rad === null || rad === undefined ? null : (rad * 180) / Math.PI; }
function wrapDeg(d) { return d === null ? null : ((((d + 180) % 360) + 360) % 360) - 180; }
function el(tag, attrs, parent) {
  const e = document.createElementNS(SVGNS, tag);
  for (const k in attrs) e.setAttribute(k, attrs[k]);
  if (parent) parent.appendChild(e);
  return e;
}

// ---------------------------------------------------------------------------------------------
// Gauges. A vertical scale in a 120 x 220 box: y = 200 at lo, y = 20 at hi.
function scaleY(v, lo, hi) {
  const c = Math.max(lo, Math.min(hi, v));
  return 200 - ((c - lo) / (hi - lo)) * 180;
}

function buildVelocity(vmax) {
  const g = $("velocity-gauge");
  g.innerHTML = "";
  el("rect", { x: 50, y: 20, width: 40, height: 180, class: "track" }, g);
  for (const v of [-vmax, -vmax / 2, 0, vmax / 2, vmax]) {
    const y = scaleY(v, -vmax, vmax);
    el("line", { x1: 44, x2: 50, y1: y, y2: y, class: "tick" }, g);
    el("text", { x: 42, y: y + 6, class: "ticklabel", "text-anchor": "end" }, g).textContent = v.toFixed(1);
  }
  el("rect", { id: "vg-real", x: 54, y: 110, width: 32, height: 0, class: "bar real" }, g);
  el("line", { id: "vg-operator", x1: 46, x2: 94, y1: 110, y2: 110, class: "mark operator" }, g);
  el("path", { id: "vg-filtered", d: "M94,110 l16,-10 v20 z", class: "pointer filtered" }, g);
}

function drawVelocity(m, vmax) {
  const y0 = scaleY(0, -vmax, vmax);
  const yr = scaleY(m.speed_real, -vmax, vmax);
  const bar = $("vg-real");
  bar.setAttribute("y", Math.min(y0, yr));
  bar.setAttribute("height", Math.abs(yr - y0));
  const yo = scaleY(m.speed_operator ?? 0, -vmax, vmax);
  $("vg-operator").setAttribute("y1", yo);
  $("vg-operator").setAttribute("y2", yo);
  $("vg-filtered").setAttribute("d", `M94,${scaleY(m.speed_filtered ?? 0, -vmax, vmax)} l16,-10 v20 z`);
  setValue("v-real", m.speed_real, fmt(m.speed_real));
  setValue("v-operator", m.speed_operator, fmt(m.speed_operator));
  setValue("v-filtered", m.speed_filtered, fmt(m.speed_filtered));
}

function buildProgress() {
  const g = $("progress-gauge");
  g.innerHTML = "";
  el("rect", { x: 50, y: 20, width: 40, height: 180, class: "track" }, g);
  for (const p of [0, 50, 100]) {
    const y = scaleY(p, 0, 100);
    el("line", { x1: 44, x2: 50, y1: y, y2: y, class: "tick" }, g);
    el("text", { x: 42, y: y + 6, class: "ticklabel", "text-anchor": "end" }, g).textContent = p + "%";
  }
  el("rect", { id: "pg-bar", x: 54, y: 200, width: 32, height: 0, class: "bar progress" }, g);
  el("path", { id: "pg-dir", d: "", class: "pointer direction" }, g);
}

function drawProgress(m) {
  const pct = (m.progress ?? 0) * 100;
  const y = scaleY(pct, 0, 100);
  $("pg-bar").setAttribute("y", y);
  $("pg-bar").setAttribute("height", 200 - y);
  $("pg-dir").setAttribute("d", m.direction >= 0 ? `M96,${y} l14,0 l-7,-16 z` : `M96,${y} l14,0 l-7,16 z`);
  setValue("progress", pct, fmt(pct, 1) + " %");
  setValue("arc", m.arc_length, `${fmt(m.arc_length, 1)} / ${fmt(m.length, 1)} m`);
  setValue("direction", m.direction, m.direction >= 0 ? "forward" : "backward");
}

function buildCompass() {
  const g = $("compass");
  g.innerHTML = "";
  el("circle", { cx: 0, cy: 0, r: 96, class: "dial" }, g);
  for (let a = 0; a < 360; a += 30) {
    const r = (a * Math.PI) / 180;
    const inner = a % 90 === 0 ? 80 : 88;
    el("line", { x1: inner * Math.sin(r), y1: -inner * Math.cos(r), x2: 96 * Math.sin(r), y2: -96 * Math.cos(r), class: "tick" }, g);
  }
  for (const [t, x, y] of [["N", 0, -62], ["E", 64, 6], ["S", 0, 72], ["W", -64, 6]]) {
    el("text", { x, y, class: "cardinal", "text-anchor": "middle" }, g).textContent = t;
  }
  el("path", { id: "cp-ref", d: "M0,-92 L9,-66 L-9,-66 Z", class: "needle reference" }, g);
  el("path", { id: "cp-real", d: "M0,-84 L10,10 L0,2 L-10,10 Z", class: "needle real" }, g);
  el("circle", { cx: 0, cy: 0, r: 4, class: "hub" }, g);
}

// The dial is drawn like the top view: east to the right, north up; the ENU yaw is measured
// counter-clockwise from east, so the needle's screen rotation (clockwise from up) is 90 - yaw.
function drawCompass(m) {
  const real = deg(m.yaw);
  const ref = deg(m.yaw_reference);
  if (real !== null) $("cp-real").setAttribute("transform", `rotate(${90 - real})`);
  if (ref !== null) $("cp-ref").setAttribute("transform", `rotate(${90 - ref})`);
  setValue("yaw", wrapDeg(real), fmt(wrapDeg(real), 0) + "°");
  setValue("yaw-ref", wrapDeg(ref), fmt(wrapDeg(ref), 0) + "°" + (m.yaw_flipped ? " ⇄" : ""));
  setValue("yaw-mode", m.yaw_mode, m.yaw_mode);
}

function buildDistance(mission) {
  const g = $("distance-gauge");
  g.innerHTML = "";
  const top = mission.d_act * 1.5;
  const zones = [
    [0, mission.d_safe, "zone-safe"],
    [mission.d_safe, mission.d_des, "zone-des"],
    [mission.d_des, mission.d_act, "zone-act"],
    [mission.d_act, top, "zone-free"],
  ];
  for (const [a, b, cls] of zones) {
    const ya = scaleY(a, 0, top), yb = scaleY(b, 0, top);
    el("rect", { x: 40, y: yb, width: 40, height: ya - yb, class: "zone " + cls }, g);
  }
  for (const [v, name] of [[mission.d_safe, "safe"], [mission.d_des, "des"], [mission.d_act, "act"]]) {
    const y = scaleY(v, 0, top);
    el("line", { x1: 40, x2: 98, y1: y, y2: y, class: "tick" }, g);
    el("text", { x: 100, y: y + 6, class: "ticklabel" }, g).textContent = v.toFixed(1) + " " + name;
  }
  el("path", { id: "dg-pointer", d: "", class: "pointer clearance" }, g);
  el("path", { id: "dg-ahead", d: "", class: "pointer ahead" }, g);
}

function drawDistance(m, mission) {
  const top = mission.d_act * 1.5;
  const c = m.clearance;
  const yc = scaleY(c ?? top, 0, top);
  $("dg-pointer").setAttribute("d", `M38,${yc} l-16,-10 v20 z`);
  const a = m.obstacle_distance;
  $("dg-ahead").setAttribute("d", a === null ? "" : `M82,${scaleY(a, 0, top)} l14,-9 v18 z`);
  setValue("clearance", c, fmt(c) + " m");
  setValue("ahead", a, a === null ? "clear" : fmt(a) + " m");
  const area = $("area-distance");
  area.classList.toggle("danger", c !== null && c < mission.d_des);
  area.classList.toggle("warn", c !== null && c >= mission.d_des && c < mission.d_act);
}

// ---------------------------------------------------------------------------------------------
// Top view
function topviewBounds(mission) {
  let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
  for (const p of mission.path) {
    x0 = Math.min(x0, p[0]); y0 = Math.min(y0, p[1]); x1 = Math.max(x1, p[0]); y1 = Math.max(y1, p[1]);
  }
  const m = 3;
  return [x0 - m, y0 - m, x1 + m, y1 + m];
}

function drawTopview() {
  const cv = $("topview");
  const mission = state.mission;
  const dpr = window.devicePixelRatio || 1;
  const w = cv.clientWidth, h = cv.clientHeight;
  if (!w || !h) return;
  if (cv.width !== Math.round(w * dpr) || cv.height !== Math.round(h * dpr)) {
    cv.width = Math.round(w * dpr);
    cv.height = Math.round(h * dpr);
  }
  const ctx = cv.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.clearRect(0, 0, w, h);
  if (!mission) return;
  const [x0, y0, x1, y1] = topviewBounds(mission);
  const s = Math.min(w / (x1 - x0), h / (y1 - y0));
  const ox = (w - s * (x1 - x0)) / 2, oy = (h - s * (y1 - y0)) / 2;
  const X = (x) => ox + (x - x0) * s;
  const Y = (y) => h - oy - (y - y0) * s;
  ctx.save();
  ctx.beginPath();
  ctx.rect(X(x0), Y(y1), s * (x1 - x0), s * (y1 - y0));
  ctx.clip();
  ctx.fillStyle = "#f4f4f0";
  ctx.fillRect(X(x0), Y(y1), s * (x1 - x0), s * (y1 - y0));
  ctx.fillStyle = "#8a8a8a";
  for (const ob of mission.obstacles) {
    if (ob.kind === "box") {
      ctx.fillRect(X(ob.min[0]), Y(ob.max[1]), (ob.max[0] - ob.min[0]) * s, (ob.max[1] - ob.min[1]) * s);
    } else if (ob.kind === "cylinder") {
      ctx.beginPath();
      ctx.arc(X(ob.center[0]), Y(ob.center[1]), ob.radius * s, 0, 2 * Math.PI);
      ctx.fill();
    }
  }
  const line = (pts, color, width) => {
    if (pts.length < 2) return;
    ctx.strokeStyle = color;
    ctx.lineWidth = width;
    ctx.lineJoin = "round";
    ctx.beginPath();
    ctx.moveTo(X(pts[0][0]), Y(pts[0][1]));
    for (let i = 1; i < pts.length; i++) ctx.lineTo(X(pts[i][0]), Y(pts[i][1]));
    ctx.stroke();
  };
  line(mission.path, "#1a9e3a", 3);
  line(state.track, "#d42020", 2);
  state.view = { X, Y };
  const m = state.last;
  if (m) {
    if (m.obstacle_point) {
      const px = X(m.obstacle_point[0]), py = Y(m.obstacle_point[1]);
      ctx.strokeStyle = "#d42020";
      ctx.lineWidth = 3;
      ctx.beginPath();
      ctx.moveTo(px - 6, py - 6); ctx.lineTo(px + 6, py + 6);
      ctx.moveTo(px + 6, py - 6); ctx.lineTo(px - 6, py + 6);
      ctx.stroke();
    }
    // the last feasible point is drawn over the obstacle's mark (they are one path step apart),
    // opaque and ringed in white so that it stays visible on the mark and on the path
    if (m.last_feasible) {
      const fx = X(m.last_feasible[0]), fy = Y(m.last_feasible[1]);
      ctx.fillStyle = "#ffffff";
      ctx.beginPath();
      ctx.arc(fx, fy, 9, 0, 2 * Math.PI);
      ctx.fill();
      ctx.fillStyle = "#1a9e3a";
      ctx.beginPath();
      ctx.arc(fx, fy, 6.5, 0, 2 * Math.PI);
      ctx.fill();
    }
    if (m.position) {
      const px = X(m.position[0]), py = Y(m.position[1]);
      const a = -(m.yaw ?? 0); // canvas y points down
      ctx.save();
      ctx.translate(px, py);
      ctx.rotate(a);
      ctx.fillStyle = "#111";
      ctx.strokeStyle = "#fff";
      ctx.lineWidth = 2;
      ctx.beginPath();
      ctx.moveTo(13, 0); ctx.lineTo(-8, 8); ctx.lineTo(-4, 0); ctx.lineTo(-8, -8); ctx.closePath();
      ctx.fill();
      ctx.stroke();
      ctx.restore();
    }
  }
  ctx.restore();
  const bar = Math.pow(10, Math.floor(Math.log10(60 / s)));
  const len = bar * s < 30 ? bar * 5 : bar;
  ctx.fillStyle = "rgba(255,255,255,0.85)";
  ctx.fillRect(4, 4, len * s + 52, 22);
  ctx.fillStyle = "#222";
  ctx.font = "bold 13px sans-serif";
  ctx.fillRect(10, 13, len * s, 4);
  ctx.fillText(`${len} m`, 16 + len * s, 20);
}

// ---------------------------------------------------------------------------------------------
// Banner
function drawBanner(m) {
  const banner = $("banner");
  const status = m.status || "free";
  banner.className = "banner status-" + status + (m.avoidance_active ? " active" : "");
  setValue("status", status, STATUS_TEXT[status] || status.toUpperCase());
  let why = m.reason || (m.avoidance_active ? "avoidance active" : "operator speed flown");
  if (!m.healthy) why = "state estimate lost — " + why;
  setValue("reason", m.reason, why);
  setValue("law", m.law, m.law);
  setValue("fallbacks", m.fallbacks, String(m.fallbacks) + (m.fallback ? " (now)" : ""));
  $("chip-fallback").classList.toggle("bad", m.fallback);
  $("chip-fallback").classList.toggle("warn", !m.fallback && m.fallbacks > 0);
  const age = m.map_age;
  setValue("map-age", age, age === null ? "none" : fmt(age, 1) + " s");
  $("chip-map").classList.toggle("bad", age === null || age > 1.0);
  const late = m.late_steps;
  $("chip-late").hidden = late === null || late === undefined;
  if (late !== null && late !== undefined) {
    setValue("late-steps", late, String(late));
    $("chip-late").classList.toggle("warn", late > 0);
  }
  setValue("mission-time", m.t, "t " + fmt(m.t, 1) + " s");
}

function setLink(link) {
  state.link = link;
  setValue("link", link, link);
  const chip = $("chip-link");
  chip.classList.toggle("bad", link !== "ok");
  document.body.classList.toggle("link-lost", link !== "ok");
  if (link !== "ok") {
    $("banner").classList.add("stale");
    if (link === "down" || link === "lost") setValue("status", "", link === "lost" ? "NO LINK" : "CONNECTING");
    if (link === "lost") setValue("reason", "", "reconnecting to the ground station…");
    if (link === "stale") setValue("reason", "", "no telemetry for " + fmt((performance.now() - state.lastAt) / 1000, 1) + " s");
  } else {
    $("banner").classList.remove("stale");
  }
}

// ---------------------------------------------------------------------------------------------
function onTelemetry(m) {
  state.last = m;
  state.lastAt = performance.now();
  if (m.position) {
    const tr = state.track;
    const p = tr[tr.length - 1];
    if (!p || Math.hypot(p[0] - m.position[0], p[1] - m.position[1]) > 0.05) tr.push(m.position);
    if (tr.length > 6000) tr.splice(0, tr.length - 6000);
  }
  if (state.link !== "ok") setLink("ok");
  if (!state.mission) return;
  drawBanner(m);
  drawVelocity(m, state.mission.max_speed);
  drawProgress(m);
  drawCompass(m);
  drawDistance(m, state.mission);
}

function onMission(mission) {
  state.mission = mission;
  $("mission-name").textContent = mission.name;
  buildVelocity(mission.max_speed);
  buildProgress();
  buildCompass();
  buildDistance(mission);
  const sp = $("cmd-speed"), yr = $("cmd-yaw");
  sp.min = -mission.max_speed; sp.max = mission.max_speed;
  yr.min = -mission.max_yaw_rate; yr.max = mission.max_yaw_rate;
  $("area-controls").hidden = !mission.interactive;
  $("area-topview").classList.toggle("solo", !mission.interactive);
  if (state.last) onTelemetry(state.last);
}

// ---------------------------------------------------------------------------------------------
// Controls (interactive simulation)
function setCmd(speed, yawRate) {
  const mission = state.mission;
  if (!mission) return;
  const vmax = mission.max_speed, wmax = mission.max_yaw_rate;
  if (speed !== undefined) state.cmd.speed = Math.round(Math.max(-vmax, Math.min(vmax, speed)) * 100) / 100;
  if (yawRate !== undefined) state.cmd.yaw_rate = Math.max(-wmax, Math.min(wmax, yawRate));
  $("cmd-speed").value = state.cmd.speed;
  $("cmd-yaw").value = state.cmd.yaw_rate;
  $("cmd-speed-out").textContent = state.cmd.speed.toFixed(2);
  $("cmd-yaw-out").textContent = state.cmd.yaw_rate.toFixed(2);
}

function toggleMode() {
  state.cmd.yaw_mode = state.cmd.yaw_mode === "absolute" ? "relative" : "absolute";
  $("btn-mode").textContent = "mode: " + state.cmd.yaw_mode;
}

function unlocked(ok) {
  state.authorized = ok;
  $("controls").hidden = !ok;
  $("unlock").hidden = ok;
  $("control-state").textContent = ok ? "live" : "locked";
  showTokenError(!ok && state.tokenTried);
}

function showTokenError(wrong) {
  $("token-error").hidden = !wrong;
  $("token").setAttribute("aria-invalid", wrong ? "true" : "false");
}

// ---------------------------------------------------------------------------------------------
// Who has control: shown on every page; one page flies, taking over is a button press
function drawControl() {
  const mine = state.holder !== null && state.holder === state.me;
  const text = state.holder === null ? "free" : mine ? "you" : "page " + state.holder;
  setValue("control-holder", state.holder === null ? "" : state.holder, text);
  $("chip-control").classList.toggle("warn", state.holder !== null && !mine);
  $("btn-take").hidden = mine;
  $("btn-release").hidden = !mine;
  $("btn-take").textContent = state.holder === null ? "take control" : "take over";
  const note = mine
    ? "you have control"
    : state.holder === null
      ? "nobody has control: the first input takes it"
      : `page ${state.holder} has control; "take over" flies from here`;
  setValue("control-note", mine ? "mine" : state.holder === null ? "free" : "other", note);
}

// The remote's second switch (section IV-C: "modify the behaviour of the GUI"): on, the page shows
// its map view (the top view first and large, the four areas below it); off, Fig. 5's four areas.
function onGuiSwitch(msg) {
  const on = Boolean(msg.on);
  document.body.classList.toggle("map-view", on);
  setValue("view-mode", on ? "map" : "areas", on ? "map" : "areas");
  requestAnimationFrame(drawTopview);
}

function onControl(msg) {
  state.holder = msg.holder ?? null;
  drawControl();
}

function callService(name, args) {
  return new Promise((resolve, reject) => {
    const srv = new ROSLIB.Service({ ros: state.ros, name, serviceType: "" });
    srv.callService(new ROSLIB.ServiceRequest(args || {}), resolve, reject);
  });
}

function refreshControl() {
  return callService(state.cfg.get_control_service, {}).then((v) => {
    state.me = v.you;
    state.holder = v.holder ?? null;
    unlocked(Boolean(v.authorized));
    drawControl();
  }).catch(() => {});
}

function takeControl() {
  const takeover = state.holder !== null && state.holder !== state.me;
  callService(state.cfg.take_control_service, { takeover }).then(onControl).catch((why) => {
    setValue("control-note", "refused", "control refused: " + why);
  });
}

function pollGamepad() {
  const pads = navigator.getGamepads ? navigator.getGamepads() : [];
  for (const pad of pads) {
    if (!pad || pad.axes.length < 2) continue;
    const dead = (v) => (Math.abs(v) < 0.12 ? 0 : v);
    const vmax = state.mission.max_speed, wmax = state.mission.max_yaw_rate;
    setCmd(-dead(pad.axes[1]) * vmax, -dead(pad.axes.length > 2 ? pad.axes[2] : pad.axes[0]) * wmax);
    return true;
  }
  return false;
}

function controlTick() {
  if (!state.mission || !state.mission.interactive || !state.authorized || !state.operatorTopic) return;
  if (state.holder !== null && state.holder !== state.me) return; // another page flies
  if (!pollGamepad()) {
    const wmax = state.mission.max_yaw_rate;
    if (state.keys.has("ArrowLeft")) setCmd(undefined, wmax);
    else if (state.keys.has("ArrowRight")) setCmd(undefined, -wmax);
  }
  state.operatorTopic.publish(new ROSLIB.Message({ ...state.cmd }));
}

function setupControls() {
  $("cmd-speed").addEventListener("input", (e) => setCmd(parseFloat(e.target.value)));
  $("cmd-yaw").addEventListener("input", (e) => setCmd(undefined, parseFloat(e.target.value)));
  $("btn-stop").addEventListener("click", () => setCmd(0, 0));
  $("btn-fwd").addEventListener("click", () => setCmd(state.cmd.speed + 0.25));
  $("btn-back").addEventListener("click", () => setCmd(state.cmd.speed - 0.25));
  $("btn-mode").addEventListener("click", toggleMode);
  $("btn-take").addEventListener("click", takeControl);
  $("btn-release").addEventListener("click", () => {
    callService(state.cfg.release_control_service, {}).then(onControl).catch(() => {});
  });
  $("unlock").addEventListener("submit", (e) => {
    e.preventDefault();
    state.token = $("token").value.trim();
    state.tokenTried = true;
    sessionStorage.setItem("mpc-teleop-token", state.token);
    state.ros.authenticate(state.token);
    refreshControl(); // answered after the auth: it says whether the token was right
  });
  window.addEventListener("keydown", (e) => {
    if (!state.authorized || e.target.tagName === "INPUT") return;
    if (e.key === "ArrowUp") setCmd(state.cmd.speed + 0.1);
    else if (e.key === "ArrowDown") setCmd(state.cmd.speed - 0.1);
    else if (e.key === " ") setCmd(0, 0);
    else if (e.key === "m") toggleMode();
    else if (e.key === "ArrowLeft" || e.key === "ArrowRight") state.keys.add(e.key);
    else return;
    e.preventDefault();
  });
  window.addEventListener("keyup", (e) => {
    if (e.key === "ArrowLeft" || e.key === "ArrowRight") { state.keys.delete(e.key); setCmd(undefined, 0); }
  });
}

// ---------------------------------------------------------------------------------------------
// The rosbridge client is roslibjs (vendor/roslib.min.js). It does not reconnect by itself: on each
// connection the page subscribes again, authenticates and asks who has control.
function connect(cfg) {
  const url = `ws://${location.hostname}:${cfg.ws_port}/`;
  const ros = new ROSLIB.Ros({ url });
  state.ros = ros;
  let delay = 500;
  ros.on("connection", () => {
    delay = 500;
    setLink("ok");
    ros.callOnConnection({ op: "set_level", level: "error" });
    if (state.token) ros.authenticate(state.token);
    new ROSLIB.Topic({ ros, name: cfg.mission_topic }).subscribe(onMission);
    new ROSLIB.Topic({ ros, name: cfg.telemetry_topic, throttle_rate: 0, queue_length: 1 }).subscribe(onTelemetry);
    new ROSLIB.Topic({ ros, name: cfg.control_topic }).subscribe(onControl);
    new ROSLIB.Topic({ ros, name: cfg.gui_switch_topic }).subscribe(onGuiSwitch);
    state.operatorTopic = cfg.interactive
      ? new ROSLIB.Topic({ ros, name: cfg.operator_topic, messageType: "mpc_teleop/OperatorInput" })
      : null;
    refreshControl();
    callService(cfg.track_service, {}).then((v) => { if (v.points.length) state.track = v.points; }).catch(() => {});
  });
  ros.on("close", () => {
    for (const name of [cfg.mission_topic, cfg.telemetry_topic, cfg.control_topic, cfg.gui_switch_topic]) {
      ros.removeAllListeners(name);
    }
    state.operatorTopic = null;
    setLink(state.link === "ok" || state.link === "stale" || state.link === "lost" ? "lost" : "down");
    unlocked(false);
    setTimeout(() => ros.connect(url), delay);
    delay = Math.min(delay * 2, 5000);
  });
  ros.on("error", () => {}); // a close follows
  ros.on("status", (m) => {
    if (/wrong access token/.test(m.msg)) showTokenError(true);
    else if (/has control/.test(m.msg)) setValue("control-note", "refused", m.msg);
  });
}

async function main() {
  const hash = new URLSearchParams(location.hash.slice(1));
  state.token = hash.get("token") || sessionStorage.getItem("mpc-teleop-token") || "";
  if (hash.get("token")) {
    sessionStorage.setItem("mpc-teleop-token", state.token);
    history.replaceState(null, "", location.pathname + location.search); // keep the token off screen
  }
  let cfg = null;
  while (!cfg) {
    try {
      const r = await fetch("config.json", { cache: "no-store" });
      cfg = await r.json();
    } catch (e) {
      await new Promise((res) => setTimeout(res, 1000));
    }
  }
  state.cfg = cfg;
  connect(cfg);
  setupControls();
  setInterval(controlTick, 100);
  setInterval(() => {
    if (state.link === "ok" && performance.now() - state.lastAt > 2000) setLink("stale");
  }, 500);
  const frame = () => { drawTopview(); requestAnimationFrame(frame); };
  requestAnimationFrame(frame);
}

window.mpcTeleopState = state; // read by the browser tests
main();
