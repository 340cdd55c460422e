// pushlab page: the one status line, the e-stop, pushes, trials, gain sliders, plots and
// events; the viser frame shows the 3D view and the set-up controls.
// Plain JS, no build step, nothing from a CDN. Every control here is an HTTP call of the API.
"use strict";

// Off loopback the server's token travels in an HttpOnly cookie (set once by /?token=...):
// this script never sees it, and every request and WebSocket below carries it.
const headers = { "content-type": "application/json" };

const $ = (id) => document.getElementById(id);

async function api(method, path, body) {
  const r = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  const text = await r.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch (e) { data = { detail: text }; }
  if (!r.ok) {
    const detail = data && data.detail;
    throw new Error(`${method} ${path}: ${r.status} ${typeof detail === "string" ? detail : JSON.stringify(detail)}`);
  }
  return data;
}

function say(text, isError = false) {
  const m = $("message");
  m.textContent = text;
  m.className = "message" + (isError ? " error" : "");
}

async function act(what, fn) {
  try { const out = await fn(); say(what); return out; } catch (e) { say(e.message, true); return null; }
}

function fmt(v, d = 3) { return v === null || v === undefined ? "–" : Number(v).toFixed(d); }

// -- the one status line -------------------------------------------------------------------------
const pushlab = { state: null, connected: false, lastFall: null, plots: {}, gainLatencyMs: [] };
window.pushlab = pushlab;

function statusOf(s) {
  if (!pushlab.connected || !s) return ["disconnected", "disconnected: reconnecting…"];
  if (s.status === "halted") return ["halted", "halted" + (s.error ? `: ${s.error}` : "")];
  if (s.estop) return ["estop", "e-stop engaged"];
  if (s.status === "sensor fault") return ["fault", "sensor fault" + (s.error ? `: ${s.error}` : "")];
  if (s.armed === false) return ["disarmed", "disarmed (torque off)"];
  if (s.status === "fell" || s.fallen) return ["fell", "fell" + (pushlab.lastFall ? `: ${pushlab.lastFall}` : "")];
  if (s.status === "recovering") return ["recovering", "recovering"];
  return ["standing", s.status || "standing"];
}

function showStatus() {
  const s = pushlab.state;
  const [kind, text] = statusOf(s);
  const st = $("status");
  st.textContent = text;
  st.className = "status " + kind;
  st.dataset.state = kind;
  const b = $("estop");
  const engaged = !!(s && s.estop);
  b.textContent = engaged ? "release e-stop" : "E-STOP";
  b.setAttribute("aria-label", engaged ? "release e-stop" : "E-STOP");
  b.className = engaged ? "estop engaged" : "estop";
  b.dataset.engaged = engaged ? "1" : "";
  if (s) {
    $("numbers").textContent = `t ${fmt(s.time, 2)} s · ${s.backend} · gains v${s.gains_version} · ` +
      `loop p99 ${fmt(s.loop && s.loop.period_p99_ms, 2)} ms` + (s.trial ? ` · trial ${s.trial.id} ${s.trial.status}` : "");
  }
}

// -- plots ------------------------------------------------------------------------------------------
const PLOT_KEYS = ["cp_est", "cp_true", "cop", "cmp_est", "cp_ref"];
const SERIES = [
  { key: "cp_est", label: "CP est", color: "#e63c3c", width: 2 },
  { key: "cp_true", label: "CP true", color: "#781414", dash: [4, 3] },
  { key: "cop", label: "CoP", color: "#1e6ee6" },
  { key: "cmp_est", label: "CMP est", color: "#f0a014" },
  { key: "cp_ref", label: "CP ref", color: "#28a028" },
];
const buffers = { x: new SampleBuffer(PLOT_KEYS), y: new SampleBuffer(PLOT_KEYS) };

function addSample(time, sample, version) {
  for (const [axis, i] of [["x", 0], ["y", 1]]) {
    const v = {};
    for (const k of PLOT_KEYS) v[k] = sample[k] ? sample[k][i] : null;
    buffers[axis].push(time, v, version);
  }
}

