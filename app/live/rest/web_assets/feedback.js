// The study's feedback display: the target circle, the current position and the trail, seen
// from above with world +x (away from the robot's base) up the screen and +y to the left, as
// the 3-D view's top-down camera and panel; clockwise on screen is clockwise from above. A
// pointer drag moves the session's hand handle; pointer up releases. Until a trial runs, a line
// under the canvas says what to do ("Drag the yellow dot around the blue circle, clockwise, 4
// times."), from the session's path and the trial's loops; a participant's protocol page
// (protocol.js, body.participant) shows its own step instead.
// Protocol (app/live/rest/feedback.py): the server sends "hello" (path, trail, reach) then
// "state" messages; the page sends {"type":"handle","x":..,"y":..} (world m) and
// {"type":"release"}; the server applies the latest handle at most every 1/120 s.
"use strict";

const TRAIL_SECONDS = 10;
const TRAIL_RATE = 50; // Hz, as the server's trail
const CIRCLE_SCREEN_SHARE = 0.3; // circle radius as a share of the shorter window side

const canvas = document.getElementById("view");
const ctx = canvas.getContext("2d");
const dom = Object.fromEntries(
  [
    "mode", "trial", "loops", "loop-total", "time", "safety", "updates", "status", "instruction",
    "instruction-text",
  ].map((id) => [
    id, document.getElementById(id),
  ]),
);
const query = new URLSearchParams(location.search);
const sessionId = query.get("session");
// The server's access token, when it requires one (app/live/rest/guard.py, TokenGuard): this
// page's own ?token= is passed on to the WebSocket.
const token = query.get("token");

let path = null;     // a circle {center: [x, y, z], radius} or a polyline {points}, in m
let view = null;     // {center: [x, y], size}: the path's middle and half its extent, m
let trail = [];      // [[x, y], ...] in m, oldest first
let state = null;    // latest "state" message
let updates = 0;
let socket = null;
let dragging = false;
let lastTrailT = -Infinity;

function scale() {
  return (CIRCLE_SCREEN_SHARE * Math.min(canvas.width, canvas.height)) / view.size;
}

// The middle and half-extent of a path (a polyline's bounding box), which the screen centres.
function frameOf(p) {
  if (p.type !== "polyline") return { center: [p.center[0], p.center[1]], size: p.radius };
  const xs = p.points.map((q) => q[0]);
  const ys = p.points.map((q) => q[1]);
  const [x0, x1, y0, y1] = [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)];
  return { center: [(x0 + x1) / 2, (y0 + y1) / 2], size: Math.max(x1 - x0, y1 - y0) / 2 };
}

// Canvas pixels (device px) of the world point (x, y) in m, and back.
function toScreen(x, y) {
  const k = scale();
  return [canvas.width / 2 - k * (y - view.center[1]), canvas.height / 2 - k * (x - view.center[0])];
}

function toWorld(px, py) {
  const k = scale();
  return [view.center[0] - (py - canvas.height / 2) / k, view.center[1] - (px - canvas.width / 2) / k];
}

function resize() {
  const ratio = window.devicePixelRatio || 1;
  canvas.width = Math.max(1, Math.round(canvas.clientWidth * ratio));
  canvas.height = Math.max(1, Math.round(canvas.clientHeight * ratio));
}

// Whether the path runs clockwise seen from above: a circle says so; a polyline's turn is the
// sign of its shoelace area, as controller.paths.Polyline computes it.
function clockwiseOf(p) {
  if (p.type !== "polyline") return p.clockwise !== false;
  let area = 0;
  p.points.forEach(([x, y], i) => {
    const [x1, y1] = p.points[(i + 1) % p.points.length];
    area += x * y1 - y * x1;
  });
  return area < 0;
}

// The instruction of a first visit, from the path and the loops the next trial runs.
function instructionText(p, loops) {
  const shape = p.type === "polyline" ? "path" : "circle";
  const times = loops === 1 ? "once" : `${loops} times`;
  const way = clockwiseOf(p) ? "clockwise" : "counter-clockwise";
  return `Drag the yellow dot around the blue ${shape}, ${way}, ${times}.`;
}

// The path's bounding box on the page (CSS px, as getBoundingClientRect), for layout checks.
function pathBox() {
  if (!path || !view) return null;
  const rect = canvas.getBoundingClientRect();
  const css = rect.width / canvas.width; // CSS px per canvas px
  const [cx, cy] = toScreen(view.center[0], view.center[1]).map((v) => v * css);
  const half = scale() * css * view.size;
  return { left: rect.left + cx - half, top: rect.top + cy - half, right: rect.left + cx + half,
    bottom: rect.top + cy + half };
}

function dot(x, y, radius, fill, stroke) {
  const [px, py] = toScreen(x, y);
  ctx.beginPath();
  ctx.arc(px, py, radius, 0, 2 * Math.PI);
  if (fill) { ctx.fillStyle = fill; ctx.fill(); }
  if (stroke) { ctx.strokeStyle = stroke; ctx.lineWidth = 2; ctx.stroke(); }
}

