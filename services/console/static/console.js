// mrc console: draws the live robot from the server's newest state and sends the sticks.
// No build step, no libraries: this file is served as is.
"use strict";

const SEND_PERIOD_MS = 20;     // sticks to the server at 50 Hz (it publishes at the stick rate)
const RAMP_UP = 4.0;           // stick units per s toward a held key's value
const RAMP_DOWN = 12.0;        // per s back toward zero (a release stops quickly)
const DEAD_ZONE = 0.12;        // gamepad stick dead zone
const TRAIL = 600;             // positions kept for the trail

const $ = (id) => document.getElementById(id);
const canvas = $("view");
const ctx = canvas.getContext("2d");

const app = {
  ws: null, open: false, hello: null, course: null, geom: null, state: null,
  trail: [], runId: null, held: new Set(), keyStick: [0, 0], stopLatch: false,
  lastTick: performance.now(), frames: 0, fps: 0, fpsAt: performance.now(),
  sent: 0, lastSent: null, padName: null, lastEventN: 0, startSent: null, padStartHeld: false,
  keyDownAt: null, keyUpAt: null, // when the page saw the last drive key go down / up
};
window.mrcConsole = app; // for tests and `mrc bench console`

// ---------------------------------------------------------------- connection
function connect() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const ws = new WebSocket(`${proto}//${location.host}/ws${location.search}`);
  app.ws = ws;
  ws.onopen = () => { app.open = true; };
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.type === "hello") {
      app.hello = msg; app.course = msg.course; app.geom = msg.geometry;
      $("robot").textContent = msg.robot;
      $("condition-row").classList.toggle("hidden", !!msg.hide_condition);
      resize();
    } else if (msg.type === "state") {
      if (msg.course) { app.course = msg.course; resize(); }
      app.state = msg;
    }
  };
  ws.onclose = () => {
    app.open = false; app.ws = null;
    setTimeout(connect, 1000);
  };
  ws.onerror = () => ws.close();
}

function send(obj) {
  if (app.ws && app.open && app.ws.readyState === WebSocket.OPEN) {
    app.ws.send(JSON.stringify(obj));
    return true;
  }
  return false;
}

// ---------------------------------------------------------------- input
const KEYMAP = {
  // key: [left, right] contribution while held
  KeyW: [1, 1], ArrowUp: [1, 1], KeyS: [-1, -1], ArrowDown: [-1, -1],
  KeyA: [-1, 1], ArrowLeft: [-1, 1], KeyD: [1, -1], ArrowRight: [1, -1],
  KeyQ: [1, 0], KeyZ: [-1, 0], KeyE: [0, 1], KeyC: [0, -1],
};

function pressStart() {
  const st = app.state;
  if (st && st.ready && st.drives && send({ type: "start" })) app.startSent = st.ready.id;
}
function pressAbort() {
  const run = app.state ? app.state.run : null;
  if (run && run.state === "running") send({ type: "abort" });
}
$("start-btn").addEventListener("click", pressStart);
$("abort-btn").addEventListener("click", pressAbort);

window.addEventListener("keydown", (ev) => {
  if (ev.code === "Enter" || ev.code === "NumpadEnter") { pressStart(); ev.preventDefault(); return; }
  if (ev.code === "Escape") { pressAbort(); ev.preventDefault(); return; }
  if (ev.code === "Space") {
    app.held.clear(); app.keyStick = [0, 0]; app.stopLatch = true;
    send({ type: "release" }); ev.preventDefault(); return;
  }
  if (KEYMAP[ev.code]) {
    const fresh = !app.held.has(ev.code);
    if (fresh) app.keyDownAt = performance.timeOrigin + performance.now();
    app.held.add(ev.code); app.stopLatch = false; ev.preventDefault();
    // At once, not at the next tick: on a busy machine a page's timers fire late (the
    // tick came up to half a second after the key).
    if (fresh) inputTick();
  }
});
window.addEventListener("keyup", (ev) => {
  if (KEYMAP[ev.code]) {
    app.keyUpAt = performance.timeOrigin + performance.now(); // ms since the epoch
    app.held.delete(ev.code); ev.preventDefault();
    inputTick();
  }
});
window.addEventListener("blur", () => { app.held.clear(); app.keyStick = [0, 0]; });
document.addEventListener("visibilitychange", () => {
  if (document.hidden) { app.held.clear(); app.keyStick = [0, 0]; sendSticks(0, 0, false); }
});
window.addEventListener("pagehide", () => {
  sendSticks(0, 0, false);
  if (app.ws) app.ws.close();
});
window.addEventListener("gamepaddisconnected", () => { app.padName = null; sendSticks(0, 0, false); });

function approach(v, target, dt) {
  const rate = Math.abs(target) > Math.abs(v) && Math.sign(target) !== -Math.sign(v) ? RAMP_UP : RAMP_DOWN;
  const step = rate * dt;
  return Math.abs(target - v) <= step ? target : v + Math.sign(target - v) * step;
}

