"use strict";
// softgrasp operator console: plain JavaScript, no build step, no external resources.
// The bearer token lives in sessionStorage (closed tab = logged out); every call sends it as a header.

const API = "/api/v1";
const COLORS = { F1: "#2463eb", F2: "#8b3fd9", A: "#d98a00" };
const main = document.getElementById("main");
const streams = new Set();

function token() { return sessionStorage.getItem("softgrasp.token"); }
function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
    else if (value === true) node.setAttribute(key, "");
    else if (value !== false && value !== null && value !== undefined) node.setAttribute(key, value);
  }
  for (const child of children.flat()) node.append(child instanceof Node ? child : document.createTextNode(String(child)));
  return node;
}
function svgEl(tag, attrs = {}) {
  const node = document.createElementNS("http://www.w3.org/2000/svg", tag);
  for (const [key, value] of Object.entries(attrs)) node.setAttribute(key, value);
  return node;
}
function fmt(value, digits = 3) { return typeof value === "number" ? Number(value.toPrecision(digits)).toString() : String(value); }
function state(name) { return el("span", { class: `state ${name}`, "data-state": name }, name); }
function banner(message, kind = "") {
  const node = document.getElementById("banner");
  node.textContent = message; node.className = kind; node.hidden = !message;
}

class ApiError extends Error { constructor(status, detail) { super(detail); this.status = status; } }

async function api(path, { method = "GET", body, headers = {} } = {}) {
  const init = { method, headers: { ...headers } };
  if (token()) init.headers.Authorization = `Bearer ${token()}`;
  if (body !== undefined) { init.headers["Content-Type"] = "application/json"; init.body = JSON.stringify(body); }
  const response = await fetch(API + path, init);
  if (response.status === 401 && path !== "/auth/token") { sessionStorage.removeItem("softgrasp.token"); route(); }
  const text = await response.text();
  const data = text ? JSON.parse(text) : null;
  if (!response.ok) throw new ApiError(response.status, (data && data.detail) || response.statusText);
  return data;
}

// Server-sent events over fetch (EventSource cannot send the Authorization header).
async function stream(path, onEvent) {
  const controller = new AbortController();
  streams.add(controller);
  try {
    const response = await fetch(API + path, { headers: { Authorization: `Bearer ${token()}` }, signal: controller.signal });
    if (!response.ok) throw new ApiError(response.status, response.statusText);
    const reader = response.body.getReader();
    const decoder = new TextDecoder();
    let buffer = "";
    for (;;) {
      const { done, value } = await reader.read();
      if (done) break;
      buffer += decoder.decode(value, { stream: true });
      let end;
      while ((end = buffer.indexOf("\n\n")) >= 0) {
        const chunk = buffer.slice(0, end); buffer = buffer.slice(end + 2);
        const data = chunk.split("\n").filter((l) => l.startsWith("data: ")).map((l) => l.slice(6)).join("\n");
        if (data) onEvent(JSON.parse(data));
      }
    }
  } catch (error) {
    if (error.name !== "AbortError") banner(`live progress lost: ${error.message}`, "error");
  } finally { streams.delete(controller); }
}
function closeStreams() { for (const controller of streams) controller.abort(); streams.clear(); }

function randomKey() {
  if (crypto.randomUUID) return crypto.randomUUID();
  return Array.from(crypto.getRandomValues(new Uint8Array(16)), (b) => b.toString(16).padStart(2, "0")).join("");
}

// ---- STOP: always visible, logged in or not (it is the safe direction); Esc anywhere presses it ----
// A stop latches the rig: every new execution is refused until an operator clears it with a reason.
// The latch is shown in #latch (under the header, on every page) for as long as it is engaged.
let me = null;  // the logged-in user (GET /auth/me), for the role checks of the latch's "Clear stop…"
const OPERATOR_ROLES = ["operator", "admin"];
const latchArea = document.getElementById("latch");
let latchRecord = { engaged: false };  // the latch as last seen
let latchKey = null;  // what #latch shows; a refresh that changes nothing keeps it (and an open clear form) as it is

// STOP goes to its own port (its own listener and threads, not queued behind the console's requests);
// POST /api/v1/stop on this port is the fallback when that port cannot be reached.
let stopLaneUrl = null;
fetch("/api/v1/stop/lane").then((r) => r.ok ? r.json() : {}).then((lane) => { stopLaneUrl = lane.url || null; }).catch(() => {});

async function sendStop() {
  if (stopLaneUrl) {
    try {
      const response = await fetch(stopLaneUrl, { method: "POST", headers: token() ? { Authorization: `Bearer ${token()}` } : {} });
      if (response.ok) return await response.json();
    } catch (error) { /* unreachable: fall back to the console's own route */ }
  }
  return api("/stop", { method: "POST" });  // sends the token when there is one; needs none
}

async function stopEverything() {
  try {
    const result = await sendStop();
    const ids = result.stopped_execution_ids;
    banner(`${ids.length ? `STOP sent: execution ${ids.join(", ")} stopped` : "STOP sent: nothing was executing"}${result.devices_stopped ? "" : " — the devices did not confirm the stop, check the rig"}`,
      result.devices_stopped ? "ok" : "error");
    if (!token()) showLatch({ engaged: true, stop_id: result.stop_id, stopped_at: new Date().toISOString(), stopped_from: "this console" });
    else if (!(await refreshLatch())) showLatch({ engaged: true, stop_id: result.stop_id, stopped_at: new Date().toISOString(), stopped_from: "this console" });
  } catch (error) { banner(`STOP failed: ${error.message} — use the rig's emergency stop`, "error"); }
}

// GET /stop (viewers and up, password changed: anyone else would only get an audited 403); true when it
// answered. Errors leave the area as it is.
async function refreshLatch() {
  if (!token() || !me || me.must_change_password) return false;
  try { showLatch(await api("/stop")); return true; } catch (error) { return false; }
}

