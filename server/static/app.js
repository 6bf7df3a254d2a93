// AgenticDiffusion dashboard: plain JS, no build step.
//
// Data: REST (POST /missions, GET /missions/{id}, POST /missions/{id}/abort, GET /observations/{view}.png,
// GET /dashboard/cameras) and the live feed GET /events/stream (server-sent events). Every request carries
// 'Authorization: Bearer <token>'; the feed is read with fetch + ReadableStream because EventSource cannot send
// headers. The token comes from ?token= (then removed from the address bar) or the token dialog and lives in
// sessionStorage (this tab only).
//
// A mission's picture (detections, plan, leg states, paths, progress) is derived from its events, keyed by
// their sequence number, so events arriving twice (REST fetch + live feed) change nothing.
//
// A fleet (the hello lists several drones): every drone on the map in its own colour with its id, a table of
// the drones (state, leg, sky reservation, queue), and one selected drone whose FPV and state the page shows
// (?drone= on its frame). The top view is the lead drone's observation, once. One drone looks as it always did.
"use strict";

const $ = (id) => document.getElementById(id);
const TOKEN_KEY = "agentic-diffusion.token";
const ACTIVE = new Set(["queued", "running"]);
const COLORS = ["#ff6b9a", "#4cc2ff", "#3ecf8e", "#ffd166", "#c792ea", "#f78c6c"];
const DRONE_COLORS = ["#3ecf8e", "#c792ea", "#f78c6c", "#7fdbca", "#ff9cf0", "#e6c07b"];  // the first as ever

const S = {
  missions: new Map(),   // id -> summary {id, status, instruction, created_at, ...}
  full: new Map(),       // id -> MissionPublic (REST)
  events: new Map(),     // id -> Map(seq -> event)
  tracks: new Map(),     // mission id -> Map(drone id -> [[x, y, z], ...]) flown tracks sampled while it ran
  current: null,         // mission shown
  lead: null,            // the first drone: its observation is the top view
  ids: [],               // every drone, in the server's order
  fleet: false,          // more than one drone
  sel: null,             // the drone whose FPV and state are shown
  states: new Map(),     // drone id -> latest state
  drones: new Map(),     // drone id -> {online, executing, leg, sky, queue, mission}
  linkSec: new Map(),    // drone id -> its link's rejection counts
  cameras: {},           // view -> {width, height, P}
  frames: {},            // view -> {img: ImageBitmap, obsId} of the latest observation
  detFrames: new Map(),  // mission id -> {view -> frame} the observation its detections were found in
  fpvShow: "auto",       // 'auto' | 'detections' | 'latest'
  arena: null,           // {xmin, xmax, ymin, ymax} [m]
  log: [],               // global event lines (watchdog)
};

// ---- auth ------------------------------------------------------------------------------------------------
function takeTokenFromUrl() {
  const url = new URL(location.href);
  const t = url.searchParams.get("token");
  if (t !== null) {
    sessionStorage.setItem(TOKEN_KEY, t);
    url.searchParams.delete("token");
    history.replaceState(null, "", url.pathname + url.search + url.hash);  // keep it out of history and logs
  }
}

function authHeaders(extra = {}) {
  const h = { ...extra };
  const t = sessionStorage.getItem(TOKEN_KEY);
  if (t) h.Authorization = "Bearer " + t;
  return h;
}

let tokenWaiters = [];
function askToken(message) {
  $("token-error").textContent = message || "";
  $("token-dialog").hidden = false;
  $("token-input").focus();
  return new Promise((resolve) => tokenWaiters.push(resolve));
}

class AuthError extends Error {}

async function api(path, opts = {}) {
  const r = await fetch(path, { ...opts, headers: authHeaders(opts.headers), cache: "no-store" });
  if (r.status === 401) {
    askToken(sessionStorage.getItem(TOKEN_KEY) ? "the server refused this token" : "");
    throw new AuthError("401 from " + path);
  }
  return r;
}

async function apiJson(path, opts = {}) {
  const r = await api(path, opts);
  const body = await r.json().catch(() => ({}));
  if (!r.ok) {
    const detail = typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail || body);
    throw new Error(`${r.status}: ${detail}`);
  }
  return body;
}

// ---- live feed -------------------------------------------------------------------------------------------
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

async function liveFeed() {
  let backoff = 500;
  for (;;) {
    try {
      const r = await fetch("/events/stream", { headers: authHeaders({ Accept: "text/event-stream" }),
                                                 cache: "no-store" });
      if (r.status === 401) {
        setConn(false);
        await askToken(sessionStorage.getItem(TOKEN_KEY) ? "the server refused this token" : "");
        continue;
      }
      if (!r.ok || !r.body) throw new Error("live feed: HTTP " + r.status);
      backoff = 500;  // "live" is shown when the server's hello (the state snapshot) has arrived
      const reader = r.body.pipeThrough(new TextDecoderStream()).getReader();
      let buf = "";
      for (;;) {
        const { value, done } = await reader.read();
        if (done) break;
        buf += value.replace(/\r\n?/g, "\n");
        let i;
        while ((i = buf.indexOf("\n\n")) >= 0) {
          const block = buf.slice(0, i);
          buf = buf.slice(i + 2);
          dispatchSse(block);
        }
      }
    } catch (e) {
      console.warn("live feed:", e);
    }
    setConn(false);
    await sleep(backoff);
    backoff = Math.min(backoff * 2, 8000);
  }
}

