// pushlab page: embeds the viser dashboard, shows the live state, trials and downloads.
// Plain JS, no build step, nothing from a CDN. Every button here is an HTTP call of the API.
"use strict";

// Off loopback the server's token travels in an HttpOnly cookie (set once by /?token=...):
// this script never sees it, and every request and WebSocket below carries it.
const headers = { "content-type": "application/json" };

const $ = (id) => document.getElementById(id);

async function api(method, path, body) {
  const r = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  const text = await r.text();
  const data = text ? JSON.parse(text) : null;
  if (!r.ok) {
    const detail = data && data.detail;
    throw new Error(typeof detail === "string" ? detail : JSON.stringify(detail));
  }
  return data;
}

function say(text) { $("message").textContent = text; }

async function init() {
  const ui = await api("GET", "/api/ui");
  if (ui.browser_ui) {
    $("viser").src = ui.viser_path;  // on this server's own port
  } else {
    $("viser").hidden = true;
    $("no-viewer").hidden = false;
  }
  const robot = await api("GET", "/api/robot");
  $("robot").textContent = `${robot.name} · ${robot.mass_kg.toFixed(2)} kg`;
  connect();
  refreshTrials();
  setInterval(refreshTrials, 2000);
  refreshTuning();
  setInterval(refreshTuning, 5000);
}

function fmt(v, d = 3) { return v === null || v === undefined ? "–" : Number(v).toFixed(d); }

function connect() {
  const url = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws/telemetry`;
  const ws = new WebSocket(url);
  ws.onmessage = (ev) => {
    const s = JSON.parse(ev.data);
    const st = $("status");
    st.textContent = s.status;
    st.className = "pill " + s.status;
    $("numbers").textContent =
      `t ${fmt(s.time, 2)} s · CP ${fmt(s.cp_est && s.cp_est[0])}, ${fmt(s.cp_est && s.cp_est[1])} m · ` +
      `gains v${s.gains_version} · loop p99 ${fmt(s.loop.period_p99_ms, 2)} ms`;
    $("estop").textContent = s.estop ? "release e-stop" : "E-STOP";
    $("estop").dataset.engaged = s.estop ? "1" : "";
  };
  ws.onclose = () => { $("status").textContent = "disconnected"; setTimeout(connect, 1000); };
}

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

document.querySelectorAll("button[data-dir]").forEach((b) => b.addEventListener("click", async () => {
  try {
    await api("POST", "/api/push", { impulse_Ns: Number($("impulse").value), duration_s: Number($("duration").value),
      direction_deg: Number(b.dataset.dir) });
    say(`pushed ${b.textContent}`);
  } catch (e) { say(e.message); }
}));
$("trial").addEventListener("click", async () => {
  try { const t = await api("POST", "/api/trials", { seconds: 4 }); say(`trial ${t.id} recording`); }
  catch (e) { say(e.message); }
});
$("reset").addEventListener("click", async () => { try { await api("POST", "/api/reset"); say("reset"); } catch (e) { say(e.message); } });
$("estop").addEventListener("click", async () => {
  try { await api("POST", $("estop").dataset.engaged ? "/api/estop/release" : "/api/estop"); }
  catch (e) { say(e.message); }
});

init().catch((e) => say("could not load: " + e.message));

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
