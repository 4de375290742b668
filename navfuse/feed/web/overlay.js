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

const STATE_CSS = { trusted: "#66cc66", probation: "#ffcc33", suspect: "#ff9933", rejected: "#ff4444" };

// What a test (or a curious user in the console) can read: counts, the last frame drawn, the map's view.
const state = window.navfuse = { connected: false, poses: 0, events: 0, fixes: 0, framesReceived: 0,
                                 framesDrawn: 0, lastFrame: null, errors: [], mapDrawn: 0, mapView: null };
const track = [];  // {t, e, n, s} every 0.5 s of pose: the map drawn while no frame has come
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

// A "nice" grid step (1, 2 or 5 x 10^k m) giving at least four lines over `span` metres.
function gridStep(span) {
  const raw = span / 4;
  const k = Math.pow(10, Math.floor(Math.log10(raw)));
  return [5, 2, 1].map((m) => m * k).find((s) => s <= raw) || k;
}

// Without camera frames: the track from above on a metric grid (east right, north up), coloured by the GNSS
// state, the newest position with its 95 % circle. Canvas pixel of (e, n): x = x0 + (e - e0) * scale,
// y = y0 - (n - n0) * scale (state.mapView holds e0, n0, x0, y0, scale).
function drawMap(p) {
  const W = canvas.width, H = canvas.height;
  const es = track.map((q) => q.e).concat([p.enu[0]]), ns = track.map((q) => q.n).concat([p.enu[1]]);
  const r95 = 2.45 * Math.hypot(p.sigma_enu[0], p.sigma_enu[1]) / Math.SQRT2;
  const e0 = (Math.min(...es) + Math.max(...es)) / 2, n0 = (Math.min(...ns) + Math.max(...ns)) / 2;
  const span = Math.max(100, 1.3 * (Math.max(...es) - Math.min(...es)), 1.3 * (Math.max(...ns) - Math.min(...ns)) * W / H,
                        2.6 * r95);
  const scale = W / span, x0 = W / 2, y0 = H / 2;
  const px = (e, n) => [x0 + (e - e0) * scale, y0 - (n - n0) * scale];
  ctx.fillStyle = "#0b1a12";
  ctx.fillRect(0, 0, W, H);
  const step = gridStep(span);
  for (let e = Math.ceil((e0 - W / 2 / scale) / step) * step; e <= e0 + W / 2 / scale; e += step) {
    line(px(e, n0 + H / scale), px(e, n0 - H / scale), "#2a4a3a", 1, false);
  }
  for (let n = Math.ceil((n0 - H / 2 / scale) / step) * step; n <= n0 + H / 2 / scale; n += step) {
    line(px(e0 - W / scale, n), px(e0 + W / scale, n), "#2a4a3a", 1, false);
  }
  for (let i = 1; i < track.length; i++) {
    line(px(track[i - 1].e, track[i - 1].n), px(track[i].e, track[i].n), STATE_CSS[track[i].s] || "#aaaaaa", 2, false);
  }
  const [cx, cy] = px(p.enu[0], p.enu[1]);
  ctx.strokeStyle = STATE_CSS[p.gnss_state] || "#aaaaaa";
  ctx.lineWidth = 1.5;
  ctx.beginPath();
  ctx.arc(cx, cy, Math.max(r95 * scale, 2), 0, 2 * Math.PI);
  ctx.stroke();
  ctx.fillStyle = "#ffffff";
  ctx.beginPath();
  ctx.arc(cx, cy, 4, 0, 2 * Math.PI);
  ctx.fill();
  label(`grid ${step} m`, 10, H - 12, "#cccccc", 12);
  label("N \u2191", W - 40, 20, "#cccccc", 13);
  drawHud([`no camera frames: the track from above`, `GNSS ${HUD_STATE[p.gnss_state] || p.gnss_state}`,
           `95 % radius ${r95.toFixed(1)} m`]);
  state.mapView = { e0, n0, x0, y0, scale, step, pose: [p.enu[0], p.enu[1]], track: track.map((q) => [q.e, q.n, q.s]) };
  state.mapDrawn += 1;
}

let mapQueued = false;
function onPoseForMap(p) {
  if (!track.length || p.t - track[track.length - 1].t >= 0.5) {
    track.push({ t: p.t, e: p.enu[0], n: p.enu[1], s: p.gnss_state });
    if (track.length > 20000) track.splice(0, 10000);
  }
  if (newestSeq < 0 && !mapQueued) {
    mapQueued = true;
    requestAnimationFrame(() => { mapQueued = false; if (newestSeq < 0) drawMap(poses[poses.length - 1]); });
  }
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
    onPoseForMap(msg);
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