function dispatchSse(block) {
  let kind = "message";
  const data = [];
  for (const line of block.split("\n")) {
    if (!line || line.startsWith(":")) continue;  // comment = keepalive
    const c = line.indexOf(":");
    const field = c < 0 ? line : line.slice(0, c);
    let value = c < 0 ? "" : line.slice(c + 1);
    if (value.startsWith(" ")) value = value.slice(1);
    if (field === "event") kind = value;
    else if (field === "data") data.push(value);
  }
  if (!data.length) return;
  try {
    onLive(kind, JSON.parse(data.join("\n")));
  } catch (e) {
    console.error("bad live event", kind, e);
  }
}

function onLive(kind, d) {
  if (kind === "hello") {
    setConn(true);
    const drones = (d.drones || []).length ? d.drones
      : [{ id: d.drone_id, state: d.state, track: d.track, link_security: d.link_security }];
    S.lead = d.drone_id || drones[0].id;
    S.ids = drones.map((x) => x.id);
    S.fleet = S.ids.length > 1;
    if (!S.ids.includes(S.sel)) S.sel = S.lead;
    $("drone-label").textContent = S.fleet ? "drones" : "drone";
    $("drone-id").textContent = S.fleet ? S.ids.join(" · ") : d.drone_id || "–";
    $("world").textContent = d.world ? `${d.world.scenario || "generated arena"} · seed ${d.world.seed}` : "–";
    for (const m of d.missions || []) S.missions.set(m.id, m);
    for (const x of drones) {
      const { state, mode, link_security, track, ...facts } = x;
      if (facts.queue) S.drones.set(x.id, facts);
      if (track && track.mission_id) setTrack(track.mission_id, x.id, track.points.slice());
      if (link_security !== undefined) S.linkSec.set(x.id, link_security);
    }
    setupFleet();
    for (const x of drones) if (x.state) onState({ drone_id: x.id, ...x.state });
    onLinkSecurity(S.linkSec.get(S.sel));
    renderMissionList();
    const newest = [...S.missions.values()].sort((a, b) => b.created_at - a.created_at)[0];
    if (newest && !S.current) selectMission(newest.id);
    refreshViews();
  } else if (kind === "state") {
    onState(d);
  } else if (kind === "drone") {
    S.drones.set(d.id, d);
    renderFleet();
    drawView("top");
  } else if (kind === "link_security") {
    const id = (d && d.drone_id) || S.lead;
    S.linkSec.set(id, d);
    if (id === S.sel) onLinkSecurity(d);
  } else if (kind === "watchdog") {
    const change = d.from && d.from !== d.to ? `${d.from} → ${d.to}` : d.to || "";
    addLog("wd", `watchdog ${d.kind}`, [d.drone_id, change, d.kind === "mode" ? "" : d.text].filter(Boolean).join(": "));
  } else if (kind === "mission") {
    const isNew = !S.missions.has(d.id);
    S.missions.set(d.id, d);
    renderMissionList();
    const cur = S.missions.get(S.current);
    if (isNew && (!cur || d.created_at >= cur.created_at)) selectMission(d.id);  // follow the newest
    else if (d.id === S.current) {
      renderMission();
      if (!ACTIVE.has(d.status)) finishMission(d.id);
    }
  } else if (kind === "mission_event") {
    addEvents(d.mission_id, [d]);
    if (d.mission_id === S.current) {
      if (d.kind === "tool_result" && ["observe", "select_views", "ground", "rank_candidates"].includes(d.data.name)) {
        refreshViews();  // also keeps the picture the detections were found in (see keepDetectionFrames)
      }
      if (d.kind === "progress" && /planning/.test(d.data.message || "")) refreshViews();
      renderMission();
    }
  }
}

// refused handshakes · wrong-role sessions · rejected messages, as the onboard node counts them
function onLinkSecurity(d) {
  const el = $("st-sec");
  const n = d && d.onboard;
  if (!n) { el.textContent = "–"; el.className = ""; return; }
  const msgs = Object.values(n.messages_rejected || {}).reduce((a, b) => a + b, 0);
  if (!n.tls) {
    el.textContent = `plain loopback · ${msgs} rejected messages`;
  } else {
    el.textContent = `TLS · ${n.tls_refused} refused handshakes · ${n.unauthorised_sessions} wrong-role sessions · ` +
      `${msgs} rejected messages`;
  }
  el.className = n.tls_refused || n.unauthorised_sessions || msgs ? "badge bad" : "badge ok";
  el.title = (n.recent || []).map((r) => r.text).join("\n");
}

function setConn(on) {
  const el = $("conn");
  el.textContent = on ? "live" : "offline";
  el.className = "conn " + (on ? "on" : "off");
}

// ---- drone state -----------------------------------------------------------------------------------------
const fmt = (v, n = 2) => (typeof v === "number" && isFinite(v) ? v.toFixed(n) : "–");
const fmtVec = (v, n = 2) => (Array.isArray(v) ? v.map((x) => fmt(x, n)).join(", ") : "–");

const selState = () => S.states.get(S.sel) || null;
const droneColor = (id) => DRONE_COLORS[Math.max(0, S.ids.indexOf(id)) % DRONE_COLORS.length];

function setTrack(missionId, droneId, points) {
  let m = S.tracks.get(missionId);
  if (!m) S.tracks.set(missionId, (m = new Map()));
  m.set(droneId, points);
  return points;
}

/** The id of the mission flying drone ``id`` now: one drone, the running one; a fleet, its queue's head. */
function runningFor(id) {
  if (!S.fleet) {
    const running = [...S.missions.values()].find((m) => m.status === "running");
    return running ? running.id : null;
  }
  const f = S.drones.get(id);
  const head = f && (f.queue || [])[0];
  const m = head && S.missions.get(head);
  return (m ? m.status === "running" : f && f.mission === head) ? head : null;
}

