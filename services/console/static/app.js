// intercept console: plain JavaScript, no build step, nothing fetched from outside this server.
"use strict";

const overlays = { blobs: true, robot: true, target: true, estimate: true, coverage: false };
const cameras = new Map(); // cam_id -> { el, img, canvas, info }
let lastState = null;
let currentTarget = null; // { target_id, cam_id, pixel }
let prior = null;

async function postJSON(url, body) {
  const r = await fetch(url, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
  const data = await r.json();
  if (!r.ok) throw new Error(data.error || r.statusText);
  return data;
}

function setStatus(text, cls) {
  const el = document.getElementById("goal-status");
  el.textContent = text;
  el.className = "goal-status " + (cls || "");
}

// A click's CSS position -> the pixel (u, v) in the camera's own resolution, pixel centres at integers.
function clickToPixel(ev, canvas, info) {
  const rect = canvas.getBoundingClientRect();
  const u = ((ev.clientX - rect.left) / rect.width) * info.width - 0.5;
  const v = ((ev.clientY - rect.top) / rect.height) * info.height - 0.5;
  return [u, v];
}

function ensureCamera(info) {
  let cam = cameras.get(info.cam_id);
  if (cam) { cam.info = info; return cam; }
  const el = document.createElement("div");
  el.className = "camera";
  el.dataset.cam = info.cam_id;
  el.innerHTML = `<div class="title"><span>${info.cam_id}</span><span class="meta"></span></div>
    <div class="frame"><img alt="live video of ${info.cam_id}"><canvas></canvas></div>`;
  document.getElementById("camera-grid").appendChild(el);
  document.getElementById("no-cameras").hidden = true;
  const img = el.querySelector("img");
  const canvas = el.querySelector("canvas");
  img.src = `/video/${encodeURIComponent(info.cam_id)}.mjpg`;
  cam = { el, img, canvas, info };
  canvas.addEventListener("click", async (ev) => {
    const [u, v] = clickToPixel(ev, canvas, cam.info);
    try {
      const t = await postJSON("/api/target", { cam_id: cam.info.cam_id, u, v });
      currentTarget = t;
      document.getElementById("cancel").disabled = false;
      setStatus(`Target ${t.target_id} sent: ${t.cam_id} pixel (${u.toFixed(0)}, ${v.toFixed(0)}) — waiting for a navigator…`);
    } catch (e) {
      setStatus(`Target not sent: ${e.message}`, "rejected");
    }
  });
  cameras.set(info.cam_id, cam);
  return cam;
}

function drawCamera(cam) {
  const { canvas, info } = cam;
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (!w || !info.width) return;
  canvas.width = w; canvas.height = h;
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, w, h);
  const sx = w / info.width, sy = h / info.height;
  const px = (u, v) => [(u + 0.5) * sx, (v + 0.5) * sy];
  if (overlays.coverage && info.coverage) {
    const c = info.coverage;
    for (let r = 0; r < c.rows; r++) for (let col = 0; col < c.cols; col++) {
      const q = c.quality[r * c.cols + col];
      ctx.fillStyle = q > 0 ? `rgba(63,167,255,${0.15 + 0.35 * q})` : "rgba(229,50,45,0.18)";
      ctx.fillRect(col * c.cell_px * sx, r * c.cell_px * sy, c.cell_px * sx, c.cell_px * sy);
    }
  }
  const det = info.detections;
  if (det) {
    for (const b of det.blobs) {
      const sightings = det.robots && det.robots.length ? det.robots : det.robot ? [det.robot] : [];
      const seen = sightings.find((s) => s.track_id === b.track_id);
      const isRobot = Boolean(seen);
      if (isRobot ? !overlays.robot : !overlays.blobs) continue;
      ctx.strokeStyle = isRobot ? (seen.confident ? "#7bd88f" : "#ffcc66") : "#ff8a80";
      ctx.lineWidth = 2;
      ctx.strokeRect(b.bbox[0] * sx, b.bbox[1] * sy, b.bbox[2] * sx, b.bbox[3] * sy);
      const [cx, cy] = px(b.contact[0], b.contact[1]);
      ctx.fillStyle = ctx.strokeStyle;
      ctx.beginPath(); ctx.arc(cx, cy, 3, 0, 2 * Math.PI); ctx.fill();
      const label = isRobot ? `${seen.robot_id || "robot"} ${(seen.confidence * 100).toFixed(0)}%` : `#${b.track_id}`;
      ctx.fillText(label, b.bbox[0] * sx, b.bbox[1] * sy - 3);
    }
  }
  if (overlays.estimate) {
    for (const [robot, p] of Object.entries(info.robot_pixels || {})) {
      if (!p) continue;
      const [x, y] = px(p[0], p[1]);
      ctx.strokeStyle = "#3fa7ff"; ctx.lineWidth = 2;
      ctx.beginPath(); ctx.arc(x, y, 9, 0, 2 * Math.PI); ctx.stroke();
      ctx.fillStyle = "#3fa7ff"; ctx.fillText(robot, x + 11, y + 4);
    }
  }
  if (overlays.target && currentTarget && currentTarget.cam_id === info.cam_id) {
    const [x, y] = px(currentTarget.pixel[0], currentTarget.pixel[1]);
    ctx.strokeStyle = "#ffffff"; ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(x - 10, y); ctx.lineTo(x + 10, y); ctx.moveTo(x, y - 10); ctx.lineTo(x, y + 10); ctx.stroke();
  }
  cam.el.querySelector(".meta").textContent = `${info.width}×${info.height} · frame ${info.seq}`;
}