function showLatch(record = latchRecord) {
  latchRecord = record;
  if (!record.engaged) { latchKey = null; latchArea.hidden = true; latchArea.replaceChildren(); return; }
  const canClear = Boolean(token() && me && OPERATOR_ROLES.includes(me.role));
  const key = JSON.stringify([record.stop_id, record.stopped_at, record.stopped_from, canClear, Boolean(token())]);
  if (key === latchKey) return;
  latchKey = key;
  const when = record.stopped_at ? new Date(record.stopped_at).toLocaleString() : "?";
  const actions = el("div", { class: "latch-actions" });
  const openForm = () => {
    const reason = el("input", { name: "reason", id: "clear-reason", minlength: 3, maxlength: 500, required: true, size: 48,
      placeholder: "e.g. checked the rig, workspace clear" });
    const form = el("form", { class: "row", id: "clear-form" },
      el("label", {}, "Why is it safe to move again? (audited)", reason),
      el("button", { type: "submit", class: "clear" }, "Clear stop"),
      el("button", { type: "button", onclick: () => actions.replaceChildren(clearButton) }, "Cancel"));
    form.addEventListener("submit", async (event) => {
      event.preventDefault();
      try {
        const cleared = await api("/stop/clear", { method: "POST", body: { reason: reason.value.trim() } });
        showLatch(cleared);
        banner(`STOP #${cleared.stop_id} cleared by ${cleared.cleared_by}: ${cleared.clear_reason}. Executions may start again.`, "ok");
      } catch (error) { banner(`Clear refused: ${error.message}`, "error"); await refreshLatch(); }
    });
    actions.replaceChildren(form);
    reason.focus();
  };
  const clearButton = el("button", { type: "button", id: "clear-stop", onclick: openForm }, "Clear stop…");
  if (canClear) actions.append(clearButton);
  else actions.append(el("span", {}, token() ? "An operator must clear it before anything can move." : "Log in as an operator to clear it."));
  latchArea.replaceChildren(
    el("div", { class: "latch-text" },
      el("strong", {}, `Rig stopped (STOP #${record.stop_id} at ${when} from ${record.stopped_from || "?"})`),
      el("span", {}, "New executions are refused until the stop is cleared.")),
    actions);
  latchArea.hidden = false;
}

document.getElementById("stop").addEventListener("click", stopEverything);
document.addEventListener("keydown", (event) => { if (event.key === "Escape") stopEverything(); });
// Another console may stop the rig (or clear it): look every few seconds while this tab is shown.
setInterval(() => { if (!document.hidden) refreshLatch(); }, 5000);
document.getElementById("logout").addEventListener("click", async () => {
  try { await api("/auth/logout", { method: "POST" }); } catch (error) { /* already logged out */ }
  sessionStorage.removeItem("softgrasp.token"); go("#/login");
});

// ---- views ----
function loginView() {
  const form = el("form", { class: "stack", id: "login-form" },
    el("label", {}, "User name", el("input", { name: "username", autocomplete: "username", required: true, autofocus: true })),
    el("label", {}, "Password", el("input", { name: "password", type: "password", autocomplete: "current-password", required: true })),
    el("button", { class: "primary", type: "submit" }, "Log in"));
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    try {
      const data = await api("/auth/token", { method: "POST", body: { username: form.username.value, password: form.password.value } });
      sessionStorage.setItem("softgrasp.token", data.access_token);
      banner("");
      go(data.user.must_change_password ? "#/password" : "#/scenarios");
    } catch (error) { banner(`Login failed: ${error.message}`, "error"); }
  });
  return el("section", { class: "card" }, el("h1", {}, "Log in"), form);
}

function passwordView() {
  const form = el("form", { class: "stack", id: "password-form" },
    el("p", { class: "muted" }, "Choose a new password (at least 12 characters) before continuing."),
    el("label", {}, "Current password", el("input", { name: "current", type: "password", autocomplete: "current-password", required: true })),
    el("label", {}, "New password", el("input", { name: "next", type: "password", autocomplete: "new-password", minlength: 12, required: true })),
    el("button", { class: "primary", type: "submit" }, "Change password"));
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    try {
      // A password change revokes every token of the user, this one too: keep the new one it returns.
      const changed = await api("/auth/password", { method: "POST", body: { current_password: form.current.value, new_password: form.next.value } });
      sessionStorage.setItem("softgrasp.token", changed.access_token);
      me = changed.user;
      go("#/scenarios"); banner("Password changed.", "ok");
    } catch (error) { banner(error.message, "error"); }
  });
  return el("section", { class: "card" }, el("h1", {}, "Change password"), form);
}

async function scenariosView() {
  const list = await api("/scenarios");
  const rows = list.data.map((s) => el("tr", {},
    el("td", {}, s.name), el("td", {}, s.version), el("td", {}, new Date(s.updated_at).toLocaleString()),
    el("td", {}, el("button", { class: "primary", "data-run": s.name, onclick: () => startRun(s.id) }, `Run ${s.name}`))));
  return el("section", { class: "card" }, el("h1", {}, "Scenarios"),
    el("table", {}, el("thead", {}, el("tr", {}, el("th", {}, "Name"), el("th", {}, "Version"), el("th", {}, "Updated"), el("th", {}, ""))),
      el("tbody", {}, rows)));
}

async function startRun(scenarioId) {
  try {
    const run = await api("/runs", { method: "POST", body: { scenario_id: scenarioId } });
    go(`#/runs/${run.id}`);
  } catch (error) { banner(`Run refused: ${error.message}`, "error"); }
}

async function runsView() {
  const list = await api("/runs");
  const rows = list.data.map((r) => el("tr", {},
    el("td", {}, el("a", { href: `#/runs/${r.id}` }, `run ${r.id}`)), el("td", {}, r.scenario_name), el("td", {}, state(r.state)),
    el("td", {}, new Date(r.created_at).toLocaleString()), el("td", {}, r.error || "")));
  return el("section", { class: "card" }, el("h1", {}, "Runs"),
    el("table", {}, el("thead", {}, el("tr", {}, ["Run", "Scenario", "State", "Started", "Error"].map((h) => el("th", {}, h)))), el("tbody", {}, rows)));
}