function onState(s) {
  const id = s.drone_id || S.lead;
  S.states.set(id, s);
  if (id === S.sel) renderDroneState(s);
  const running = runningFor(id);
  if (running && s.position) {
    const tr = (S.tracks.get(running) || new Map()).get(id) || setTrack(running, id, []);
    const last = tr[tr.length - 1];
    if (!last || Math.hypot(last[0] - s.position[0], last[1] - s.position[1], last[2] - s.position[2]) > 1e-3) {
      tr.push(s.position.slice());
    }
  }
  if (S.fleet) renderFleet();
  drawView("top");
}

/** The Drone card: the selected drone's state (the only drone's, on a one-drone server). */
function renderDroneState(s) {
  const tag = $("st-drone");
  tag.textContent = "";
  if (S.fleet) {
    const sw = document.createElement("i");
    sw.className = "sw dot";
    sw.style.background = droneColor(S.sel);
    tag.append(sw, S.sel);
  }
  const mode = $("st-mode");
  const link = $("st-link");
  if (!s) {
    for (const el of [mode, link]) { el.textContent = "–"; el.className = "badge"; }
    for (const k of ["st-exec", "st-pos", "st-vel", "st-speed", "st-t"]) $(k).textContent = "–";
    return;
  }
  mode.textContent = s.mode;
  mode.className = "badge " + s.mode;
  link.textContent = s.link_ok ? "ok" : "lost";
  link.className = "badge " + (s.link_ok ? "ok" : "bad");
  $("st-exec").textContent = s.executing ? "yes" : "no";
  $("st-pos").textContent = fmtVec(s.position);
  $("st-vel").textContent = fmtVec(s.velocity);
  $("st-speed").textContent = `${fmt(s.speed)} m/s · ${fmt((s.yaw * 180) / Math.PI, 0)}°`;
  $("st-t").textContent = fmt(s.t, 1);
}

// ---- the fleet -------------------------------------------------------------------------------------------
/** Show the fleet's parts (table, FPV selector, legend) on a fleet; a one-drone page keeps its old look. */
function setupFleet() {
  $("fleet-card").hidden = !S.fleet;
  const seg = $("fpv-drone");
  $("fpv-drones").hidden = !S.fleet;
  seg.textContent = "";
  let legend = $("legend-drones");
  if (S.fleet && !legend) {  // the one-drone legend's "drone ●" becomes one swatch per drone
    const one = document.querySelector("#top-legend .sw.drone");
    legend = document.createElement("span");
    legend.id = "legend-drones";
    legend.title = "each drone's flown track and reserved leg are drawn in its colour";
    one.previousSibling.textContent = one.previousSibling.textContent.replace(/drone\s*$/, "");
    one.replaceWith(legend);
  }
  if (S.fleet) {
    legend.textContent = "";
    for (const id of S.ids) {
      const b = document.createElement("button");
      b.type = "button";
      b.dataset.drone = id;
      b.textContent = id;
      b.addEventListener("click", () => selectDrone(id));
      seg.appendChild(b);
      const sw = document.createElement("i");
      sw.className = "sw dot";
      sw.style.background = droneColor(id);
      legend.append(sw, id);
    }
  }
  markSelected();
  renderFleet();
}

function markSelected() {
  for (const b of document.querySelectorAll("#fpv-drone button")) b.classList.toggle("on", b.dataset.drone === S.sel);
  for (const r of document.querySelectorAll("#fleet-body .drone-row")) r.classList.toggle("sel", r.dataset.drone === S.sel);
}

function selectDrone(id) {
  if (id === S.sel) return;
  S.sel = id;
  markSelected();
  renderDroneState(selState());
  onLinkSecurity(S.linkSec.get(id));
  drawView("fpv");
  refreshViews();
}

function badge(text, cls, title) {
  const b = document.createElement("span");
  b.className = "badge " + (cls || "");
  b.textContent = text;
  if (title) b.title = title;
  return b;
}

const el = (tag, cls, ...kids) => {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  e.append(...kids);
  return e;
};

/** One row per drone: watchdog, link, position; the leg it flies and its sky reservation; its queue. Each line
 *  is rebuilt only when what it shows changed, so a click on a row or a queued mission is never lost to a redraw
 *  (states arrive at 5 Hz a drone). */