function drawMap(state) {
  const canvas = document.getElementById("map");
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (!prior) { ctx.fillStyle = "#8a93a0"; ctx.fillText("no prior map configured", 10, 20); return; }
  const [x0, y0, x1, y1] = prior.bounds;
  const pad = 10;
  const s = Math.min((canvas.width - 2 * pad) / (x1 - x0), (canvas.height - 2 * pad) / (y1 - y0));
  const toPx = (x, y) => [pad + (x - x0) * s, canvas.height - pad - (y - y0) * s];
  // Each camera's covered floor.
  const colors = ["rgba(63,167,255,0.25)", "rgba(123,216,143,0.25)", "rgba(255,204,102,0.25)", "rgba(200,140,255,0.25)"];
  state.cameras.forEach((cam, i) => {
    ctx.fillStyle = colors[i % colors.length];
    for (const [cx, cy] of cam.floor_cells) {
      const [a, b] = toPx(cx * state.floor_cell_m, (cy + 1) * state.floor_cell_m);
      ctx.fillRect(a, b, state.floor_cell_m * s, state.floor_cell_m * s);
    }
  });
  ctx.strokeStyle = "#c8c8c8"; ctx.lineWidth = 2;
  for (const [ax, ay, bx, by] of prior.segments) {
    const [a, b] = toPx(ax, ay), [c, d] = toPx(bx, by);
    ctx.beginPath(); ctx.moveTo(a, b); ctx.lineTo(c, d); ctx.stroke();
  }
  for (const parts of Object.values(state.particles)) {
    ctx.fillStyle = "rgba(255,138,128,0.6)";
    for (const [x, y] of parts) { const [a, b] = toPx(x, y); ctx.fillRect(a - 1, b - 1, 2, 2); }
  }
  for (const [robot, nav] of Object.entries(state.nav)) {
    if (nav.path && nav.path.length) {
      ctx.strokeStyle = "#7bd88f"; ctx.lineWidth = 1.5; ctx.beginPath();
      nav.path.forEach(([x, y], i) => { const [a, b] = toPx(x, y); i ? ctx.lineTo(a, b) : ctx.moveTo(a, b); });
      ctx.stroke();
    }
    if (nav.goal) {
      const [a, b] = toPx(nav.goal.x_m, nav.goal.y_m);
      ctx.strokeStyle = "#ffffff"; ctx.beginPath(); ctx.arc(a, b, 6, 0, 2 * Math.PI); ctx.stroke();
    }
  }
  for (const [robot, p] of Object.entries(state.poses)) {
    const [a, b] = toPx(p.x_m, p.y_m);
    ctx.fillStyle = p.converged ? "#3fa7ff" : "#ffcc66";
    ctx.beginPath(); ctx.arc(a, b, 0.25 * s, 0, 2 * Math.PI); ctx.fill();
    ctx.strokeStyle = "#000"; ctx.beginPath(); ctx.moveTo(a, b);
    ctx.lineTo(a + Math.cos(p.theta_rad) * 0.35 * s, b - Math.sin(p.theta_rad) * 0.35 * s); ctx.stroke();
    ctx.fillStyle = "#e6e6e6"; ctx.fillText(robot, a + 0.3 * s, b);
  }
}