async function runView(runId) {
  const run = await api(`/runs/${runId}`);
  const info = await api("/info");
  const progress = el("progress", { max: 1, value: run.progress_fraction, id: "run-progress" });
  const status = el("span", { id: "run-state" }, state(run.state));
  const phase = el("span", { class: "muted", id: "run-phase" }, run.phase || "");
  const body = el("div", { id: "run-body" });
  const cancel = el("button", { type: "button", onclick: () => api(`/runs/${runId}/cancel`, { method: "POST" }).catch((e) => banner(e.message, "error")) }, "Cancel run");
  const section = el("div", {},
    el("section", { class: "card" }, el("h1", {}, `Run ${run.id}: ${run.scenario_name}`),
      el("div", { class: "row" }, status, phase, cancel), progress, el("p", { class: "muted", id: "run-error" }, run.error || "")),
    body);
  const finish = async (current) => {
    status.replaceChildren(state(current.state));
    cancel.disabled = !["queued", "solving"].includes(current.state);
    if (current.state === "solved") { progress.value = 1; body.replaceChildren(...(await resultCards(runId, info))); }
    else if (current.error) document.getElementById("run-error").textContent = current.error;
  };
  if (["queued", "solving"].includes(run.state)) {
    stream(`/runs/${runId}/events`, (event) => {
      progress.value = event.fraction ?? progress.value;
      phase.textContent = event.phase ? `${event.phase} ${Math.round(100 * (event.fraction || 0))}%` : "";
      status.replaceChildren(state(event.state));
      if (!["queued", "solving"].includes(event.state)) finish(event);
    });
  } else await finish(run);
  return section;
}

function countBy(items, key) {
  const counts = {};
  for (const item of items) counts[item[key]] = (counts[item[key]] || 0) + 1;
  return counts;
}

async function resultCards(runId, info) {
  const result = await api(`/runs/${runId}/result`);
  const events = result.events || [];
  const byType = countBy(events, "type");
  const summary = el("dl", { class: "kv", id: "result-summary" },
    el("dt", {}, "Status"), el("dd", {}, state(result.status || "completed"), " ", result.reason || ""),
    el("dt", {}, "Events by type"), el("dd", {}, Object.keys(byType).length ? Object.entries(byType).map(([t, n]) => `${t}: ${n}`).join(", ") : "none"),
    el("dt", {}, "Work per finger"), el("dd", {}, result.work ? Object.entries(result.work).map(([f, w]) => `${f} ${fmt(w * 1000)} mJ`).join(", ") : "n/a"),
    el("dt", {}, "Mesh"), el("dd", {}, result.mesh ? `${result.mesh.nodes.length} nodes` : "n/a"));
  // The tab is opened inside the click (popup blockers), then sent to the viewer once it shows this run.
  const viewer = info.viewer_url ? el("button", { type: "button", id: "viewer-link", onclick: async () => {
    const tab = window.open("about:blank", "_blank");
    try {
      const link = await api(`/runs/${runId}/view`, { method: "POST" });
      if (tab) tab.location = link.viewer_url; else banner(`Shown in the viewer: ${link.viewer_url}`, "ok");
    } catch (e) { if (tab) tab.close(); banner(e.message, "error"); }
  } }, "Show this run in the viewer") : el("span", { class: "muted" }, "viewer not running");
  const cards = [
    el("section", { class: "card" }, el("h2", {}, "Result"), summary, el("p", {}, viewer)),
    el("section", { class: "card grid2" }, el("div", {}, el("h2", {}, "Trajectories in the scene"), trajectoryPlot(result)),
      el("div", {}, el("h2", {}, "Fingertip displacement from start (mm)"), displacementPlot(result))),
    el("section", { class: "card" }, el("h2", {}, "Contact force |F| per finger (N) over the frames"), forcePlot(result)),
  ];
  if (result.trajectories) cards.push(await trajectoryCard(runId, info));
  else cards.push(el("section", { class: "card" }, el("p", { class: "muted" }, "This result has no finger trajectories to execute.")));
  return cards;
}

function plotFrame(width, height) { return svgEl("svg", { class: "plot", viewBox: `0 0 ${width} ${height}`, role: "img" }); }

function trajectoryPlot(result) {
  const W = 480, H = 360, pad = 24;
  const svg = plotFrame(W, H);
  svg.setAttribute("id", "trajectory-plot");
  svg.setAttribute("aria-label", "fingertip trajectories");
  const paths = result.trajectories || {};
  const outline = result.mesh && result.mesh.boundary ? result.mesh.boundary.map((i) => result.mesh.nodes[i]) : [];
  const points = [...outline, ...Object.values(paths).flat()];
  if (!points.length) return svg;
  const xs = points.map((p) => p[0]), ys = points.map((p) => p[1]);
  const [x0, x1, y0, y1] = [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)];
  const scale = Math.min((W - 2 * pad) / (x1 - x0 || 1), (H - 2 * pad) / (y1 - y0 || 1));
  const px = (p) => [pad + (p[0] - x0) * scale + ((W - 2 * pad) - (x1 - x0) * scale) / 2, H - pad - (p[1] - y0) * scale - ((H - 2 * pad) - (y1 - y0) * scale) / 2];
  if (outline.length) svg.append(svgEl("polygon", { points: outline.map((p) => px(p).join(",")).join(" "), fill: "#eef2f8", stroke: "#8a94a8", "stroke-width": 1 }));
  for (const [finger, path] of Object.entries(paths)) {
    const color = COLORS[finger] || "#333";
    svg.append(svgEl("polyline", { points: path.map((p) => px(p).join(",")).join(" "), fill: "none", stroke: color, "stroke-width": 2.5, "data-finger": finger }));
    const [sx, sy] = px(path[0]);
    svg.append(svgEl("circle", { cx: sx, cy: sy, r: 4, fill: "#fff", stroke: color, "stroke-width": 2 }));
    const [ex, ey] = px(path[path.length - 1]);
    svg.append(svgEl("circle", { cx: ex, cy: ey, r: 4, fill: color }));
    const label = svgEl("text", { x: ex + 7, y: ey - 7, fill: color, "font-size": 13, "font-weight": 700 }); label.textContent = finger; svg.append(label);
  }
  const bar = svgEl("text", { x: pad, y: H - 6, fill: "#5b6475", "font-size": 11 });
  bar.textContent = `width ${fmt((x1 - x0) * 1000)} mm · open circle = start, filled = end`;
  svg.append(bar);
  return svg;
}