async function backfill() {
  // The last 5 s from the server, so a page opened late draws at once.
  try {
    const tel = await api("GET", "/api/telemetry?seconds=5&format=json");
    const c = Object.fromEntries(tel.columns.map((name, i) => [name, i]));
    for (const axis of ["x", "y"]) buffers[axis].clear();
    for (const r of tel.rows) {
      const sample = {};
      for (const k of PLOT_KEYS) sample[k] = [r[c[`${k}_x`]], r[c[`${k}_y`]]];
      addSample(r[c.t], sample, r[c.gains_version]);
    }
  } catch (e) { /* the stream fills the plots anyway */ }
}

const PLOT_HZ = 15; // enough for a human eye; the 3D view beside it needs the CPU more
function drawPlots() {
  for (const axis of ["x", "y"]) pushlab.plots[axis].draw(buffers[axis]);
  setTimeout(() => requestAnimationFrame(drawPlots), 1000 / PLOT_HZ);
}

// -- the stream -------------------------------------------------------------------------------------
function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws/telemetry`);
  ws.onopen = () => { pushlab.connected = true; backfill(); };
  ws.onmessage = (ev) => {
    const s = JSON.parse(ev.data);
    const before = pushlab.state;
    pushlab.state = s;
    if (typeof s.time === "number" && s.cp_est) addSample(s.time, s, s.gains_version);
    if (s.gains) showGains(s.gains, s.gains_version);
    if (before && before.status !== s.status && s.status === "fell") refreshEvents();
    showStatus();
  };
  ws.onclose = () => { pushlab.connected = false; showStatus(); setTimeout(connect, 1000); };
}

// -- gains ------------------------------------------------------------------------------------------
const sliders = {}; // "key.field" -> {input, out, dragging}
let gainsShown = -1;

function buildGains(robot, gains) {
  const box = $("gains");
  box.innerHTML = "";
  for (const g of robot.groups) {
    for (const field of ["kp", "kd"]) {
      const name = `${g.key.replace(".", " ")} ${field}`; // "sagittal ankle kp"
      const row = document.createElement("label");
      row.className = "gain";
      const input = document.createElement("input");
      Object.assign(input, { type: "range", min: g[field].min, max: g[field].max,
        step: g[field].max / 400, value: gains[g.key][field] });
      input.setAttribute("aria-label", name);
      const out = document.createElement("output");
      out.textContent = fmt(gains[g.key][field], 3);
      row.append(Object.assign(document.createElement("span"), { textContent: name }), input, out);
      box.appendChild(row);
      const entry = { input, out, dragging: false, pending: null, sending: false };
      sliders[`${g.key}.${field}`] = entry;
      input.addEventListener("pointerdown", () => { entry.dragging = true; });
      input.addEventListener("pointerup", () => { entry.dragging = false; });
      input.addEventListener("input", () => {
        out.textContent = fmt(Number(input.value), 3);
        entry.movedAt = performance.now();
        sendGain(entry, g.key, field, Number(input.value));
      });
    }
  }
}

async function sendGain(entry, key, field, value) {
  // At most one request in flight per slider; the newest value always goes last.
  entry.pending = value;
  if (entry.sending) return;
  entry.sending = true;
  try {
    while (entry.pending !== null) {
      const v = entry.pending;
      const movedAt = entry.movedAt;
      entry.pending = null;
      // The PATCH is answered once the control loop runs the new gains: from then on
      // GET /api/gains has them. The time from the move to that answer is kept for the curious.
      try {
        await api("PATCH", "/api/gains", { [key]: { [field]: v } });
        pushlab.gainLatencyMs.push(performance.now() - movedAt);
      } catch (e) { say(e.message, true); }
    }
  } finally { entry.sending = false; }
}

function showGains(gains, version) {
  if (version < gainsShown) return;
  gainsShown = version;
  for (const [key, value] of Object.entries(gains)) {
    for (const field of ["kp", "kd"]) {
      const e = sliders[`${key}.${field}`];
      if (!e || e.dragging || e.sending) continue;
      if (Math.abs(Number(e.input.value) - value[field]) > 1e-9) e.input.value = value[field];
      e.out.textContent = fmt(value[field], 3);
    }
  }
}

// -- events -----------------------------------------------------------------------------------------
let eventsSince = 0;
async function refreshEvents() {
  try {
    const events = await api("GET", `/api/events?since=${eventsSince}`);
    const list = $("events");
    for (const e of events) {
      eventsSince = Math.max(eventsSince, e.wall_time);
      if (e.kind === "fall") pushlab.lastFall = e.message;
      if (e.kind === "reset") pushlab.lastFall = null;
      const li = document.createElement("li");
      li.className = "event " + e.kind;
      li.textContent = `${fmt(e.time, 1)} s · ${e.kind}: ${e.message}`;
      list.prepend(li);
    }
    while (list.children.length > 30) list.lastChild.remove();
    if (events.length) showStatus();
  } catch (e) { /* try again on the next tick */ }
}

// -- the 3D view in a browser without a GPU ---------------------------------------------------------
// The viser frame shares this page's main thread (same origin, one renderer process). Where WebGL
// is drawn in software (SwiftShader, llvmpipe: a headless browser, a remote desktop) one frame of
// the 3D view takes 100-200 ms of that thread on two cores, so a slider's input event and the
// answer to its PATCH wait behind it: 0.5-1.9 s from a key press to the PATCH answered. With the
// view capped at SOFTWARE_3D_FPS: 20-46 ms (docs/benchmarks.md, "The dashboard's latency").
const SOFTWARE_3D_FPS = 5;

function softwareWebGL() {
  try {
    const gl = document.createElement("canvas").getContext("webgl");
    if (!gl) return true;
    const info = gl.getExtension("WEBGL_debug_renderer_info");
    const renderer = String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
    const lose = gl.getExtension("WEBGL_lose_context");
    if (lose) lose.loseContext();
    pushlab.webglRenderer = renderer;
    return /swiftshader|llvmpipe|softpipe|software/i.test(renderer);
  } catch (e) { return false; }
}

function capViewFrames() {
  // The frame's own requestAnimationFrame, wrapped: a frame is drawn at most every 1/fps s.
  // Every callback of a frame that is drawn runs (they share its timestamp), so none of the
  // view's several loops starves behind another. Installed on each load of the frame; the
  // checkbox turns it off and on.
  const w = $("viser").contentWindow;
  if (!w || w.__pushlabRaf) return;
  const raf = w.requestAnimationFrame.bind(w);
  w.__pushlabRaf = raf;
  let last = 0;
  const capped = (cb) => raf((t) => {
    const fps = pushlab.view3dFps;
    if (!fps || t === last || t - last >= 1000 / fps - 2) { last = t; cb(t); } else capped(cb);
  });
  w.requestAnimationFrame = capped;
}

function setUpViewCap() {
  pushlab.view3dFps = null;
  if (!softwareWebGL()) return;
  pushlab.view3dFps = SOFTWARE_3D_FPS;
  const box = $("cap3d");
  box.checked = true;
  $("cap3d-row").hidden = false;
  box.addEventListener("change", () => { pushlab.view3dFps = box.checked ? SOFTWARE_3D_FPS : null; });
  $("viser").addEventListener("load", capViewFrames);
}

// -- start ------------------------------------------------------------------------------------------
async function init() {
  pushlab.plots.x = new TimePlot($("plot-x"), $("legend-x"), SERIES, { seconds: 5 });
  pushlab.plots.y = new TimePlot($("plot-y"), $("legend-y"), SERIES, { seconds: 5 });
  const ui = await api("GET", "/api/ui");
  setUpViewCap();
  if (ui.viser_path) {
    $("viser").src = ui.viser_path; // on this server's own port
  } else {
    $("viser").hidden = true;
    $("no-viewer").hidden = false;
  }
  const [robot, gains] = await Promise.all([api("GET", "/api/robot"), api("GET", "/api/gains")]);
  $("robot").textContent = `${robot.name} · ${robot.mass_kg.toFixed(2)} kg`;
  buildGains(robot, gains.gains);
  connect();
  requestAnimationFrame(drawPlots);
  refreshEvents();
  setInterval(refreshEvents, 1000);
  refreshTrials();
  setInterval(refreshTrials, 2000);
  refreshTuning();
  setInterval(refreshTuning, 5000);
}

document.querySelectorAll("button[data-dir]").forEach((b) => b.addEventListener("click", () =>
  act(`pushed ${b.textContent}`, () => api("POST", "/api/push", { impulse_Ns: Number($("impulse").value),
    duration_s: Number($("duration").value), direction_deg: Number(b.dataset.dir) }))));
$("trial").addEventListener("click", () => act("trial recording", () => api("POST", "/api/trials", { seconds: 4 })));
$("reset").addEventListener("click", () => act("reset", () => api("POST", "/api/reset")));
$("estop").addEventListener("click", () => act($("estop").dataset.engaged ? "e-stop released" : "e-stop engaged",
  () => api("POST", $("estop").dataset.engaged ? "/api/estop/release" : "/api/estop")));

init().catch((e) => say("could not load: " + e.message, true));

async function refreshTrials() {
  try {
    const trials = await api("GET", "/api/trials");
    const body = $("trials").querySelector("tbody");
    body.innerHTML = "";
    for (const t of trials.slice(-15).reverse()) {
      const tr = document.createElement("tr");
      const ok = t.recovered;
      const push = (t.pushes || []).map((p) => `${fmt(p.impulse_Ns, 2)} N·s @${p.direction_deg}°`).join(", ");
      const cells = [t.id, t.status !== "done" ? t.status : ok ? "recovered" : "fell/not recovered",
        fmt(t.max_cp_error_m), fmt(t.settle_time_s, 2), push || "–"];
      cells.forEach((c, i) => {
        const td = document.createElement("td");
        td.textContent = c;
        if (i === 1 && t.status === "done") td.className = ok ? "ok" : "bad";
        tr.appendChild(td);
      });
      body.appendChild(tr);
    }
  } catch (e) { /* the next refresh will tell */ }
}

// Recovery map: impulse (rows) x direction (columns) with the live gains, each cell one
// headless push test in its own simulation (POST /api/recovery-map).
const DIR_NAMES = { 0: "fwd", 90: "left", 180: "back", 270: "right" };
$("map-run").addEventListener("click", async () => {
  $("map-note").textContent = "running push tests…";
  $("map-run").disabled = true;
  try {
    const m = await api("POST", "/api/recovery-map", {});
    const tbody = $("recovery-map").querySelector("tbody");
    tbody.innerHTML = "";
    const head = document.createElement("tr");
    head.innerHTML = "<th>N·s</th>" + m.directions_deg.map((d) => `<th>${DIR_NAMES[d] || d + "°"}</th>`).join("");
    tbody.appendChild(head);
    for (const j of [...m.impulses_Ns].reverse()) {
      const tr = document.createElement("tr");
      tr.innerHTML = `<th>${j.toFixed(2)}</th>` + m.directions_deg.map((d) => {
        const c = m.cells.find((x) => x.direction_deg === d && x.impulse_Ns === j);
        const title = c.recovered ? `recovered, settles in ${fmt(c.settle_time_s, 2)} s` : `fell at ${fmt(c.fell_at_s, 2)} s`;
        return `<td class="cell ${c.recovered ? "ok" : "bad"}" title="${title}"></td>`;
      }).join("");
      tbody.appendChild(tr);
    }
    const n = m.cells.filter((c) => c.recovered).length;
    $("map-note").textContent = `${n}/${m.cells.length} recovered · gains v${m.gains_version}`;
  } catch (e) {
    $("map-note").textContent = e.message;
  } finally {
    $("map-run").disabled = false;
  }
});

// Tuning progress: the studies of pushlab tune, best score so far after each trial.
function sparkline(values) {
  if (values.length < 2) return "";
  const w = 300, h = 40, lo = Math.min(...values), hi = Math.max(...values), span = hi - lo || 1;
  const pts = values.map((v, i) => `${(i / (values.length - 1)) * w},${h - 2 - ((v - lo) / span) * (h - 4)}`).join(" ");
  return `<svg width="${w}" height="${h}" viewBox="0 0 ${w} ${h}"><polyline fill="none" stroke="#2563eb" stroke-width="1.5" points="${pts}"/></svg>`;
}

async function refreshTuning() {
  try {
    const t = await api("GET", "/api/tuning");
    if (!t.studies.length) return;
    $("tuning").innerHTML = t.studies.map((s) => `<div class="study" data-study="${s.study}">
      <b>${s.study}</b>: ${s.complete} trials done${s.running ? `, ${s.running} running` : ""} ·
      best ${fmt(s.best_value, 3)} (trial ${s.best_trial ?? "–"}) · preset <code>${s.preset || "–"}</code>
      ${sparkline(s.best_so_far)}</div>`).join("");
  } catch (e) { /* the storage may be busy; try again on the next tick */ }
}