const fleetRows = new Map();  // drone id -> {row, lines: [element], sigs: [string]}
function renderFleet() {
  const body = $("fleet-body");
  if (!S.fleet) return;
  if ([...fleetRows.keys()].join() !== S.ids.join() || body.children.length !== S.ids.length) {
    fleetRows.clear();
    body.textContent = "";
    for (const id of S.ids) {
      const row = el("div", "drone-row");
      row.dataset.drone = id;
      row.onclick = () => selectDrone(id);
      const sw = el("i", "sw dot");
      sw.style.background = droneColor(id);
      const lines = [el("div", "line"), el("div", "line"), el("div", "line")];
      row.append(el("div", "who", sw, id), ...lines);
      body.appendChild(row);
      fleetRows.set(id, { row, lines, sigs: [] });
    }
  }
  for (const id of S.ids) {
    const r = fleetRows.get(id);
    r.row.classList.toggle("sel", id === S.sel);
    const s = S.states.get(id);
    const f = S.drones.get(id) || {};
    const queue = (f.queue || []).map((mid) => [mid, S.missions.get(mid)]);
    const parts = [
      // its state
      [s && [s.mode, s.link_ok, fmtVec(s.position)], f.online, () => [
        s ? badge(s.mode, s.mode, "the onboard watchdog's mode") : "–",
        s ? badge(s.link_ok ? "link ok" : "link lost", s.link_ok ? "ok" : "bad", f.online ? "onboard node online" : "") : "",
        el("span", "num", s ? fmtVec(s.position) : "–"), el("span", "hint", "m")]],
      // the leg it flies, and its reservation in the fleet's sky
      [f.leg, f.sky, f.executing || (s && s.executing), () => {
        const leg = f.leg && (f.leg.points || []).length ? f.leg.points[f.leg.points.length - 1] : null;
        const sky = f.sky;
        const waits = sky && (sky.waiting_for || []).length;
        return [el("label", "", "leg"),
          leg ? badge(`→ ${fmt(leg[0])}, ${fmt(leg[1])}`, "running", `flying a ${f.leg.points.length}-point path`)
            : f.executing || (s && s.executing) ? badge("executing", "running") : el("span", "hint", "idle"),
          el("label", "", "sky"),
          waits ? badge(`waiting for ${sky.waiting_for.join(", ")} · ${fmt(sky.waiting_s, 1)} s`, "wait",
                        "its next path crosses their reservation")
            : sky ? el("span", "", { path: "path reserved", parked: "parked", landing: "landing",
                                     lost: "link lost", none: "free" }[sky.kind] || sky.kind)
              : el("span", "hint", "–")];
      }],
      // its queue: running first
      [queue.map(([mid, m]) => [mid, m && m.status, m && m.instruction]), () => {
        const chips = el("span", "chips");
        for (const [mid, m] of queue) {
          const b = badge(m ? m.instruction : mid, m ? m.status : "queued", `${mid}${m ? " · " + m.status : ""}`);
          b.onclick = (ev) => { ev.stopPropagation(); selectMission(mid); };
          chips.appendChild(b);
        }
        if (!queue.length) chips.append(el("span", "hint", "empty"));
        return [el("label", "", "queue"), chips];
      }],
    ];
    parts.forEach((part, k) => {
      const build = part[part.length - 1];
      const sig = JSON.stringify(part.slice(0, -1));
      if (r.sigs[k] === sig) return;
      r.sigs[k] = sig;
      r.lines[k].replaceChildren(...build());
    });
  }
}

// ---- missions --------------------------------------------------------------------------------------------
function addEvents(id, events) {
  let m = S.events.get(id);
  if (!m) S.events.set(id, (m = new Map()));
  for (const e of events) m.set(e.seq, e);
}

async function selectMission(id) {
  S.current = id;
  renderMission();
  renderMissionList();
  try {
    const full = await apiJson(`/missions/${encodeURIComponent(id)}`);
    S.full.set(id, full);
    addEvents(id, full.events || []);
    S.missions.set(id, { ...(S.missions.get(id) || {}), ...summaryOf(full) });
    renderMission();
    renderMissionList();
  } catch (e) {
    if (!(e instanceof AuthError)) showError(String(e.message || e));
  }
}

function summaryOf(m) {
  const { id, status, instruction, agent, drone_id, created_at, updated_at, error } = m;
  return { id, status, instruction, agent, drone_id, created_at, updated_at, error };
}

async function finishMission(id) {
  await selectMission(id);  // final plan, result, reply
  refreshViews();
}

/** Everything the page shows of a mission, derived from its events (+ the REST record when final). */
function missionView(id) {
  const v = { boxes: { top: [], fpv: [] }, obsId: null, plan: null, previews: [], result: null, progress: 0, progressText: "",
              legStatus: {}, lines: [], final: null };
  const evs = [...(S.events.get(id) || new Map()).values()].sort((a, b) => a.seq - b.seq);
  const lastArgs = {};
  const put = (view, item) => {
    const list = v.boxes[view] || (v.boxes[view] = []);
    const i = list.findIndex((b) => b.label === item.label);
    if (i >= 0 && !list[i].dashed && item.dashed) return;  // a grounding beats view-selection evidence
    if (i >= 0) list.splice(i, 1);
    list.push(item);
  };
  let lastProgress = "";
  for (const e of evs) {
    const d = e.data || {};
    if (e.kind === "tool_call") {
      lastArgs[d.name] = d.arguments || {};
      v.lines.push(["call", d.name, shortArgs(d.arguments), e.t]);
    } else if (e.kind === "tool_result") {
      const r = d.result || {};
      if (d.name === "observe" && r.observation_id) v.obsId = r.observation_id;
      v.lines.push([d.is_error ? "err" : "res", d.name, d.is_error ? firstLine(d.error) : `ok ${fmt(d.duration_s, 2)} s`,
                    e.t]);
      if (d.is_error) continue;
      if (d.name === "select_views") {
        for (const t of r.targets || []) for (const ev of t.evidence || []) {
          if (ev.detected && ev.box) put(ev.view, { label: t.target, score: ev.score, box: ev.box, dashed: true,
                                                    obsId: r.observation_id });
        }
      } else if (d.name === "ground" && (r.candidates || []).length) {
        const c = r.candidates[0];
        put(r.view, { label: r.target, score: c.score, box: c.box, dashed: false, obsId: r.observation_id });
      } else if (d.name === "rank_candidates") {
        const view = (lastArgs.rank_candidates || {}).view || "top";
        (r.ranked || []).forEach((rc, k) => put(view, { label: `${rc.candidate.phrase} #${rc.rank}`,
          score: rc.candidate.score, box: rc.candidate.box, dashed: k > 0, obsId: v.obsId }));
      } else if (d.name === "plan_mission") {
        v.plan = r;
      } else if (d.name === "plan_trajectory") {
        v.previews.push(r);
      } else if (d.name === "execute_mission") {
        v.result = r;
        v.progress = 1;
      }
    } else if (e.kind === "progress") {
      if (d.tool === "execute_mission") {
        v.progress = Math.max(v.progress, Number(d.progress) || 0);
        v.progressText = d.message || "";
        const m = /^leg (\d+)\/\d+[^:]*:\s*(.*)$/.exec(d.message || "");
        if (m) {
          const k = Number(m[1]) - 1;
          const st = /(reached|stalled|failed|aborted|skipped)$/.exec(m[2]);
          v.legStatus[k] = st ? st[1] : /stalled/.test(m[2]) ? "replanning" : "flying";
        }
      }
      if (d.message && d.message !== lastProgress) v.lines.push(["prog", d.tool || "progress", d.message, e.t]);
      lastProgress = d.message;
    } else if (["finished", "failed", "aborted", "interrupted"].includes(e.kind)) {
      v.final = e.kind === "finished" ? d.status : e.kind;
      v.lines.push([e.kind === "finished" && d.success ? "res" : "err", e.kind, d.status || d.error || d.reason || "",
                    e.t]);
    } else {
      v.lines.push(["info", e.kind, shortArgs(d), e.t]);
    }
  }
  const full = S.full.get(id);
  if (full && !ACTIVE.has(full.status)) {
    v.plan = full.plan || v.plan;
    v.result = full.result || v.result;
  }
  if (v.result) for (const leg of v.result.legs || []) v.legStatus[leg.index] = leg.status;
  return v;
}