function displacementPlot(result) {
  const W = 480, H = 360, pad = 36;
  const svg = plotFrame(W, H);
  svg.setAttribute("id", "displacement-plot");
  const paths = Object.entries(result.trajectories || {}).map(([finger, path]) => [finger, path.map((p) => [(p[0] - path[0][0]) * 1000, (p[1] - path[0][1]) * 1000])]);
  const points = paths.flatMap(([, path]) => path);
  if (!points.length) return svg;
  const extent = Math.max(1e-6, ...points.map((p) => Math.max(Math.abs(p[0]), Math.abs(p[1]))));
  const half = (Math.min(W, H) - 2 * pad) / 2;
  const px = (p) => [W / 2 + p[0] / extent * half, H / 2 - p[1] / extent * half];
  svg.append(svgEl("line", { x1: W / 2 - half, y1: H / 2, x2: W / 2 + half, y2: H / 2, stroke: "#c3c9d5" }));
  svg.append(svgEl("line", { x1: W / 2, y1: H / 2 - half, x2: W / 2, y2: H / 2 + half, stroke: "#c3c9d5" }));
  for (const [finger, path] of paths) {
    const color = COLORS[finger] || "#333";
    svg.append(svgEl("polyline", { points: path.map((p) => px(p).join(",")).join(" "), fill: "none", stroke: color, "stroke-width": 2.5, "data-finger": finger }));
    const [ex, ey] = px(path[path.length - 1]);
    svg.append(svgEl("circle", { cx: ex, cy: ey, r: 4, fill: color }));
    const label = svgEl("text", { x: ex + 7, y: ey + 4, fill: color, "font-size": 13, "font-weight": 700 }); label.textContent = finger; svg.append(label);
  }
  const scale = svgEl("text", { x: 6, y: H - 8, fill: "#5b6475", "font-size": 11 });
  scale.textContent = `axes ±${fmt(extent)} mm (x right, y up) · filled = end`;
  svg.append(scale);
  return svg;
}

function forcePlot(result) {
  const W = 960, H = 260, pad = 36;
  const svg = plotFrame(W, H);
  svg.setAttribute("id", "force-plot");
  const frames = result.frames || [];
  if (!frames.length) return svg;
  const series = {};
  frames.forEach((frame, index) => {
    for (const [finger, data] of Object.entries(frame.fingers || {})) {
      (series[finger] ||= []).push([index, Math.hypot(...(data.force || [0, 0]))]);
    }
  });
  const maxForce = Math.max(1e-9, ...Object.values(series).flat().map((p) => p[1]));
  const px = (p) => [pad + p[0] / Math.max(1, frames.length - 1) * (W - 2 * pad), H - pad - p[1] / maxForce * (H - 2 * pad)];
  svg.append(svgEl("line", { x1: pad, y1: H - pad, x2: W - pad, y2: H - pad, stroke: "#8a94a8" }));
  svg.append(svgEl("line", { x1: pad, y1: pad, x2: pad, y2: H - pad, stroke: "#8a94a8" }));
  for (const [finger, points] of Object.entries(series)) {
    svg.append(svgEl("polyline", { points: points.map((p) => px(p).join(",")).join(" "), fill: "none", stroke: COLORS[finger] || "#333", "stroke-width": 2.5 }));
  }
  const top = svgEl("text", { x: 4, y: pad - 8, fill: "#5b6475", "font-size": 11 }); top.textContent = `${fmt(maxForce)} N`; svg.append(top);
  const axis = svgEl("text", { x: W - pad, y: H - 10, fill: "#5b6475", "font-size": 11, "text-anchor": "end" }); axis.textContent = `frame (0–${frames.length - 1})`; svg.append(axis);
  let x = pad + 8;
  for (const finger of Object.keys(series)) {
    const t = svgEl("text", { x, y: pad + 4, fill: COLORS[finger] || "#333", "font-size": 13, "font-weight": 700 }); t.textContent = finger; svg.append(t); x += 34;
  }
  return svg;
}

async function trajectoryCard(runId, info) {
  const card = el("section", { class: "card", id: "trajectory-card" }, el("h2", {}, `Trajectory for rig “${info.rig}” (${info.backend})`));
  const mode = el("select", { name: "mode", id: "trajectory-mode" }, el("option", { value: "per_interval" }, "per interval"), el("option", { value: "straightened" }, "straightened"));
  const speed = el("input", { name: "speed", id: "trajectory-speed", type: "number", min: "0.0005", max: "0.2", step: "0.0005", value: "0.01" });
  const output = el("div", { id: "trajectory-output" });
  const derive = el("button", { class: "primary", type: "button", id: "derive", onclick: async () => {
    try {
      const trajectory = await api(`/runs/${runId}/trajectories`, { method: "POST", body: { mode: mode.value, speed_m_s: Number(speed.value) } });
      output.replaceChildren(await trajectoryDetails(trajectory, info));
    } catch (error) { banner(error.message, "error"); }
  } }, "Derive and validate");
  card.append(rigPanel(), el("div", { class: "row" }, el("label", {}, "Mode", mode), el("label", {}, "Speed (m/s)", speed), derive), output);
  return card;
}

// ---- the rig: the hand's initialisation (HI, once per power-up, only on an operator's explicit request) ----
function rigPanel() {
  const panel = el("div", { class: "rig-panel", id: "rig-panel" }, el("span", { class: "muted" }, "Reading the rig…"));
  refreshRig(panel);
  return panel;
}