function deadZone(x) {
  if (!Number.isFinite(x)) return 0;
  const a = Math.abs(x);
  if (a < DEAD_ZONE) return 0;
  return Math.sign(x) * Math.min(1, (a - DEAD_ZONE) / (1 - DEAD_ZONE));
}

function readPad() {
  const pads = navigator.getGamepads ? navigator.getGamepads() : [];
  for (const p of pads || []) {
    if (!p || p.connected === false) continue;
    const ax = p.axes || [];
    const b = p.buttons || [];
    const pressed = (i) => !!(b[i] && (b[i].pressed || b[i].value > 0.5));
    return {
      start: pressed(0),
      id: p.id || "gamepad",
      left: deadZone(-(ax[1] || 0)),   // stick up is -1 in the standard mapping
      right: deadZone(-(ax[3] || 0)),
      deadman: pressed(4) || pressed(5) || pressed(6) || pressed(7),
    };
  }
  return null;
}

function sendSticks(left, right, deadman) {
  if (send({ type: "sticks", left, right, deadman })) {
    app.sent += 1;
    app.lastSent = { left, right, deadman, at: performance.now() };
  }
}

function inputTick() {
  const now = performance.now();
  const dt = Math.min(0.1, (now - app.lastTick) / 1000);
  app.lastTick = now;
  if (document.hidden) return;
  let target = [0, 0];
  for (const k of app.held) {
    target[0] += KEYMAP[k][0]; target[1] += KEYMAP[k][1];
  }
  target = target.map((x) => Math.max(-1, Math.min(1, x)));
  app.keyStick = [approach(app.keyStick[0], target[0], dt), approach(app.keyStick[1], target[1], dt)];
  let left = app.keyStick[0], right = app.keyStick[1];
  let deadman = app.held.size > 0 && !app.stopLatch;
  const pad = readPad();
  app.padName = pad ? pad.id : null;
  if (pad && pad.start && !app.padStartHeld) pressStart(); // the A button, on its press
  app.padStartHeld = !!(pad && pad.start);
  if (pad && (pad.deadman || pad.left !== 0 || pad.right !== 0) && app.held.size === 0) {
    left = pad.left; right = pad.right; deadman = pad.deadman;
  }
  if (!deadman) { left = 0; right = 0; } // no deadman, no drive: an explicit zero
  sendSticks(left, right, deadman);
}
setInterval(inputTick, SEND_PERIOD_MS);

// ---------------------------------------------------------------- drawing
let view = { scale: 100, ox: 0, oy: 0 };

function resize() {
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth, h = canvas.clientHeight;
  canvas.width = Math.round(w * dpr); canvas.height = Math.round(h * dpr);
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  const c = app.course;
  if (!c) return;
  const pts = [...c.walls.flat(), ...c.obstacles.flat(), ...c.goal, [c.start[0], c.start[1]]];
  const xs = pts.map((p) => p[0]), ys = pts.map((p) => p[1]);
  const x0 = Math.min(...xs), x1 = Math.max(...xs), y0 = Math.min(...ys), y1 = Math.max(...ys);
  const pad = 24;
  const scale = Math.min((w - 2 * pad) / Math.max(x1 - x0, 0.1), (h - 2 * pad) / Math.max(y1 - y0, 0.1));
  view = { scale, ox: w / 2 - scale * (x0 + x1) / 2, oy: h / 2 + scale * (y0 + y1) / 2 };
  app.view = view; // CSS px = view.ox + scale·x, view.oy − scale·y
}
window.addEventListener("resize", resize);

const sx = (x) => view.ox + view.scale * x;
const sy = (y) => view.oy - view.scale * y;

function polyline(points, close) {
  ctx.beginPath();
  points.forEach((p, i) => (i ? ctx.lineTo(sx(p[0]), sy(p[1])) : ctx.moveTo(sx(p[0]), sy(p[1]))));
  if (close) ctx.closePath();
}

function drawCourse(c) {
  ctx.lineCap = "round"; ctx.lineJoin = "round";
  ctx.setLineDash([6, 6]); ctx.strokeStyle = "#2f3a48"; ctx.lineWidth = 1;
  polyline(c.centreline, false); ctx.stroke(); ctx.setLineDash([]);
  ctx.strokeStyle = "#3fb950"; ctx.lineWidth = 4;
  polyline(c.goal, false); ctx.stroke();
  ctx.fillStyle = "#3a414c"; ctx.strokeStyle = "#c9d1d9"; ctx.lineWidth = 2;
  for (const o of c.obstacles) { polyline(o, true); ctx.fill(); ctx.stroke(); }
  ctx.strokeStyle = "#e6e8eb"; ctx.lineWidth = Math.max(3, 0.015 * view.scale);
  for (const w of c.walls) { polyline(w, false); ctx.stroke(); }
}