const firstLine = (s) => String(s || "").split("\n")[0].slice(0, 160);
function shortArgs(a) {
  if (!a || typeof a !== "object") return "";
  const s = JSON.stringify(a);
  return s === "{}" ? "" : s.length > 90 ? s.slice(0, 87) + "…" : s;
}

function renderMission() {
  const id = S.current;
  const sum = id ? S.missions.get(id) : null;
  const full = id ? S.full.get(id) : null;
  $("mission-id").textContent = id || "–";
  const st = $("mission-status");
  st.textContent = sum ? sum.status : "none";
  st.className = "badge " + (sum ? sum.status : "");
  $("mission-instruction").textContent = sum ? `“${sum.instruction}” · ${sum.agent}` : "";
  $("abort").disabled = !(sum && ACTIVE.has(sum.status));
  const v = id ? missionView(id) : null;
  const done = sum && !ACTIVE.has(sum.status);
  $("progress-bar").style.width = `${Math.round(100 * (v ? (done && sum.status === "succeeded" ? 1 : v.progress) : 0))}%`;
  $("progress-text").textContent = v ? v.progressText : "";
  $("mission-reply").textContent = full && done ? full.reply || full.error || "" : sum && sum.error ? sum.error : "";
  renderPlan(v);
  renderEvents(v);
  drawView("top");
  drawView("fpv");
}

function renderPlan(v) {
  const body = $("plan-body");
  body.textContent = "";
  $("plan-order").textContent = v && v.plan ? (v.plan.accepted ? v.plan.order_reason : "refused: " + v.plan.refusal) : "";
  if (!v || !v.plan || !(v.plan.legs || []).length) {
    body.innerHTML = '<tr class="empty"><td colspan="6">no plan yet</td></tr>';
    return;
  }
  for (const leg of v.plan.legs) {
    const tr = document.createElement("tr");
    tr.dataset.leg = leg.index;
    const status = v.legStatus[leg.index] || "planned";
    const cells = [leg.index + 1, leg.target, leg.view, leg.planner,
                   `${fmt(leg.goal_world[0])}, ${fmt(leg.goal_world[1])}`];
    cells.forEach((c, k) => {
      const td = document.createElement("td");
      td.textContent = c;
      if (k === 0) td.style.color = COLORS[leg.index % COLORS.length];
      tr.appendChild(td);
    });
    const td = document.createElement("td");
    const b = document.createElement("span");
    b.className = "badge " + ({ reached: "succeeded", flying: "running", replanning: "running" }[status] || status);
    b.textContent = status;
    td.appendChild(b);
    tr.appendChild(td);
    body.appendChild(tr);
  }
}

function renderEvents(v) {
  const ol = $("events");
  const atBottom = ol.scrollTop + ol.clientHeight >= ol.scrollHeight - 4;
  ol.textContent = "";
  // one time line: mission events carry the server's clock, link events the time this page received them
  const lines = [...S.log, ...(v ? v.lines : [])].sort((a, b) => a[3] - b[3]).slice(-200);
  for (const [cls, what, text] of lines) {
    const li = document.createElement("li");
    li.className = cls === "err" ? "err" : cls === "wd" ? "wd" : "";
    const b = document.createElement("b");
    b.textContent = what;
    li.append(b, " ", text);
    ol.appendChild(li);
  }
  if (atBottom) ol.scrollTop = ol.scrollHeight;
}

function addLog(cls, what, text) {
  S.log.push([cls, what, text, Date.now() / 1000]);
  if (S.log.length > 100) S.log.shift();
  renderEvents(S.current ? missionView(S.current) : null);
}

function renderMissionList() {
  const ul = $("missions");
  ul.textContent = "";
  const list = [...S.missions.values()].sort((a, b) => b.created_at - a.created_at).slice(0, 10);
  if (!list.length) ul.innerHTML = '<li class="hint">none yet</li>';
  for (const m of list) {
    const li = document.createElement("li");
    const badge = document.createElement("span");
    badge.className = "badge " + m.status;
    badge.textContent = m.status;
    const txt = document.createElement("span");
    txt.className = "txt";
    txt.textContent = m.instruction;
    const when = document.createElement("span");
    when.className = "mono";
    when.textContent = new Date(m.created_at * 1000).toLocaleTimeString();
    li.append(badge, txt);
    if (S.fleet && m.drone_id) {
      const who = document.createElement("span");
      who.className = "mono drones";
      who.textContent = String(m.drone_id).split(",").join(" · ");
      li.append(who);
    }
    li.append(when);
    if (m.id === S.current) li.style.color = "var(--accent)";
    li.onclick = () => selectMission(m.id);
    ul.appendChild(li);
  }
}