async function refreshRig(panel = document.getElementById("rig-panel")) {
  if (!panel) return null;
  try {
    const rig = await api("/rig");
    const hand = rig.hand;
    const handText = hand.initialized
      ? [state("initialized"), ` by ${hand.initialized_by} at ${new Date(hand.initialized_at).toLocaleString()}`]
      : [state("not-initialized"), hand.cleared_reason ? ` (${hand.cleared_reason})` : " since its power-up: executions are refused until it is"];
    const canOperate = Boolean(me && OPERATOR_ROLES.includes(me.role));
    const action = el("div", { id: "hand-action" });
    if (canOperate) {
      action.append(el("div", { class: "row" },
        el("button", { type: "button", id: "initialize-hand", class: hand.initialized ? "" : "primary",
          onclick: () => action.replaceChildren(handConfirm(panel, action)) }, hand.initialized ? "Re-initialise hand…" : "Initialise hand…"),
        el("button", { type: "button", id: "rig-retract", title: "release the finger and bring the arm home from where it is",
          onclick: () => action.replaceChildren(retractPanel(action)) }, "Retract…")));
    }
    panel.replaceChildren(el("dl", { class: "kv" },
      el("dt", {}, "Rig"), el("dd", {}, `${rig.name} (${rig.backend}, rig file purpose “${rig.purpose}”)`),
      el("dt", {}, "Hand"), el("dd", { id: "hand-state" }, handText),
      el("dt", {}, "Now"), el("dd", { id: "rig-busy" }, rig.stop_engaged ? "stopped (latched)" : rig.busy || "idle")), action);
    return rig;
  } catch (error) { panel.replaceChildren(el("span", { class: "muted" }, `rig state unavailable: ${error.message}`)); return null; }
}

function handConfirm(panel, action) {
  const check = el("input", { type: "checkbox", id: "hand-confirm-check" });
  const go = el("button", { type: "button", class: "danger", id: "confirm-initialize-hand", disabled: true, onclick: async () => {
    go.disabled = true;
    try {
      const procedure = await api("/rig/hand/initialize", { method: "POST", body: { confirm_fingers_move: true } });
      await followProcedure(procedure, action, "Hand initialisation");
    } catch (error) { banner(`Hand initialisation refused: ${error.message}`, "error"); if (error.status === 409) refreshLatch(); }
    refreshRig(panel);
  } }, "Initialise the hand now");
  check.addEventListener("change", () => { go.disabled = !check.checked; });
  return el("div", { class: "confirm", id: "hand-confirm" },
    el("p", {}, el("strong", {}, "The fingers move: "), "the strain stop (HSG) is set first, then HI runs the finger to its mechanical stops, then to its home counts. The arm does not move."),
    el("label", { class: "check" }, el("span", {}, check, " The fingers are clear of people and objects")),
    el("div", { class: "row" }, go, el("button", { type: "button", onclick: () => refreshRig(panel) }, "Cancel")));
}

// A procedure's live state (hand initialisation, retract) until it ends; STOP aborts it like an execution.
async function followProcedure(procedure, area, what) {
  const status = el("span", { id: "procedure-state" }, state(procedure.state));
  const detail = el("span", { class: "muted", id: "procedure-detail" }, "connecting to the rig");
  area.replaceChildren(el("div", { class: "row" }, el("strong", {}, `${what}: `), status, detail));
  let last = procedure;
  await stream(`/rig/procedures/${procedure.id}/events`, (event) => {
    last = event;
    status.replaceChildren(state(event.state));
    detail.textContent = event.detail || (event.phase && event.phase !== "connecting" ? `last step done: ${event.phase}` : "connecting to the rig");
  });
  banner(`${what} ${last.state}${last.detail ? `: ${last.detail}` : ""}`, last.state === "succeeded" ? "ok" : "error");
  return last;
}

function motionLines(report) {
  return Object.entries(report.fingers).map(([finger, m]) =>
    el("li", {}, el("strong", {}, `${finger} — ${m.device}: `), `moves ${fmt(m.travel_mm)} mm at up to ${fmt(m.max_speed_mm_s)} mm/s`));
}

async function trajectoryDetails(trajectory, info) {
  const report = trajectory.report;
  const parts = [
    el("dl", { class: "kv" },
      el("dt", {}, "SHA-256"), el("dd", {}, el("code", { class: "hash", id: "trajectory-sha" }, trajectory.sha256)),
      el("dt", {}, "Validation"), el("dd", { id: "validation" }, state(report.valid ? "valid" : "invalid"), ` against rig ${report.rig}`),
      el("dt", {}, "Segments"), el("dd", {}, `${report.segment_count}${report.duration_s !== null ? `, about ${fmt(report.duration_s)} s of motion after the approach` : ""}`)),
    el("ul", {}, motionLines(report)),
  ];
  if (report.violations.length) {
    parts.push(el("table", { class: "violations" }, el("thead", {}, el("tr", {}, ["Finger", "Point", "Segment", "Limit", "Detail"].map((h) => el("th", {}, h)))),
      el("tbody", {}, report.violations.map((v) => el("tr", {}, el("td", {}, v.finger), el("td", {}, v.point_index), el("td", {}, v.segment_index ?? "start"), el("td", {}, v.limit), el("td", {}, v.detail))))));
    return el("div", {}, parts);
  }
  const approvals = await api(`/approvals?trajectory_id=${trajectory.id}`);
  const active = approvals.find((a) => a.active);
  const step = el("div", { id: "approval-step" });
  parts.push(step);
  if (active) step.replaceChildren(executePanel(trajectory, active, info));
  else step.replaceChildren(approveButton(trajectory, info, step));
  return el("div", {}, parts);
}

// The approval confirmation: the device plan (GET /trajectories/{id}/plan), every motion of it, and the
// approval bound to its hash (plan_sha256). A 409 means the plan changed since: it is fetched again.
// The speed scale is chosen before the review: the plan (and its hash) differ per scale, and the approval covers it.
const SPEED_SCALES = [[0.1, "10 %"], [0.25, "25 %"], [0.5, "50 %"], [1, "100 %"]];
function approveButton(trajectory, info, step, scale = SPEED_SCALES[0][0]) {
  const select = el("select", { id: "speed-scale", name: "speed_scale" },
    SPEED_SCALES.map(([value, label]) => el("option", { value, selected: value === scale }, label)));
  return el("div", { class: "row" }, el("label", {}, "Speed (of the trajectory's, for every motion)", select),
    el("button", { class: "primary", type: "button", id: "approve",
      onclick: () => step.replaceChildren(confirmPanel(trajectory, info, step, Number(select.value))) }, "Approve…"));
}