function draw() {
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (path) {
    ctx.beginPath();
    if (path.type === "polyline") {
      path.points.forEach(([x, y], i) => {
        const [px, py] = toScreen(x, y);
        if (i === 0) ctx.moveTo(px, py); else ctx.lineTo(px, py);
      });
      if (path.closed) ctx.closePath();
    } else {
      const [cx, cy] = toScreen(path.center[0], path.center[1]);
      ctx.arc(cx, cy, scale() * path.radius, 0, 2 * Math.PI);
    }
    ctx.strokeStyle = "#4c8dff";
    ctx.lineWidth = 6;
    ctx.stroke();
    if (trail.length > 1) {
      ctx.beginPath();
      trail.forEach(([x, y], i) => {
        const [px, py] = toScreen(x, y);
        if (i === 0) ctx.moveTo(px, py); else ctx.lineTo(px, py);
      });
      ctx.strokeStyle = "rgba(255, 209, 102, 0.8)";
      ctx.lineWidth = 2;
      ctx.stroke();
    }
    if (state) {
      if (state.handle_active) dot(state.handle[0], state.handle[1], 9, null, "#9aa5b8");
      dot(state.x[0], state.x[1], 8, "#ffd166", null);
    }
  }
  requestAnimationFrame(draw);
}

function showState(s) {
  dom.mode.textContent = s.mode + (s.autopilot ? " (autopilot)" : "");
  dom.trial.textContent =
    s.trial_id === null ? "no trial yet" : `trial ${s.trial_id} ${s.trial_status}`;
  dom.loops.textContent = String(s.loop_count);
  dom["loop-total"].textContent = String(s.trial_loops);
  dom.time.textContent = s.trial_time.toFixed(1);
  dom.safety.textContent = s.safety_ok ? "" : s.safety_message;
  dom.updates.textContent = String(updates);
  canvas.dataset.x = s.x.join(",");
  canvas.dataset.handle = s.handle.join(",");
  // protocol.js says whether a protocol runs on the session (body data-protocol "on" or
  // "none"); until it knows, neither the instruction nor the step shows.
  const idle = path !== null && s.trial_status !== "running"
    && document.body.dataset.protocol === "none";
  if (idle) dom["instruction-text"].textContent = instructionText(path, s.trial_loops);
  if (dom.instruction.hidden === idle) dom.instruction.hidden = !idle;
}

// The connection's state in the corner; body data-link "live" lets the participant's page hide it
// while all is well.
function setStatus(text) {
  dom.status.textContent = text;
  document.body.dataset.link = text === "live" ? "live" : "other";
}

function onMessage(event) {
  const message = JSON.parse(event.data);
  if (message.type === "hello") {
    path = message.path;
    view = frameOf(path);
    trail = message.trail.map((p) => [p[0], p[1]]);
    setStatus("live");
  } else if (message.type === "path") {
    path = message.path;
    view = frameOf(path);
    trail = [];
  } else if (message.type === "state") {
    updates += 1;
    state = message;
    if (state.t - lastTrailT >= 1 / TRAIL_RATE) {
      trail.push([state.x[0], state.x[1]]);
      if (trail.length > TRAIL_SECONDS * TRAIL_RATE) trail.shift();
      lastTrailT = state.t;
    }
    showState(state);
  } else if (message.type === "error") {
    setStatus(message.message);
  }
}

function connect() {
  if (!sessionId) {
    setStatus("no session: open /feedback?session=ID (the link in the 3-D view)");
    return;
  }
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const auth = token ? `?token=${encodeURIComponent(token)}` : "";
  socket = new WebSocket(
    `${scheme}://${location.host}/ws/sessions/${encodeURIComponent(sessionId)}${auth}`,
  );
  socket.onmessage = onMessage;
  socket.onclose = (event) => {
    setStatus(`disconnected (${event.reason || event.code})`);
  };
}

function send(message) {
  if (socket && socket.readyState === WebSocket.OPEN) socket.send(JSON.stringify(message));
}

function pointerToWorld(event) {
  const rect = canvas.getBoundingClientRect();
  const ratio = canvas.width / rect.width;
  return toWorld((event.clientX - rect.left) * ratio, (event.clientY - rect.top) * ratio);
}

canvas.addEventListener("pointerdown", (event) => {
  if (!path) return;
  dragging = true;
  canvas.setPointerCapture(event.pointerId);
  const [x, y] = pointerToWorld(event);
  send({ type: "handle", x, y });
});
canvas.addEventListener("pointermove", (event) => {
  if (!dragging) return;
  const [x, y] = pointerToWorld(event);
  send({ type: "handle", x, y });
});
for (const name of ["pointerup", "pointercancel"]) {
  canvas.addEventListener(name, () => {
    if (!dragging) return;
    dragging = false;
    send({ type: "release" });
  });
}

// The canvas fills what the text under it leaves, which changes with the step shown.
new ResizeObserver(resize).observe(canvas);
resize();
connect();
requestAnimationFrame(draw);