// ---- camera views ----------------------------------------------------------------------------------------
let refreshing = null, refreshAgain = false;
async function refreshViews() {
  if (refreshing) {  // one fetch at a time; a request meanwhile runs once more after it
    refreshAgain = true;
    return refreshing;
  }
  refreshing = (async () => {
    try {
      const cams = await api("/dashboard/cameras");
      const calib = cams.ok ? await cams.json() : {};
      S.cameras = calib.views || {};
      S.arena = calib.arena || null;
      // the top view: the lead drone's observation; the FPV: the selected drone's camera
      const fpv = S.fleet ? `/dashboard/frame/fpv.png?drone=${encodeURIComponent(S.sel)}` : "/dashboard/frame/fpv.png";
      for (const [key, path] of [["top", "/dashboard/frame/top.png"], [frameKey("fpv"), fpv]]) {
        const r = await api(path);
        if (!r.ok) continue;
        const obsId = r.headers.get("X-Observation-Id");
        S.frames[key] = { img: await createImageBitmap(await r.blob()), obsId };
      }
      keepDetectionFrames();
      drawView("top");
      drawView("fpv");
    } catch (e) {
      if (!(e instanceof AuthError)) console.warn("views:", e);
    } finally {
      refreshing = null;
      if (refreshAgain) {
        refreshAgain = false;
        refreshViews();
      }
    }
  })();
  return refreshing;
}

/** Keep, per mission, the pictures its detections were found in: the FPV moves on once the drone flies. */
function keepDetectionFrames() {
  const id = S.current;
  if (!id) return;
  const v = missionView(id);
  const kept = S.detFrames.get(id) || {};
  for (const view of ["top", "fpv"]) {
    const f = S.frames[frameKey(view)];
    if (f && f.obsId && (v.boxes[view] || []).some((b) => b.obsId === f.obsId)) kept[frameKey(view)] = f;
  }
  S.detFrames.set(id, kept);
}

/** Where a view's pictures are kept: the top view is one for all; a fleet's FPV is each drone's own. */
const frameKey = (view) => (view === "fpv" && S.fleet ? `fpv@${S.sel}` : view);

/** The picture a view shows now, and whether the mission's boxes belong on it. */
function shownFrame(view, v) {
  const latest = S.frames[frameKey(view)];
  if (view === "top") return { frame: latest, boxes: true };  // fixed camera, static objects: boxes stay valid
  const det = S.current ? (S.detFrames.get(S.current) || {})[frameKey(view)] : null;
  const sum = S.current ? S.missions.get(S.current) : null;
  const st = selState();
  let show = S.fpvShow;
  if (show === "auto") show = det && !(sum && sum.status === "running" && st && st.executing) ? "detections" : "latest";
  const frame = show === "detections" && det ? det : latest;
  const boxes = !!frame && (!frame.obsId || (v && (v.boxes[view] || []).some((b) => b.obsId === frame.obsId)));
  $("obs-id").textContent = frame ? `${frame === det ? "detections on" : "latest"} ${frame.obsId || "observation"}` : "";
  return { frame, boxes };
}

/** world (x, y, z) -> canvas (x, y), through the view's 3x4 projection matrix; null behind the camera.
 *  ground: draw the point's footprint on the floor (z = 0), as a map would; the top camera's perspective
 *  would otherwise push a drone at 1 m altitude towards (or past) the image border. */
function projector(view, scale, ground = false) {
  const cam = S.cameras[view];
  if (!cam) return null;
  const P = cam.P;
  return (p) => {
    const X = [p[0], p[1], ground ? 0 : p[2] || 0, 1];
    const u = P[0].reduce((s, a, k) => s + a * X[k], 0);
    const w = P[2].reduce((s, a, k) => s + a * X[k], 0);
    const r = P[1].reduce((s, a, k) => s + a * X[k], 0);
    if (w <= 1e-6) return null;
    return [(u / w + 0.5) * scale, (r / w + 0.5) * scale];  // pixel centres at integer (row, col)
  };
}

function drawView(view) {
  const canvas = $(`${view}-canvas`);
  const g = canvas.getContext("2d");
  const v = S.current ? missionView(S.current) : null;
  const { frame, boxes } = shownFrame(view, v);
  const img = frame && frame.img;
  if (!img) {
    g.fillStyle = "#0b0f13";
    g.fillRect(0, 0, canvas.width, canvas.height);
    g.fillStyle = "#8a98a8";
    g.font = "14px sans-serif";
    g.fillText("no observation yet", 20, 30);
    return;
  }
  // The top view gets a margin around the picture, so paths beyond the camera's coverage stay on the map.
  const pad = view === "top" ? topMargin(img) : 0;
  const s = canvas.width / (img.width + 2 * pad);
  const want = Math.round((img.height + 2 * pad) * s);
  if (canvas.height !== want) canvas.height = want;
  g.fillStyle = "#0b0f13";
  g.fillRect(0, 0, canvas.width, canvas.height);
  g.save();
  g.translate(pad * s, pad * s);
  if (view === "top") drawFloor(g, s);
  g.imageSmoothingEnabled = true;
  g.imageSmoothingQuality = "high";
  g.drawImage(img, 0, 0, img.width * s, img.height * s);
  if (pad) {
    g.strokeStyle = "#2a3642";
    g.lineWidth = 1;
    g.strokeRect(0, 0, img.width * s, img.height * s);
  }
  if (v && boxes) drawBoxes(g, (v.boxes[view] || []).filter((b) => view === "top" || !frame.obsId || b.obsId === frame.obsId), s);
  if (view === "top") drawTopOverlay(g, v, s);
  g.restore();
}