function mm(point) { return `(${point.map((v) => v.toFixed(1)).join(", ")})`; }

function phaseLabel(step, segmentCount) {
  const what = step.phase === "segment" ? `${step.segment_index + 1} of ${segmentCount}` : step.part || "";
  return [state(step.phase), el("div", { class: "muted small" }, what)];
}

function planRow(step, index, segmentCount) {
  const holds = el("span", { class: "muted" }, "holds");
  const arm = step.arm ? [el("div", {}, `${mm(step.arm.from_mm)} → ${mm(step.arm.to_mm)}`),
    el("div", { class: "muted small" }, `${fmt(step.arm.distance_mm)} mm at ${fmt(step.arm.speed_mm_s)} mm/s (accel ${fmt(step.arm.accel_pct)} %), ${fmt(step.arm.duration_s)} s`)] : holds;
  const finger = step.finger ? [el("div", {}, `${step.finger.from_counts} → ${step.finger.to_counts} counts`),
    el("div", { class: "muted small" }, `${fmt(step.finger.travel_mm)} mm, ${fmt(step.finger.duration_s)} s (velocity ${step.finger.velocity_counts_per_period} counts/period${step.finger.stages > 1 ? `, in ${step.finger.stages} stages ${fmt(step.finger.duration_s / step.finger.stages)} s apart` : ""})`)] : holds.cloneNode(true);
  return el("tr", { "data-phase": step.phase, class: step.phase === "segment" ? "" : "plan-major" },
    el("td", { class: "num" }, index + 1), el("td", { class: "phase" }, phaseLabel(step, segmentCount)),
    el("td", {}, arm), el("td", {}, finger), el("td", { class: "num" }, `${fmt(step.duration_s)} s`));
}

function planTable(plan, report) {
  const segmentCount = plan.steps.filter((s) => s.phase === "segment").length;
  const armName = (report.fingers.F1 && report.fingers.F1.device) || "arm";
  const fingerName = (report.fingers.F2 && report.fingers.F2.device) || "finger";
  return el("div", { class: plan.steps.length > 16 ? "plan-scroll long" : "plan-scroll" }, el("table", { class: "plan", id: "plan-table" },
    el("thead", {}, el("tr", {}, el("th", {}, "#"), el("th", {}, "Phase"),
      el("th", {}, `Arm — ${armName}: flange from → to (mm, base frame)`), el("th", {}, `Finger — ${fingerName}: encoder counts`), el("th", {}, "Duration"))),
    el("tbody", {}, plan.steps.map((step, index) => planRow(step, index, segmentCount))),
    el("tfoot", {}, el("tr", { id: "plan-totals" }, el("td", {}), el("td", {}, "Total"),
      el("td", {}, `arm travels ${fmt(plan.arm_travel_mm)} mm`), el("td", {}, `finger travels ${fmt(plan.finger_travel_mm)} mm`),
      el("td", { class: "num" }, `${fmt(plan.duration_s)} s`)))));
}

function confirmPanel(trajectory, info, step, scale) {
  const percent = `${fmt(scale * 100)} %`;
  const panel = el("div", { class: "confirm", id: "confirm-panel" },
    el("h2", {}, "Confirm: this is everything that will move"), el("p", { class: "muted" }, "Loading the device plan…"));
  const cancel = el("button", { type: "button", onclick: () => step.replaceChildren(approveButton(trajectory, info, step, scale)) }, "Cancel");
  api(`/trajectories/${trajectory.id}/plan?speed_scale=${scale}`).then((plan) => {
    const confirm = el("button", { class: "danger", type: "button", id: "confirm-approve", onclick: async () => {
      confirm.disabled = true;
      try {
        const approval = await api("/approvals", { method: "POST", body: {
          trajectory_id: trajectory.id, trajectory_sha256: trajectory.sha256, plan_sha256: plan.sha256, speed_scale: plan.speed_scale, confirm: true } });
        banner(`Approved plan ${plan.sha256.slice(0, 12)}… at ${percent} speed until ${new Date(approval.expires_at).toLocaleTimeString()}`, "ok");
        step.replaceChildren(executePanel(trajectory, approval, info));
      } catch (error) {
        if (error.status === 409) {
          banner(`Approval refused: ${error.message}. The plan below has been reloaded: review it again.`, "error");
          step.replaceChildren(confirmPanel(trajectory, info, step, scale));
        } else { banner(`Approval refused: ${error.message}`, "error"); confirm.disabled = false; }
      }
    } }, `Confirm approval of plan ${plan.sha256.slice(0, 12)}…`);
    const dryArea = el("div", { id: "dry-run" });
    const dryButton = el("button", { type: "button", id: "dry-run-button", onclick: () => dryRun(trajectory, plan, dryArea, dryButton) },
      "Dry run: read the rig and list every frame…");
    panel.replaceChildren(
      el("h2", {}, "Confirm: this is everything that will move"),
      el("p", {}, "On rig ", el("strong", { id: "plan-rig" }, plan.rig), `, the arm starts from its home ${mm(plan.home_mm)} mm and the finger from its home counts. In order:`),
      el("ol", { class: "plan-steps" },
        el("li", { id: "plan-summary" }, `The ${plan.steps.length} steps of the table, one after the other (`,
          Object.entries(countBy(plan.steps, "phase")).map(([phase, n]) => `${n} ${phase}`).join(", "),
          `): in total the arm travels ${fmt(plan.arm_travel_mm)} mm and the finger ${fmt(plan.finger_travel_mm)} mm, in about ${fmt(plan.duration_s)} s.`)),
      planTable(plan, trajectory.report),
      el("dl", { class: "kv" },
        el("dt", {}, "Speed"), el("dd", { id: "plan-speed" }, el("strong", {}, percent), " of the trajectory's speeds (the approval covers it)"),
        el("dt", {}, "Strain stop"), el("dd", {}, `the finger stops if its strain gauge exceeds HSG ${plan.hsg}`),
        el("dt", {}, "Plan hash"), el("dd", {}, el("code", { class: "hash", id: "plan-sha" }, plan.sha256)),
        el("dt", {}, "Trajectory hash"), el("dd", {}, el("code", { class: "hash" }, trajectory.sha256)),
        el("dt", {}, "Calibration hash"), el("dd", {}, el("code", { class: "hash" }, plan.calibration_sha256))),
      el("p", { class: "muted" }, `The approval covers exactly this plan at ${percent}: if the speed, the calibration, the limits or the rig change, it no longer applies. The hand must have been initialised (HI) since its power-up.`),
      el("div", { class: "row" }, dryButton), dryArea,
      el("div", { class: "row" }, confirm, cancel));
    setTimeout(() => confirm.focus(), 0);
  }).catch((error) => {
    panel.replaceChildren(el("h2", {}, `This trajectory cannot be approved at ${percent}`),
      el("p", { id: "plan-error" }, `No device plan: ${error.message}`), el("div", { class: "row" }, cancel));
  });
  return panel;
}

