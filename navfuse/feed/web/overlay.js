// navfuse live overlay: draws each `frame` message's primitives (navfuse.ar.overlay.primitives) over
// its image, as navfuse.ar.overlay.draw does with OpenCV, and shows the pose at the frame's time.
// Messages and their schemas: navfuse/feed/schema/*.v1.json.
"use strict";

const query = new URLSearchParams(location.search);
const token = query.get("token");
const withToken = (url) => token ? url + (url.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(token) : url;

const canvas = document.getElementById("overlay");
const ctx = canvas.getContext("2d");
const POSE_BUFFER_S = 30.0;
const CUBE_EDGES = [[0, 1], [1, 3], [3, 2], [2, 0], [4, 5], [5, 7], [7, 6], [6, 4], [0, 4], [1, 5], [2, 6], [3, 7]];
const HUD_STATE = { trusted: "trusted", probation: "probation", suspect: "SUSPECT", rejected: "SPOOFED" };

// What a test (or a curious user in the console) can read: counts and the last frame drawn.
const state = window.navfuse = { connected: false, poses: 0, events: 0, fixes: 0, framesReceived: 0,
                                 framesDrawn: 0, lastFrame: null, errors: [] };
let colours = null;
const poses = [];  // recent pose messages, in time order
let newestSeq = -1;

function rgb(name, alpha) {
  const c = colours[name];
  return alpha === undefined ? `rgb(${c[0]},${c[1]},${c[2]})` : `rgba(${c[0]},${c[1]},${c[2]},${alpha})`;
}

function line(a, b, colour, width, dashed) {
  ctx.strokeStyle = colour;
  ctx.lineWidth = width;
  ctx.setLineDash(dashed ? [8, 8] : []);
  ctx.beginPath();
  ctx.moveTo(a[0], a[1]);
  ctx.lineTo(b[0], b[1]);
  ctx.stroke();
  ctx.setLineDash([]);
}

function label(text, x, y, colour, size) {
  ctx.font = `${size}px sans-serif`;
  ctx.lineWidth = 3;
  ctx.strokeStyle = "black";
  ctx.strokeText(text, x, y);
  ctx.fillStyle = colour;
  ctx.fillText(text, x, y);
}

function drawPrimitives(p) {
  for (const leg of p.legs) {
    for (const s of leg.segments) line(s.a, s.b, rgb(leg.state), 2, s.hidden);
  }
  for (const w of p.waypoints) {
    ctx.strokeStyle = rgb(w.state);
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.arc(w.uv[0], w.uv[1], 6, 0, 2 * Math.PI);
    ctx.stroke();
  }
  for (const t of p.targets) {
    const col = t.reported ? "reported" : "unreported";
    ctx.fillStyle = rgb(col, 0.35);
    ctx.beginPath();
    ctx.arc(t.ground[0], t.ground[1], Math.max(3, Math.min(t.sphere_px, 400)), 0, 2 * Math.PI);
    ctx.fill();
    let at = [t.ground[0] + 8, t.ground[1] - 8];
    if (t.top) {
      line(t.ground, t.top, rgb(col), 2, t.hidden);
      for (const [i, j] of CUBE_EDGES) line(t.cube[i], t.cube[j], rgb(col), 1, t.hidden);
      at = [t.top[0] - 4 * t.label.length, Math.min(...t.cube.map((c) => c[1])) - 8];
    }
    label(t.label + (t.hidden ? " (hidden)" : ""), at[0], at[1], rgb(col + "_label"), 13);
    const e = t.ellipse;
    if (e.axes[0] >= 1.0) {
      ctx.strokeStyle = "white";
      ctx.lineWidth = 1;
      ctx.beginPath();
      ctx.ellipse(t.ground[0], t.ground[1], e.axes[0], Math.max(e.axes[1], 1), e.angle_deg * Math.PI / 180,
                  0, 2 * Math.PI);
      ctx.stroke();
    }
  }
  for (const a of p.arrows) {
    const col = rgb(a.reported ? "reported" : "unreported");
    const th = a.angle_deg * Math.PI / 180;
    const tail = [a.tip[0] - 22 * Math.cos(th), a.tip[1] - 22 * Math.sin(th)];
    line(tail, a.tip, col, 3, false);
    ctx.fillStyle = col;
    ctx.beginPath();
    ctx.moveTo(a.tip[0], a.tip[1]);
    for (const d of [2.6, -2.6]) ctx.lineTo(a.tip[0] - 10 * Math.cos(th + d / 6), a.tip[1] - 10 * Math.sin(th + d / 6));
    ctx.fill();
    label(a.label, tail[0] - 10, tail[1] - 6, "white", 11);
  }
}

function drawHud(lines) {
  if (!lines.length) return;
  ctx.fillStyle = "black";
  ctx.fillRect(4, 4, 246, 6 + 18 * lines.length);
  ctx.font = "12px monospace";
  ctx.fillStyle = "white";
  lines.forEach((s, i) => ctx.fillText(s, 10, 19 + 18 * i));
}

// The newest pose at or before t (the frame's own time, not the newest pose received).
function poseAt(t) {
  let best = null;
  for (const p of poses) {
    if (p.t <= t + 1e-9) best = p; else break;
  }
  return best;
}

function showPose(p) {
  const s = p.sigma_enu;
  document.getElementById("s-gnss").textContent = HUD_STATE[p.gnss_state] || p.gnss_state;
  document.getElementById("s-gnss").className = p.gnss_state;
  document.getElementById("s-err").textContent = (2.45 * Math.hypot(s[0], s[1]) / Math.SQRT2).toFixed(1) + " m";
  document.getElementById("s-pose").textContent = p.t.toFixed(3) + " s";
  document.getElementById("s-pos").textContent = `${p.lat.toFixed(6)}, ${p.lon.toFixed(6)}, ${p.alt.toFixed(1)} m`;
}

function onFrame(msg) {
  state.framesReceived += 1;
  if (msg.seq <= newestSeq) return;
  newestSeq = msg.seq;
  const img = new Image();
  img.onload = () => {
    if (msg.seq !== newestSeq) return;  // a newer frame came while this one loaded
    if (canvas.width !== msg.prims.width || canvas.height !== msg.prims.height) {
      canvas.width = msg.prims.width;
      canvas.height = msg.prims.height;
    }
    ctx.drawImage(img, 0, 0, canvas.width, canvas.height);
    drawPrimitives(msg.prims);
    const hud = Object.entries(msg.prims.hud || {}).map(([k, v]) => `${k}: ${v}`);
    const p = poseAt(msg.t);
    if (p) showPose(p);
    drawHud(hud);
    document.getElementById("s-frame").textContent = msg.t.toFixed(3) + " s";
    state.framesDrawn += 1;
    state.lastFrame = { t: msg.t, seq: msg.seq, pose_t: p ? p.t : null };
  };
  img.onerror = () => state.errors.push(`frame ${msg.seq}: image did not load`);
  img.src = withToken(msg.image);
}

function onEvent(msg) {
  state.events += 1;
  const div = document.getElementById("events");
  div.textContent = `${msg.t.toFixed(1)} s  ${msg.kind}  ${msg.detail || ""}\n` + div.textContent;
}

function onMessage(ev) {
  const msg = JSON.parse(ev.data);
  if (msg.type === "pose") {
    state.poses += 1;
    poses.push(msg);
    while (poses.length && poses[0].t < msg.t - POSE_BUFFER_S) poses.shift();
    if (newestSeq < 0) showPose(msg);
  } else if (msg.type === "frame") {
    onFrame(msg);
  } else if (msg.type === "event") {
    onEvent(msg);
  } else if (msg.type === "fix") {
    state.fixes += 1;
    document.getElementById("s-fix").textContent =
      `${msg.t.toFixed(1)} s ${msg.source}: ${msg.accepted ? "accepted" : msg.reason}`;
  } else if (msg.type === "error") {
    state.errors.push(msg.detail);
  }
}

function connect() {
  const ws = new WebSocket(withToken(`ws://${location.host}/feed`));
  ws.onopen = () => {
    state.connected = true;
    document.getElementById("s-feed").textContent = "live";
    ws.send(JSON.stringify({ type: "subscribe", kinds: ["pose", "event", "fix", "frame"], rate_hz: { pose: 20 } }));
  };
  ws.onmessage = onMessage;
  ws.onclose = () => {
    state.connected = false;
    document.getElementById("s-feed").textContent = "closed";
  };
}

fetch(withToken("/colours.json")).then((r) => r.json()).then((c) => { colours = c; connect(); })
  .catch((e) => state.errors.push("colours: " + e));