/** Margin [image px] around the top picture so the whole arena fits on the map (at most half a picture). */
function topMargin(img) {
  const proj = projector("top", 1, true);
  const a = S.arena;
  if (!proj || !a) return 0;
  let over = 0;
  for (const [x, y] of [[a.xmin, a.ymin], [a.xmax, a.ymax], [a.xmin, a.ymax], [a.xmax, a.ymin]]) {
    const p = proj([x, y]);
    if (p) over = Math.max(over, -p[0], -p[1], p[0] - img.width, p[1] - img.height);
  }
  return Math.min(Math.ceil(over) + 4, Math.round(img.width / 2));
}

/** A 0.5 m floor grid and the arena's walls (dashed), for the margin around the top camera's picture. */
function drawFloor(g, s) {
  const a = S.arena;
  const proj = projector("top", s, true);
  if (!a || !proj) return;
  g.save();
  g.strokeStyle = "#1c2631";
  g.lineWidth = 1;
  for (let x = Math.ceil(a.xmin / 0.5) * 0.5; x <= a.xmax + 1e-9; x += 0.5) polyline(g, [proj([x, a.ymin]), proj([x, a.ymax])], "#1c2631", 1);
  for (let y = Math.ceil(a.ymin / 0.5) * 0.5; y <= a.ymax + 1e-9; y += 0.5) polyline(g, [proj([a.xmin, y]), proj([a.xmax, y])], "#1c2631", 1);
  const corners = [[a.xmin, a.ymin], [a.xmax, a.ymin], [a.xmax, a.ymax], [a.xmin, a.ymax], [a.xmin, a.ymin]];
  polyline(g, corners.map(proj), "#8a98a8", 1.5, [6, 6]);
  g.restore();
}

function drawBoxes(g, boxes, s) {
  boxes.forEach((b, i) => {
    const c = COLORS[i % COLORS.length];
    // boxes are slice-like [min, max) in pixel indices: pixel i covers canvas [i * s, (i + 1) * s)
    const x0 = b.box.col_min * s, y0 = b.box.row_min * s;
    const w = (b.box.col_max - b.box.col_min) * s, h = (b.box.row_max - b.box.row_min) * s;
    g.save();
    g.strokeStyle = c;
    g.lineWidth = 2;
    if (b.dashed) g.setLineDash([6, 4]);
    g.strokeRect(x0, y0, w, h);
    g.setLineDash([]);
    const label = `${b.label} ${fmt(b.score, 2)}`;
    g.font = "600 13px sans-serif";
    const tw = g.measureText(label).width + 8;
    const ly = y0 > 18 ? y0 - 18 : Math.min(y0 + h, g.canvas.height - 18);
    const lx = Math.max(0, Math.min(x0 - 1, g.canvas.width - tw));  // keep the label inside the picture
    g.fillStyle = c;
    g.fillRect(lx, ly, tw, 18);
    g.fillStyle = "#0b0f13";
    g.fillText(label, lx + 4, ly + 13);
    g.restore();
  });
}

function polyline(g, pts, color, width, dash) {
  const q = pts.filter(Boolean);
  if (q.length < 2) return;
  g.save();
  g.strokeStyle = color;
  g.lineWidth = width;
  g.lineJoin = g.lineCap = "round";
  if (dash) g.setLineDash(dash);
  g.beginPath();
  q.forEach((p, k) => (k ? g.lineTo(p[0], p[1]) : g.moveTo(p[0], p[1])));
  g.stroke();
  g.restore();
}

function drawTopOverlay(g, v, s) {
  const proj = projector("top", s, true);
  if (!proj) return;
  const planned = getComputedStyle(document.documentElement).getPropertyValue("--planned").trim();
  const flown = getComputedStyle(document.documentElement).getPropertyValue("--flown").trim();
  if (v) {
    // planned paths: the flown legs' plans when the mission ran, else the agent's previews
    const legs = v.result ? v.result.legs || [] : [];
    if (legs.some((l) => (l.planned_path_world || []).length)) {
      for (const leg of legs) polyline(g, (leg.planned_path_world || []).map(proj), planned, 4, [8, 5]);
    } else {
      for (const tr of v.previews) {
        const pts = tr.view === "top" && (tr.path_px || []).length
          ? tr.path_px.map(([r, c]) => [(c + 0.5) * s, (r + 0.5) * s]) : (tr.path_world || []).map(proj);
        polyline(g, pts, planned, 4, [8, 5]);
      }
    }
  }
  if (S.fleet) {  // each drone's reserved leg in the fleet's sky, thin and dashed in its colour
    for (const id of S.ids) {
      const leg = (S.drones.get(id) || {}).leg;
      if (leg) polyline(g, (leg.points || []).map(proj), droneColor(id), 2, [3, 4]);
    }
  }
  if (v) {
    const tracks = [...(S.tracks.get(S.current) || new Map()).entries()];
    for (const [id, track] of tracks) {  // thinner than the plan, so both show where they overlap
      polyline(g, track.map(proj), S.fleet ? droneColor(id) : flown, 2);
    }
    if (v.result && !tracks.some(([, t]) => t.length)) {  // no sampled track (mission from before this page)
      const ends = (v.result.legs || []).filter((l) => l.flown).map((l) => proj(l.flown.final_position));
      polyline(g, ends, flown, 2, [2, 4]);
    }
  }
  for (const id of S.fleet ? S.ids : [S.sel]) drawDrone(g, proj, id);
  if (v) {  // goals last, so the drone sitting on a reached goal does not hide its number
    for (const leg of (v.plan && v.plan.legs) || []) {
      const p = proj(leg.goal_world);
      if (!p) continue;
      const c = COLORS[leg.index % COLORS.length];
      g.save();
      g.fillStyle = c;
      g.strokeStyle = "#0b0f13";
      g.lineWidth = 2;
      g.beginPath();
      g.arc(p[0], p[1], 11, 0, 2 * Math.PI);
      g.fill();
      g.stroke();
      g.fillStyle = "#0b0f13";
      g.font = "700 13px sans-serif";
      g.textAlign = "center";
      g.fillText(String(leg.index + 1), p[0], p[1] + 4.5);
      g.restore();
    }
  }
}