// The dry run: the rig is read (nothing moves) and the plan runs against emulators started in that state.
async function dryRun(trajectory, plan, area, button) {
  button.disabled = true;
  area.replaceChildren(el("p", { class: "muted" }, "Reading the rig and running the plan against emulators…"));
  try {
    const dry = await api(`/trajectories/${trajectory.id}/dry-run?speed_scale=${plan.speed_scale}`);
    const problems = [...dry.reading.problems, ...dry.plan_problems];
    area.replaceChildren(
      el("h3", {}, "Dry run (nothing moved)"),
      el("ul", { id: "dry-run-reading" }, dry.reading.lines.map((line) => el("li", {}, line))),
      problems.length ? el("p", { class: "bad", id: "dry-run-problems" }, `Before executing: ${problems.join("; ")}`) : el("p", { class: "good" }, "The rig as read allows this plan."),
      dry.failure ? el("p", { class: "bad" }, `The emulated execution stopped early: ${dry.failure}`) : [],
      dry.plan_sha256 !== plan.sha256 ? el("p", { class: "bad" }, "The plan changed since it was loaded: review it again.") : [],
      el("p", { class: "muted small" }, `${dry.frames.length} command frames would be written, in order:`),
      el("div", { class: "plan-scroll long" }, el("table", { class: "frames", id: "dry-run-frames" },
        el("thead", {}, el("tr", {}, ["#", "Device", "Command", "Bytes"].map((h) => el("th", {}, h)))),
        el("tbody", {}, dry.frames.map((f, i) => el("tr", {}, el("td", { class: "num" }, i + 1), el("td", {}, f.device),
          el("td", {}, f.meaning), el("td", {}, el("code", { class: "hash" }, f.hex))))))));
  } catch (error) { area.replaceChildren(el("p", { class: "bad" }, `No dry run: ${error.message}`)); }
  button.disabled = false;
}

function executePanel(trajectory, approval, info) {
  const progress = el("progress", { max: 1, value: 0, id: "execution-progress" });
  const status = el("span", { id: "execution-state" });
  const phase = el("span", { class: "muted", id: "execution-phase" });
  const detail = el("span", { class: "muted", id: "execution-detail" });
  const button = el("button", { class: "danger", type: "button", id: "execute", onclick: async () => {
    button.disabled = true;
    try {
      const execution = await api("/executions", { method: "POST", headers: { "Idempotency-Key": randomKey() },
        body: { approval_id: approval.id, trajectory_sha256: trajectory.sha256 } });
      status.replaceChildren(state(execution.state));
      let last = execution;
      await stream(`/executions/${execution.id}/events`, (event) => {
        last = event;
        status.replaceChildren(state(event.state));
        if (event.segment_count) progress.value = event.segments_completed / event.segment_count;
        if (event.phase) phase.textContent = event.phase === "connecting" ? "connecting to the rig" : `last step done: ${event.phase}`;
        else if (event.state !== "executing" && phase.textContent === "connecting to the rig") phase.textContent = "";
        detail.textContent = event.detail || `${event.segments_completed}/${event.segment_count} segments`;
      });
      // After a completed execution the plan's own retract has run; after an abort or a failure the operator retracts.
      if (last.state === "aborted" || last.state === "failed") after.replaceChildren(retractButton(after));
      refreshRig();
    } catch (error) {
      banner(`Execution refused: ${error.message}`, "error"); button.disabled = false;
      if (error.status === 409) { refreshLatch(); refreshRig(); }
    }
  } }, `Execute on ${info.rig}`);
  const after = el("div", { id: "after-execution" });
  return el("div", { class: "confirm" },
    el("p", {}, `Approval ${approval.id} of plan `, el("code", { class: "hash" }, `${(approval.plan_sha256 || "").slice(0, 12)}…`),
      ` at ${fmt(approval.speed_scale * 100)} % speed by ${approval.approved_by}, expires ${new Date(approval.expires_at).toLocaleTimeString()}.`),
    el("div", { class: "row" }, button, status, detail, phase), progress, after);
}

// ---- retract after an aborted or failed execution: review (from where the devices are now), then confirm ----
function retractButton(area) {
  return el("div", { class: "row" },
    el("span", {}, "The arm and the finger stopped where they were. "),
    el("button", { type: "button", class: "primary", id: "retract", onclick: () => area.replaceChildren(retractPanel(area)) }, "Retract…"));
}