function renderPanels(state) {
  const robots = document.getElementById("robots");
  const ids = new Set([...Object.keys(state.poses), ...Object.keys(state.nav)]);
  robots.innerHTML = "";
  robots.classList.toggle("muted", ids.size === 0);
  if (!ids.size) robots.textContent = "No pose yet.";
  for (const id of ids) {
    const p = state.poses[id], n = state.nav[id];
    const div = document.createElement("div");
    div.textContent = `${id}: ` + (p ? `(${p.x_m.toFixed(2)}, ${p.y_m.toFixed(2)}) m, ${p.converged ? "localized" : "localizing"} ${(p.confidence * 100).toFixed(0)}%` : "no pose")
      + (n ? ` · ${n.mode}` + (n.remaining_m != null ? `, ${n.remaining_m.toFixed(1)} m to go` : "") : "");
    robots.appendChild(div);
  }
  const tbody = document.querySelector("#services tbody");
  tbody.innerHTML = "";
  for (const s of state.services) {
    const h = s.health;
    const tr = document.createElement("tr");
    const status = !s.alive ? "gone" : h ? h.status : "alive";
    tr.className = !s.alive ? "dead" : h ? h.status : "";
    tr.innerHTML = `<td>${s.service}</td><td>${s.id}</td><td>${status}</td><td class="num">${h ? h.received : ""}</td><td class="num">${h ? h.dropped : ""}</td><td class="num">${h ? h.errors : ""}</td>`;
    tbody.appendChild(tr);
  }
  const events = document.getElementById("events");
  events.innerHTML = "";
  for (const e of state.events.slice(0, 100)) {
    const li = document.createElement("li");
    li.className = e.severity;
    li.textContent = `${new Date(e.stamp_ns / 1e6).toLocaleTimeString()} ${e.kind} · ${e.service}/${e.instance_id}: ${e.text}`;
    events.appendChild(li);
  }
  if (currentTarget) {
    const ev = state.events.find((e) => e.target_id === currentTarget.target_id);
    if (ev) {
      const cls = { goal_accepted: "accepted", goal_rejected: "rejected", goal_reached: "reached", goal_aborted: "rejected", goal_held: "held" }[ev.kind];
      const nav = ev.robot_id && state.nav[ev.robot_id];
      const progress = ev.kind === "goal_accepted" && nav && nav.remaining_m != null ? ` — ${nav.remaining_m.toFixed(1)} m to go` : "";
      setStatus(`Target ${currentTarget.target_id}: ${ev.kind.replace("goal_", "")} — ${ev.text}${progress}`, cls);
    }
  }
}

async function poll() {
  try {
    const r = await fetch("/api/state", { cache: "no-store" });
    lastState = await r.json();
    for (const info of lastState.cameras) if (info.width) ensureCamera(info);
    for (const cam of cameras.values()) {
      const info = lastState.cameras.find((c) => c.cam_id === cam.info.cam_id);
      if (info) cam.info = info;
      drawCamera(cam);
    }
    drawMap(lastState);
    renderPanels(lastState);
  } catch (e) {
    setStatus(`Console unreachable: ${e.message}`, "rejected");
  }
  setTimeout(poll, 200);
}

async function loadMap() {
  const r = await fetch("/api/map");
  if (r.ok) prior = await r.json();
}

document.querySelectorAll("[data-overlay]").forEach((box) => {
  overlays[box.dataset.overlay] = box.checked;
  box.addEventListener("change", () => { overlays[box.dataset.overlay] = box.checked; });
});
document.getElementById("estop").addEventListener("click", async () => {
  const m = await postJSON("/api/estop", { engaged: true, robot_id: "*" });
  document.getElementById("estop").classList.add("engaged");
  setStatus(`E-STOP engaged for ${m.robot_id === "*" ? "all robots" : m.robot_id}`, "rejected");
});
document.getElementById("estop-clear").addEventListener("click", async () => {
  await postJSON("/api/estop", { engaged: false, robot_id: "*" });
  document.getElementById("estop").classList.remove("engaged");
  setStatus("E-stop released");
});
document.getElementById("cancel").addEventListener("click", async () => {
  if (!currentTarget) return;
  await postJSON("/api/cancel", { target_id: currentTarget.target_id, cam_id: currentTarget.cam_id });
  setStatus(`Target ${currentTarget.target_id} cancelled`);
  currentTarget = null;
  document.getElementById("cancel").disabled = true;
});

loadMap().finally(poll);