/** A drone on the map: a disc with a heading tick; on a fleet in its own colour with its id (a red ring:
 *  its link is lost), alone green (red: link lost) as it always was. */
function drawDrone(g, proj, id) {
  const st = S.states.get(id);
  if (!st || !st.position) return;
  const p = proj(st.position);
  const yaw = st.yaw || 0;
  const h = proj([st.position[0] + 0.18 * Math.cos(yaw), st.position[1] + 0.18 * Math.sin(yaw), st.position[2]]);
  if (!p) return;
  g.save();
  if (h) polyline(g, [p, h], "#ffffff", 3);
  g.fillStyle = S.fleet ? droneColor(id) : st.link_ok ? "#3ecf8e" : "#ff5c6c";
  g.strokeStyle = S.fleet && !st.link_ok ? "#ff5c6c" : "#ffffff";
  g.lineWidth = S.fleet && !st.link_ok ? 3 : 2;
  g.beginPath();
  g.arc(p[0], p[1], 8, 0, 2 * Math.PI);
  g.fill();
  g.stroke();
  if (S.fleet) {
    g.font = "600 12px sans-serif";
    const tw = g.measureText(id).width + 8;
    const lx = Math.max(0, Math.min(p[0] + 11, g.canvas.width - tw)), ly = Math.max(0, p[1] - 24);
    g.fillStyle = "rgba(11, 15, 19, 0.8)";
    g.fillRect(lx, ly, tw, 17);
    g.fillStyle = droneColor(id);
    g.fillText(id, lx + 4, ly + 13);
  }
  g.restore();
}

// ---- forms -----------------------------------------------------------------------------------------------
function showError(text) {
  $("form-error").textContent = text || "";
}

function newKey() {
  if (window.crypto && crypto.randomUUID) return crypto.randomUUID();
  return "k-" + Date.now().toString(36) + "-" + Math.random().toString(36).slice(2);
}

async function submitMission(ev) {
  ev.preventDefault();
  showError("");
  const instruction = $("instruction").value.trim();
  if (!instruction) return;
  $("submit").disabled = true;
  try {
    const m = await apiJson("/missions", {
      method: "POST", body: JSON.stringify({ instruction, agent: $("agent").value }),
      headers: { "Content-Type": "application/json", "Idempotency-Key": newKey() },
    });
    S.missions.set(m.id, summaryOf(m));
    S.full.set(m.id, m);
    addEvents(m.id, m.events || []);
    renderMissionList();
    selectMission(m.id);
  } catch (e) {
    if (!(e instanceof AuthError)) showError(String(e.message || e));
  } finally {
    $("submit").disabled = false;
  }
}

async function abortMission() {
  const id = S.current;
  if (!id) return;
  $("abort").disabled = true;
  try {
    const m = await apiJson(`/missions/${encodeURIComponent(id)}/abort`, {
      method: "POST", body: JSON.stringify({ reason: "operator pressed abort on the dashboard" }),
      headers: { "Content-Type": "application/json" },
    });
    S.missions.set(m.id, summaryOf(m));
    S.full.set(m.id, m);
    addEvents(m.id, m.events || []);
    renderMission();
    renderMissionList();
  } catch (e) {
    if (!(e instanceof AuthError)) showError(String(e.message || e));
    renderMission();
  }
}

function init() {
  takeTokenFromUrl();
  $("token-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    sessionStorage.setItem(TOKEN_KEY, $("token-input").value.trim());
    $("token-input").value = "";
    $("token-dialog").hidden = true;
    const waiters = tokenWaiters;
    tokenWaiters = [];
    waiters.forEach((w) => w());
    refreshViews();
    if (S.current) selectMission(S.current);
  });
  $("token-button").addEventListener("click", () => askToken(""));
  $("mission-form").addEventListener("submit", submitMission);
  $("instruction").addEventListener("keydown", (ev) => {
    if (ev.key === "Enter" && !ev.shiftKey) {
      ev.preventDefault();
      $("mission-form").requestSubmit();
    }
  });
  $("abort").addEventListener("click", abortMission);
  for (const b of document.querySelectorAll("#fpv-show button")) {
    b.addEventListener("click", () => {
      S.fpvShow = b.dataset.show;
      for (const o of document.querySelectorAll("#fpv-show button")) o.classList.toggle("on", o === b);
      drawView("fpv");
    });
  }
  drawView("top");
  drawView("fpv");
  setInterval(() => {  // the drone keeps observing while it flies: keep the pictures fresh
    const cur = S.current && S.missions.get(S.current);
    const flying = S.fleet && [...S.states.values()].some((s) => s.executing);  // a fleet: any drone flying
    if ((cur && cur.status === "running") || flying) refreshViews();
  }, 3000);
  liveFeed();
}

document.addEventListener("DOMContentLoaded", init);