function retractPanel(area, scale = SPEED_SCALES[0][0]) {
  const panel = el("div", { class: "confirm", id: "retract-panel" }, el("p", { class: "muted" }, "Reading where the devices are…"));
  const inRigPanel = area.id === "hand-action";
  const back = () => (inRigPanel ? refreshRig() : area.replaceChildren(retractButton(area)));
  const cancel = el("button", { type: "button", onclick: back }, "Cancel");
  const select = el("select", { id: "retract-speed" }, SPEED_SCALES.map(([value, label]) => el("option", { value, selected: value === scale }, label)));
  select.addEventListener("change", () => area.replaceChildren(retractPanel(area, Number(select.value))));
  api(`/rig/retract?speed_scale=${scale}`).then((retract) => {
    const confirm = el("button", { type: "button", class: "danger", id: "confirm-retract", disabled: !retract.steps.length, onclick: async () => {
      confirm.disabled = true;
      try {
        const procedure = await api("/rig/retract", { method: "POST", body: { plan_sha256: retract.sha256, speed_scale: retract.speed_scale, confirm: true } });
        const ended = await followProcedure(procedure, area, "Retract");
        if (ended.state !== "succeeded" && !inRigPanel) area.append(retractButton(area));
        if (inRigPanel) setTimeout(() => refreshRig(), 4000);  // the outcome stays readable a moment
      } catch (error) {
        banner(`Retract refused: ${error.message}`, "error");
        if (error.status === 409) { refreshLatch(); back(); }
      }
      if (!inRigPanel) refreshRig();
    } }, `Confirm retract ${retract.sha256.slice(0, 12)}…`);
    const steps = retract.steps;
    panel.replaceChildren(
      el("h2", {}, "Confirm the retract: this is everything that will move"),
      el("ul", {}, retract.reading.lines.map((line) => el("li", {}, line))),
      steps.length ? el("p", {}, `From there: the finger releases to its home ${retract.home_finger_counts} counts, then the arm returns to its home ${mm(retract.home_mm)} mm; ${steps.length} step(s), about ${fmt(retract.duration_s)} s.`)
        : el("p", { id: "retract-nothing" }, "Nothing to retract: the arm is home and the finger at its home counts."),
      steps.length ? el("div", { class: "plan-scroll" }, el("table", { class: "plan", id: "retract-table" },
        el("thead", {}, el("tr", {}, el("th", {}, "#"), el("th", {}, "Phase"), el("th", {}, "Arm: flange from → to (mm)"), el("th", {}, "Finger: counts"), el("th", {}, "Duration"))),
        el("tbody", {}, steps.map((s, i) => planRow(s, i, 0))))) : [],
      el("dl", { class: "kv" },
        el("dt", {}, "Speed"), el("dd", {}, select),
        el("dt", {}, "Retract hash"), el("dd", {}, el("code", { class: "hash", id: "retract-sha" }, retract.sha256))),
      el("p", { class: "muted" }, "The devices are read again before it runs: if they moved since, it is refused and shown again."),
      el("div", { class: "row" }, confirm, cancel));
  }).catch((error) => {
    panel.replaceChildren(el("p", { id: "retract-error" }, `No retract: ${error.message}`), el("div", { class: "row" }, cancel));
  });
  return panel;
}

async function executionsView() {
  const list = await api("/executions");
  const rows = list.data.map((e) => el("tr", {}, el("td", {}, e.id), el("td", {}, state(e.state)), el("td", {}, `${e.segments_completed}/${e.segment_count}`),
    el("td", {}, e.phase || "—"),
    el("td", {}, el("code", { class: "hash short", title: e.plan_sha256 || "" }, e.plan_sha256 ? e.plan_sha256.slice(0, 12) + "…" : "—")),
    el("td", {}, el("code", { class: "hash short", title: e.trajectory_sha256 }, e.trajectory_sha256.slice(0, 12) + "…")), el("td", {}, e.detail || ""), el("td", {}, new Date(e.started_at).toLocaleString())));
  return el("section", { class: "card" }, el("h1", {}, "Executions"), rigPanel(),
    el("table", {}, el("thead", {}, el("tr", {}, ["#", "State", "Segments", "Last step", "Plan", "Trajectory", "Detail", "Started"].map((h) => el("th", {}, h)))), el("tbody", {}, rows)));
}

async function auditView() {
  const list = await api("/audit?limit=200");
  const rows = list.data.map((a) => el("tr", {}, el("td", {}, new Date(a.at).toLocaleString()), el("td", {}, a.actor_name || ""), el("td", {}, a.action),
    el("td", {}, state(a.outcome)), el("td", {}, a.target_type ? `${a.target_type} ${a.target_id}` : ""), el("td", {}, a.detail.reason || "")));
  return el("section", { class: "card" }, el("h1", {}, `Audit log (${list.count} rows)`),
    el("table", {}, el("thead", {}, el("tr", {}, ["When", "Who", "Action", "Outcome", "Target", "Reason"].map((h) => el("th", {}, h)))), el("tbody", {}, rows)));
}

// ---- router: one render per navigation (hashchange renders; same hash renders directly) ----
function go(hash) {
  if (location.hash === hash) route();
  else location.hash = hash;
}
async function route() {
  closeStreams();
  const hash = location.hash || "#/scenarios";
  const loggedIn = Boolean(token());
  for (const id of ["nav", "logout"]) document.getElementById(id).hidden = !loggedIn;  // STOP is never hidden
  if (!loggedIn) { me = null; showLatch(); document.getElementById("who").textContent = ""; main.replaceChildren(loginView()); return; }
  try {
    me = await api("/auth/me");
    document.getElementById("who").textContent = `${me.username} (${me.role})`;
    if (me.must_change_password) { showLatch(); main.replaceChildren(passwordView()); return; }
    await refreshLatch();
    for (const link of document.querySelectorAll("#nav a")) link.classList.toggle("active", hash.startsWith(link.getAttribute("href")));
    const run = hash.match(/^#\/runs\/(\d+)$/);
    const view = run ? await runView(Number(run[1]))
      : hash.startsWith("#/runs") ? await runsView()
      : hash.startsWith("#/executions") ? await executionsView()
      : hash.startsWith("#/audit") ? await auditView()
      : hash.startsWith("#/password") ? passwordView()
      : await scenariosView();
    main.replaceChildren(view);
  } catch (error) {
    if (error.status !== 401) main.replaceChildren(el("section", { class: "card" }, el("h1", {}, "Error"), el("p", {}, error.message)));
  }
}
window.addEventListener("hashchange", () => { banner(""); route(); });
route();