function drawRobot(x, y, phi, tr, ir) {
  const g = app.geom, s = view.scale;
  ctx.save();
  ctx.translate(sx(x), sy(y));
  ctx.rotate(-phi);
  if (ir && g) {
    ir.angles.forEach((a, i) => {
      const r = ir.ranges[i];
      const bx = g.sensor_radius * Math.cos(a) * s, by = -g.sensor_radius * Math.sin(a) * s;
      const len = (r === null ? g.range_max : r) * s;
      ctx.strokeStyle = r === null ? "rgba(210,153,34,0.25)" : "rgba(248,81,73,0.9)";
      ctx.lineWidth = r === null ? 1 : 2;
      ctx.beginPath(); ctx.moveTo(bx, by);
      ctx.lineTo(bx + len * Math.cos(a), by - len * Math.sin(a)); ctx.stroke();
      if (r !== null) {
        ctx.fillStyle = "#f85149";
        ctx.beginPath(); ctx.arc(bx + len * Math.cos(a), by - len * Math.sin(a), 3, 0, 2 * Math.PI); ctx.fill();
      }
    });
  }
  if (g) {
    const wl = 2 * g.wheel_radius * s, ww = Math.max(3, g.wheel_width * s);
    ctx.fillStyle = "#8a919c";
    for (const side of [1, -1]) ctx.fillRect(-wl / 2, -side * g.half_track * s - ww / 2, wl, ww);
    ctx.strokeStyle = "#8a919c"; ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(0, -g.half_track * s); ctx.lineTo(0, g.half_track * s); ctx.stroke();
    const hit = tr && tr.contact;
    ctx.fillStyle = hit ? "rgba(248,81,73,0.55)" : "rgba(88,166,255,0.35)";
    ctx.strokeStyle = hit ? "#f85149" : "#58a6ff"; ctx.lineWidth = 2;
    ctx.beginPath(); ctx.arc(0, 0, g.body_radius * s, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
    ctx.strokeStyle = "#ffffff"; ctx.lineWidth = 3;
    ctx.beginPath(); ctx.moveTo(0, 0); ctx.lineTo(g.body_radius * 1.25 * s, 0); ctx.stroke();
    // the carried object, leaning the way it tilts (+ = backwards)
    const tilt = tr ? tr.tilt : 0, obj = 0.03 * s;
    ctx.fillStyle = tr && tr.toppled ? "#f85149" : tr && tr.sliding ? "#d29922" : "#e6e8eb";
    ctx.fillRect(-obj / 2 - Math.sin(tilt) * 0.06 * s, -obj / 2, obj, obj);
  }
  ctx.restore();
}

function drawTrail() {
  if (app.trail.length < 2) return;
  ctx.strokeStyle = "rgba(88,166,255,0.35)"; ctx.lineWidth = 2;
  polyline(app.trail, false); ctx.stroke();
}

function fmt(x, digits, unit) { return x === null || x === undefined ? "–" : `${x.toFixed(digits)}${unit}`; }

function setBar(id, frac, bad) {
  const el = $(id);
  el.style.width = `${Math.max(0, Math.min(1.5, frac)) / 1.5 * 100}%`;
  el.style.background = bad ? "var(--bad)" : frac > 0.8 ? "var(--warn)" : "var(--ok)";
}

function updatePanel(st) {
  const tr = st ? st.truth : null, run = st ? st.run : null, g = app.geom;
  const role = $("role");
  if (!app.open) { role.textContent = "not connected"; role.className = "role"; }
  else if (st && st.drives) { role.textContent = "you drive"; role.className = "role driving"; }
  else if (st && st.driver_present) { role.textContent = "watching: another page drives"; role.className = "role"; }
  else { role.textContent = "watching"; role.className = "role"; }
  $("course").textContent = app.course ? app.course.name : "–";
  $("condition").textContent = run && run.condition ? run.condition : (st && st.reference && st.reference.condition) || "–";
  const who = run ? run.operator.replace("participant:", "") + (run.practice ? " · practice" : "") : "";
  $("run-state").textContent = run ? `${who} · ${run.state}` : tr ? "free driving" : "waiting for the robot";
  // No run event (a bare `mrc up`): the simulator's own clock.
  $("elapsed").textContent = run ? fmt(run.elapsed, 1, " s") : tr ? fmt(tr.t, 1, " s") : "–";
  $("control-time").textContent = run && run.control_time !== null ? fmt(run.control_time, 2, " s") : "–";
  if (tr && g) {
    const a = Math.hypot(tr.accel, tr.lat_accel);
    $("speed").textContent = fmt(tr.v, 2, " m/s");
    $("accel").textContent = fmt(a, 2, " m/s²");
    setBar("accel-bar", a / g.tip_accel, a > g.tip_accel);
    $("tilt").textContent = fmt(Math.abs(tr.tilt) * 180 / Math.PI, 1, "°");
    setBar("tilt-bar", Math.abs(tr.tilt) / g.topple_angle, tr.toppled);
    $("object").textContent = tr.toppled ? "TOPPLED" : tr.sliding ? "sliding" : "at rest on the plate";
    $("clearance").textContent = fmt(tr.clearance * 100, 1, " cm");
  } else {
    for (const id of ["speed", "accel", "tilt", "object", "clearance"]) $(id).textContent = "–";
    setBar("accel-bar", 0, false); setBar("tilt-bar", 0, false);
  }
  const sticks = app.lastSent || { left: 0, right: 0, deadman: false };
  $("stick-left").style.top = `${37 - sticks.left * 37}px`;
  $("stick-right").style.top = `${37 - sticks.right * 37}px`;
  $("deadman").classList.toggle("on", !!sticks.deadman);
  $("pad").textContent = app.padName ? `pad: ${app.padName.slice(0, 28)}` : "no gamepad";
  $("fps").textContent = `${app.fps.toFixed(0)} fps`;
  if (st && st.events.length && st.events[st.events.length - 1].n !== app.lastEventN) {
    app.lastEventN = st.events[st.events.length - 1].n;
    const ol = $("events");
    ol.replaceChildren(...st.events.slice().reverse().map((e) => {
      const li = document.createElement("li");
      li.className = e.phase;
      li.textContent = `${e.t.toFixed(2)} s  ${e.kind} ${e.phase === "instant" ? "" : e.phase}: ${e.detail}`;
      return li;
    }));
  }
  // A person's next trial: the ready screen until its run starts.
  const ready = st ? st.ready : null;
  const overlay = $("ready");
  overlay.classList.toggle("hidden", !ready);
  if (ready) {
    const cond = ready.condition ? ` · condition ${ready.condition}` : "";
    $("ready-title").textContent = ready.practice ? "Practice trial" : "Next trial";
    $("ready-detail").textContent = `${ready.operator.replace("participant:", "")} · ${ready.detail}${cond} · ${ready.course}`;
    const prev = st.previous;
    $("ready-previous").classList.toggle("hidden", !prev);
    if (prev) {
      const how = prev.state === "goal" ? `goal reached, control time ${fmt(prev.control_time, 2, " s")}` : `ended: ${prev.state}`;
      $("ready-previous").textContent = `${prev.practice ? "Practice trial" : "Last trial"}: ${how}`;
    }
    const mine = st.drives;
    $("start-btn").disabled = !mine || app.startSent === ready.id;
    $("ready-hint").textContent = mine
      ? "or press Enter, or the pad's A button; then drive to the green line"
      : "the page that drives starts the trial";
  }
  $("abort-btn").classList.toggle("hidden", !(run && run.state === "running" && st.drives));
  const banner = $("banner");
  let text = "", cls = "banner";
  if (!app.open) text = "link to the console lost: reconnecting…";
  else if (st && st.lost.length) text = `${st.lost.join(" and ")} lost: the robot is stopped`;
  else if (st && st.estop) text = "E-STOP: the robot is braked";
  else if (tr && tr.toppled) text = "the carried object toppled";
  else if (run && run.state === "goal") { text = `goal reached: control time ${fmt(run.control_time, 2, " s")}`; cls = "banner warn"; }
  else if (run && run.state !== "running") { text = `run ended: ${run.state}`; cls = "banner warn"; }
  banner.textContent = text;
  banner.className = text ? cls : "banner hidden";
}

function frame(now) {
  app.frames += 1;
  if (now - app.fpsAt >= 1000) { app.fps = app.frames * 1000 / (now - app.fpsAt); app.frames = 0; app.fpsAt = now; }
  const st = app.state;
  const w = canvas.clientWidth, h = canvas.clientHeight;
  ctx.clearRect(0, 0, w, h);
  if (app.course) {
    drawCourse(app.course);
    const run = st ? st.run : null;
    if (run && run.id !== app.runId) { app.runId = run.id; app.trail = []; }
    const tr = st ? st.truth : null;
    if (tr) {
      const last = app.trail[app.trail.length - 1];
      if (!last || Math.hypot(last[0] - tr.x, last[1] - tr.y) > 0.005) {
        app.trail.push([tr.x, tr.y]);
        if (app.trail.length > TRAIL) app.trail.shift();
      }
      drawTrail();
      drawRobot(tr.x, tr.y, tr.phi, tr, st.ir);
    } else {
      const s = app.course.start;
      drawRobot(s[0], s[1], s[2], null, null);
    }
  }
  updatePanel(st);
  requestAnimationFrame(frame);
}

resize();
connect();
requestAnimationFrame(frame);
