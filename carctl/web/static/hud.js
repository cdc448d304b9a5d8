/* carctl HUD: websocket client, live values, plots, scan view, parameters, hold-to-drive.
 *
 * The server sends only the newest values; this page draws at most once per animation frame
 * and never queues redraws. Parameter edits send only the newest value of each parameter
 * (at most every PARAM_SEND_MS), and the server's echo updates a control only while nobody is
 * touching it, so the echo never fights the user's finger. Hold-to-drive beats every 50 ms
 * while held and stops on release, blur, a hidden tab and a lost connection.
 *
 * The server streams nothing before the token: the first websocket message is
 * {type: "auth", token}, and every /api call carries it as a Bearer header. A wrong token
 * closes the socket with code 4001; the page then waits for a new token instead of
 * knocking again. A spectator's token gets the live view with the controls disabled.
 */
(function () {
  "use strict";

  const HEARTBEAT_MS = 50;
  const PARAM_SEND_MS = 80;
  const DEBUG_MS = 200;
  const MAX_SAMPLES = 4000;
  const MAX_EVENTS = 20;
  const CLOSE_UNAUTHORIZED = 4001;

  const $ = (id) => document.getElementById(id);
  const state = {
    ws: null, client: "", role: "", connected: false, reconnectMs: 500, refused: false,
    token: "", schema: [], byName: new Map(), values: {},
    row: null, laps: null, events: [], scan: null,
    paused: false, windowS: 30, dirtyPlots: false, dirtyScan: false, lastDebug: 0,
    holding: false, beatTimer: 0, msgId: 0,
    pending: new Map(), sendTimer: 0, editing: new Set(),
  };
  window.carctlHud = state; // for the browser tests and for poking at it in a console

  // ---- token --------------------------------------------------------------------------
  function readToken() {
    const m = /(?:^|[#&])token=([^&]*)/.exec(location.hash);
    if (m) {
      const t = decodeURIComponent(m[1]);
      try { localStorage.setItem("carctl.token", t); } catch (e) { /* private mode */ }
      history.replaceState(null, "", location.pathname + location.search);
      return t;
    }
    try { return localStorage.getItem("carctl.token") || ""; } catch (e) { return ""; }
  }
  state.token = readToken();
  $("token-btn").addEventListener("click", () => {
    const t = prompt("Access token (printed by carctl at start):", state.token);
    if (t !== null) {
      state.token = t.trim();
      try { localStorage.setItem("carctl.token", state.token); } catch (e) { /* ignore */ }
      toast("token set");
      reconnect();
    }
  });

  let toastTimer = 0;
  function toast(text, bad) {
    const el = $("toast");
    el.textContent = text;
    el.className = bad ? "bad" : "";
    el.hidden = false;
    clearTimeout(toastTimer);
    toastTimer = setTimeout(() => { el.hidden = true; }, bad ? 5000 : 2000);
  }

  // ---- websocket ----------------------------------------------------------------------
  let reconnectTimer = 0;
  function connect() {
    clearTimeout(reconnectTimer);
    reconnectTimer = 0;
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const ws = new WebSocket(proto + "//" + location.host + "/ws");
    state.ws = ws;
    // Nothing arrives before the token: it goes first, then the server says hello.
    ws.onopen = () => { ws.send(JSON.stringify({ type: "auth", token: state.token })); };
    ws.onclose = (ev) => {
      if (state.ws !== ws) return; // replaced by a new connection (a new token)
      state.connected = false; state.refused = ev.code === CLOSE_UNAUTHORIZED;
      setConn(); stopHold();
      if (state.refused) {
        // Knocking again with the same token cannot help: wait for a new one.
        document.body.dataset.auth = "refused";
        toast("wrong or missing token: tap 'token' to enter the one carctl printed", true);
        return;
      }
      reconnectTimer = setTimeout(connect, state.reconnectMs);
      state.reconnectMs = Math.min(5000, state.reconnectMs * 2);
    };
    ws.onmessage = (ev) => {
      let msg;
      try { msg = JSON.parse(ev.data); } catch (e) { return; }
      const h = handlers[msg.type];
      if (h) h(msg);
    };
  }
  function reconnect() {
    state.refused = false;
    const old = state.ws;
    state.ws = null;
    if (old) old.close();
    connect();
    if (!state.schema.length) loadSchema();
    refreshPresets().catch(() => {});
  }
  function send(msg) {
    if (!state.ws || state.ws.readyState !== WebSocket.OPEN) return false;
    state.ws.send(JSON.stringify(msg));
    return true;
  }
  function setConn() {
    const el = $("conn");
    const watching = state.connected && state.role === "spectator";
    el.textContent = !state.connected ? (state.refused ? "no access" : "offline")
      : watching ? "live · spectator" : "live";
    el.className = "pill " + (state.connected ? "ok" : "bad");
  }

  const handlers = {
    hello(m) {
      state.client = m.client; state.role = m.role || "driver"; pendingIds.clear();
      state.connected = true; state.reconnectMs = 500;
      document.body.dataset.auth = state.role;
      document.body.classList.toggle("spectator", state.role === "spectator");
      hold.disabled = state.role === "spectator";
      setConn();
    },
    events(m) { state.events = (m.events || []).slice(-MAX_EVENTS); renderEvents(); },
    telemetry(m) { onTelemetry(m); },
    scan(m) { state.scan = m; state.dirtyScan = true; schedule(); },
    params(m) { onParams(m); },
    accepted(m) {
      // The reply carries the values the server applied and may overtake their echo (the
      // hub sends that with its next round): take them, so that once the last change of a
      // control is confirmed it shows the server's value, not an older echo.
      if (m.values && typeof m.values === "object") Object.assign(state.values, m.values);
      const name = pendingIds.get(m.id);
      pendingIds.delete(m.id);
      if (name) applyServer(name);
    },
    refused(m) { onRefused(m); },
    pong() {},
  };

  // ---- live values --------------------------------------------------------------------
  const fmt = (v, d) => (typeof v === "number" && isFinite(v) ? v.toFixed(d) : "—");
  function clock(s) {
    if (typeof s !== "number" || !isFinite(s)) return "—";
    const m = Math.floor(s / 60);
    const r = s - m * 60;
    return m + ":" + (r < 10 ? "0" : "") + r.toFixed(1);
  }
  function setText(id, text) {
    const el = $(id);
    if (el.textContent !== text) el.textContent = text;
  }
  function setPill(id, text, cls) {
    const el = $(id);
    setText(id, text);
    const c = "pill " + cls;
    if (el.className !== c) el.className = c;
  }

  function onTelemetry(m) {
    const r = m.row;
    state.row = r; state.laps = m.laps;
    setText("speed", fmt(r.Speed, 2));
    setText("maxspeed", fmt(r.Maxspeed, 2));
    setText("accel", fmt(r.Acceleration, 2));
    setText("rpm", fmt(r.RPM, 0));
    setText("steer", fmt(r.Angle, 1));
    setText("elapsed", clock(r.Time));
    setText("distance", fmt(r.Distance, 1));
    const mode = r.DriveMode || "—";
    setPill("mode", mode, mode === "AUTONOMOUS" || mode === "MANUAL" ? "ok" : "warn");
    setText("reason", r.Safety || "—");
    $("reason").title = r.Safety || ""; // the full text when it is cut off
    const dm = r.Deadman;
    if (typeof dm === "string" && dm) {
      setPill("deadman", "dead-man " + dm, /^(released|none)/.test(dm) ? "warn" : "ok");
    }
    else setPill("deadman", state.holding ? "dead-man held (this HUD)" : "dead-man released",
      state.holding ? "ok" : "warn");
    const v = r.VIn;
    const charge = typeof r.Charge === "number" ? " · " + Math.round(r.Charge) + "%" : "";
    setPill("battery", (typeof v === "number" ? v.toFixed(1) : "—") + " V" + charge,
      typeof v === "number" && v < 10.8 ? "bad" : "");
    const laps = m.laps || {};
    setText("lapcount", String(laps.count || 0));
    setText("lap-last", clock(laps.last));
    setText("lap-best", clock(laps.best));
    setText("lap-avg", clock(laps.avg));
    addSample(r);
    const now = performance.now();
    if (now - state.lastDebug > DEBUG_MS) { state.lastDebug = now; renderDebug(r); }
  }

  const EVENT_NAMES = {
    fault: "fault", estop: "emergency stop", battery_low: "battery low",
    battery_cutoff: "battery cut-off", deadman_lost: "dead-man lost",
  };
  function renderEvents() {
    // Newest first; at most MAX_EVENTS (the server keeps as many).
    const ol = $("event-list");
    ol.replaceChildren(...state.events.slice().reverse().map((e) => {
      const li = document.createElement("li");
      li.className = "ev-" + String(e.kind || "").replace(/[^a-z_]/g, "");
      li.textContent = (typeof e.time === "number" ? clock(e.time) + " " : "") +
        [EVENT_NAMES[e.kind] || e.kind, e.reason].filter(Boolean).join(": ");
      return li;
    }));
  }

  const debugCells = new Map();
  function renderDebug(r) {
    if (!$("debug").querySelector("details").open) return;
    const body = $("debug-table").tBodies[0];
    for (const k of Object.keys(r)) {
      let td = debugCells.get(k);
      if (!td) {
        const tr = body.insertRow();
        tr.insertCell().textContent = k;
        td = tr.insertCell();
        debugCells.set(k, td);
      }
      const v = r[k];
      td.textContent = typeof v === "number" ? (Number.isInteger(v) ? String(v) : v.toFixed(4)) : String(v);
    }
    fetch("/api/stats", { headers: authHeader() }).then((x) => x.json()).then((s) => {
      $("stats").textContent = "server: " + Object.entries(s).map(([k, v]) => k + " " + v).join(" · ");
    }).catch(() => {});
  }

  // ---- plots --------------------------------------------------------------------------
  const series = { t: [], speed: [], max: [], accel: [], accelSmooth: [], steer: [] };
  function addSample(r) {
    if (typeof r.Time !== "number") return;
    const s = series;
    if (s.t.length && r.Time < s.t[s.t.length - 1]) for (const k in s) s[k].length = 0; // new run
    s.t.push(r.Time); s.speed.push(r.Speed); s.max.push(r.Maxspeed); s.accel.push(r.Acceleration);
    s.accelSmooth.push(r.AccelerationSmooth); s.steer.push(r.Angle);
    const horizon = r.Time - 120;
    let drop = 0;
    while (drop < s.t.length && (s.t[drop] < horizon || s.t.length - drop > MAX_SAMPLES)) drop++;
    if (drop) for (const k in s) s[k].splice(0, drop);
    state.dirtyPlots = true;
    schedule();
  }

  const plots = [];
  function makePlot(id, title, lines) {
    const el = $(id);
    const opts = {
      title, width: Math.max(200, el.clientWidth), height: 130,
      scales: { x: { time: false } },
      cursor: { sync: { key: "hud" }, drag: { x: true, y: false } },
      legend: { live: true },
      axes: [
        { stroke: "#8b95a3", grid: { stroke: "#2c333d" } },
        { stroke: "#8b95a3", grid: { stroke: "#2c333d" }, size: 44 },
      ],
      series: [{ label: "t (s)" }].concat(lines.map((l) => ({ label: l[0], stroke: l[1], width: 1.5 }))),
      hooks: { setSelect: [(u) => { if (u.select.width > 4) setPaused(true); }] },
    };
    const plot = new uPlot(opts, [[], ...lines.map(() => [])], el);
    plot.keys = lines.map((l) => l[2]);
    el.addEventListener("dblclick", () => { if (state.paused) setPaused(false); });
    new ResizeObserver(() => plot.setSize({ width: Math.max(200, el.clientWidth), height: 130 })).observe(el);
    plots.push(plot);
  }
  function drawPlots() {
    const s = series;
    if (!s.t.length) return;
    const t1 = s.t[s.t.length - 1];
    let i0 = 0;
    while (i0 < s.t.length && s.t[i0] < t1 - state.windowS) i0++;
    for (const p of plots) {
      p.setData([s.t.slice(i0)].concat(p.keys.map((k) => s[k].slice(i0))));
    }
  }
  function setPaused(p) {
    state.paused = p;
    $("pause").textContent = p ? "resume" : "pause";
    if (!p) { state.dirtyPlots = true; schedule(); }
  }
  $("pause").addEventListener("click", () => setPaused(!state.paused));
  $("window").addEventListener("change", (e) => { state.windowS = Number(e.target.value); state.dirtyPlots = true; schedule(); });

  // ---- scan view ----------------------------------------------------------------------
  const canvas = $("scan");
  const ctx = canvas.getContext("2d");
  function drawScan() {
    const m = state.scan;
    const dpr = window.devicePixelRatio || 1;
    const w = Math.round(canvas.clientWidth * dpr), h = Math.round(canvas.clientHeight * dpr);
    if (!w || !h) return;
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
    const range = Number($("scan-range").value);
    const scale = (h * 0.78) / range;
    const cx = w / 2, cy = h * 0.82;
    const X = (p) => cx - p[1] * scale, Y = (p) => cy - p[0] * scale;
    ctx.clearRect(0, 0, w, h);
    ctx.strokeStyle = "#232a32"; ctx.lineWidth = 1;
    for (let d = 1; d <= range; d += range > 10 ? 5 : 1) {
      ctx.beginPath(); ctx.arc(cx, cy, d * scale, 0, 2 * Math.PI); ctx.stroke();
    }
    ctx.fillStyle = "#e6e9ee"; // the car, 0.5 m × 0.3 m, x forward = up
    ctx.fillRect(cx - 0.15 * scale, cy - 0.2 * scale, 0.3 * scale, 0.5 * scale);
    if (!m) return;
    const dot = (pts, color, size) => {
      ctx.fillStyle = color;
      const s = size * dpr;
      for (const p of pts) ctx.fillRect(X(p) - s / 2, Y(p) - s / 2, s, s);
    };
    dot(m.points || [], "#9aa4b1", 2.5);
    const o = m.overlay || {};
    drawRecognition(o.recognition, X, Y, scale, dpr);
    dot(o.left_points || [], "#4aa3ff", 3.5);
    dot(o.right_points || [], "#ef5350", 3.5);
    dot(o.upper_points || [], "#3ec46d", 3.5);
    const circle = (c, color) => {
      if (!c || !(c.r < 1000)) return;
      ctx.strokeStyle = color; ctx.lineWidth = 1.5 * dpr; ctx.setLineDash([6 * dpr, 4 * dpr]);
      ctx.beginPath(); ctx.arc(X([c.cx, c.cy]), Y([c.cx, c.cy]), c.r * scale, 0, 2 * Math.PI); ctx.stroke();
      ctx.setLineDash([]);
    };
    circle(o.left_circle, "#4aa3ff"); circle(o.right_circle, "#ef5350"); circle(o.upper_circle, "#3ec46d");
    const mark = (p, color, r) => {
      if (!p) return;
      ctx.fillStyle = color; ctx.beginPath(); ctx.arc(X(p), Y(p), r * dpr, 0, 2 * Math.PI); ctx.fill();
    };
    if (o.target) {
      ctx.strokeStyle = "#e056fd"; ctx.lineWidth = 2 * dpr;
      ctx.beginPath(); ctx.moveTo(cx, cy); ctx.lineTo(X(o.target), Y(o.target)); ctx.stroke();
    }
    mark(o.curve_entry, "#f0b429", 6); mark(o.predicted, "#35d0d0", 5); mark(o.target, "#e056fd", 6);
    ctx.fillStyle = "#8b95a3"; ctx.font = 12 * dpr + "px system-ui";
    const info = [o.curve ? "curve " + o.curve : "", o.limited_by ? "limit: " + o.limited_by : ""];
    ctx.fillText(info.filter(Boolean).join("  ·  "), 8 * dpr, 16 * dpr);
    const rec = o.recognition;
    if (rec) {
      const shown = (rec.voxels || []).length;
      ctx.fillText(rec.voxel_count + " voxels" + (shown < rec.voxel_count ? " (" + shown + " drawn)" : "") +
        " · " + rec.clusters + " clusters · " + (rec.obstacles || []).length + " obstacles", 8 * dpr, 32 * dpr);
    }
    $("rec-legend").hidden = !rec || voxelMode() === "off";
  }
  $("scan-range").addEventListener("change", () => { state.dirtyScan = true; schedule(); });
  $("scan-voxels").addEventListener("change", () => { state.dirtyScan = true; schedule(); });

  // The recognition chain (WF5 with use_voxel): voxels shaded by score, coloured by their
  // wall/obstacle role or by cluster, and each obstacle's box with its centre.
  const ROLE_COLORS = {
    noise: "#5c6673", left: "#4aa3ff", right: "#ef5350", obstacle: "#ff9f1c",
    on_wall: "#9b8cff", wall_piece: "#c7a17a", outside: "#3b4450",
  };
  const CLUSTER_COLORS = ["#4aa3ff", "#ef5350", "#3ec46d", "#f0b429", "#c678dd", "#35d0d0", "#ff9f1c", "#e6e9ee"];
  const voxelMode = () => $("scan-voxels").value;
  function drawRecognition(rec, X, Y, scale, dpr) {
    if (!rec || voxelMode() === "off") return;
    const roles = rec.roles || [];
    const side = Math.max(2 * dpr, (rec.voxel_size || 0.1) * scale * 0.9);
    for (const v of rec.voxels || []) {
      const [x, y, score, cluster, role] = v;
      ctx.globalAlpha = 0.3 + 0.7 * Math.max(0, Math.min(1, score));
      ctx.fillStyle = voxelMode() === "cluster"
        ? (cluster < 0 ? ROLE_COLORS.noise : CLUSTER_COLORS[cluster % CLUSTER_COLORS.length])
        : ROLE_COLORS[roles[role]] || ROLE_COLORS.noise;
      ctx.fillRect(X([x, y]) - side / 2, Y([x, y]) - side / 2, side, side);
    }
    ctx.globalAlpha = 1;
    ctx.strokeStyle = ROLE_COLORS.obstacle; ctx.lineWidth = 2 * dpr;
    for (const b of rec.obstacles || []) {
      // Car frame: x forward (up on the canvas), y left; the box's left edge is y_max.
      const left = X([0, b.y_max]), top = Y([b.x_max, 0]);
      ctx.strokeRect(left, top, X([0, b.y_min]) - left, Y([b.x_min, 0]) - top);
      const c = [X([b.cx, b.cy]), Y([b.cx, b.cy])], r = 5 * dpr;
      ctx.beginPath(); ctx.moveTo(c[0] - r, c[1]); ctx.lineTo(c[0] + r, c[1]);
      ctx.moveTo(c[0], c[1] - r); ctx.lineTo(c[0], c[1] + r); ctx.stroke();
    }
  }

  let frameQueued = false;
  function schedule() {
    if (frameQueued) return;
    frameQueued = true;
    requestAnimationFrame(() => {
      frameQueued = false;
      if (state.dirtyPlots && !state.paused) { state.dirtyPlots = false; drawPlots(); }
      if (state.dirtyScan) { state.dirtyScan = false; drawScan(); }
    });
  }

  // ---- parameters ---------------------------------------------------------------------
  function el(tag, attrs, ...kids) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (k === "class") e.className = v; else if (k === "text") e.textContent = v;
      else e.setAttribute(k, v);
    }
    for (const kid of kids) if (kid) e.append(kid);
    return e;
  }
  const fullName = (p) => p.group + "." + p.name;

  function buildPanel(schema) {
    const root = $("param-groups");
    root.replaceChildren();
    const groups = new Map();
    for (const p of schema) {
      if (!groups.has(p.group)) groups.set(p.group, []);
      groups.get(p.group).push(p);
    }
    for (const [g, list] of groups) {
      const reset = el("button", { type: "button", text: "reset group", "data-group": g });
      reset.addEventListener("click", (e) => {
        e.preventDefault();
        if (confirm("Reset every " + g + " parameter to its default?")) sendReset([g]);
      });
      const det = el("details", { class: "group", "data-group": g },
        el("summary", {}, el("span", { text: g.replace(/_/g, " ") }), reset));
      if (g === "general" || g === "wall_following") det.open = true;
      for (const p of list) det.append(buildParam(p));
      root.append(det);
    }
  }

  function buildParam(p) {
    const name = fullName(p);
    const info = el("button", { type: "button", text: "i", "aria-label": "describe " + p.name });
    const desc = el("div", { class: "desc", text: p.description + describeRange(p) });
    desc.hidden = true;
    info.addEventListener("click", () => { desc.hidden = !desc.hidden; });
    const row = el("div", { class: "param", "data-name": name, title: p.description },
      el("div", { class: "name" }, el("span", { text: p.name }), info));
    const resetBtn = el("button", { type: "button", class: "reset", text: "↺", title: "reset to " + p.default });
    resetBtn.addEventListener("click", () => sendReset([name]));
    row.append(resetBtn, desc);
    const ctl = el("div", { class: "ctl" });
    const w = { p, row };
    if (p.type === "bool") {
      const sw = el("input", { type: "checkbox", class: "switch", "aria-label": p.name });
      sw.addEventListener("change", () => queueParam(name, sw.checked, true));
      w.set = (v) => { sw.checked = !!v; };
      ctl.append(sw);
    } else if (p.type === "enum") {
      // Option values are indices into p.choices, so a numeric choice goes back as a number.
      const sel = el("select", { class: "choice", "aria-label": p.name });
      p.choices.forEach((c, i) => {
        sel.append(el("option", { value: String(i), text: (p.labels && p.labels[i]) || String(c) }));
      });
      sel.addEventListener("focus", () => state.editing.add(name));
      sel.addEventListener("blur", () => { state.editing.delete(name); applyServer(name); });
      sel.addEventListener("change", () => queueParam(name, p.choices[Number(sel.value)], true));
      w.set = (v) => {
        const i = p.choices.indexOf(v);
        sel.value = i >= 0 ? String(i) : "";
      };
      ctl.append(sel);
    } else {
      const step = p.step || (p.type === "int" ? 1 : "any");
      const box = el("input", { type: "number", step: String(step), inputmode: "decimal", "aria-label": p.name });
      if (p.min !== null && p.min !== undefined) box.min = p.min;
      if (p.max !== null && p.max !== undefined) box.max = p.max;
      let slider = null;
      if (typeof p.min === "number" && typeof p.max === "number") {
        slider = el("input", { type: "range", min: p.min, max: p.max, step: String(step), "aria-label": p.name + " slider" });
        const start = () => state.editing.add(name);
        const end = () => { state.editing.delete(name); flushParams(); applyServer(name); };
        slider.addEventListener("pointerdown", start);
        slider.addEventListener("pointerup", end);
        slider.addEventListener("pointercancel", end);
        slider.addEventListener("blur", end);
        slider.addEventListener("input", () => {
          box.value = slider.value;
          row.classList.remove("error");
          queueParam(name, Number(slider.value), false);
        });
        slider.addEventListener("change", () => queueParam(name, Number(slider.value), true));
        ctl.append(slider);
      }
      box.addEventListener("focus", () => state.editing.add(name));
      box.addEventListener("blur", () => { state.editing.delete(name); applyServer(name); });
      box.addEventListener("change", () => {
        const text = box.value.trim();
        const n = Number(text);
        // A value the browser cannot parse is still sent: the server says why it is refused.
        queueParam(name, text === "" || !isFinite(n) ? box.validity.badInput ? "invalid" : text : n, true);
      });
      box.addEventListener("keydown", (e) => { if (e.key === "Enter") box.blur(); });
      w.set = (v) => { box.value = v; if (slider) slider.value = v; };
      ctl.append(box, el("span", { class: "unit", text: p.unit || "" }));
    }
    row.insertBefore(ctl, desc);
    state.byName.set(name, w);
    return row;
  }
  function describeRange(p) {
    if (p.type === "enum") return " (one of " + p.choices.join(", ") + "; default " + p.default + ")";
    if (p.type === "bool") return " (default " + (p.default ? "on" : "off") + ")";
    return " (" + p.min + "…" + p.max + (p.unit ? " " + p.unit : "") + ", step " + p.step + ", default " + p.default + ")";
  }

  function inFlight(name) {
    for (const n of pendingIds.values()) if (n === name) return true;
    return false;
  }
  function applyServer(name) {
    const w = state.byName.get(name);
    // Neither while the user holds the control nor while its own changes are on the way:
    // an echo of an older value must not make the slider jump back.
    if (!w || state.editing.has(name) || inFlight(name) || !(name in state.values)) return;
    const v = state.values[name];
    w.set(v);
    w.row.classList.toggle("changed", v !== w.p.default);
  }
  function onParams(m) {
    state.values = m.values || {};
    for (const name of state.byName.keys()) applyServer(name);
  }
  function onRefused(m) {
    if (m.of === "deadman") {
      $("hold").classList.add("refused");
      toast("drive refused: " + m.reason, true);
      if (/token/.test(m.reason)) stopHold();
      return;
    }
    toast("refused: " + m.reason, true);
    const name = pendingIds.get(m.id);
    pendingIds.delete(m.id);
    const w = name && state.byName.get(name);
    if (w) { w.row.classList.add("error"); state.editing.delete(name); applyServer(name); }
  }

  const pendingIds = new Map();
  function queueParam(name, value, now) {
    state.pending.set(name, value);
    if (now) flushParams();
    else if (!state.sendTimer) state.sendTimer = setTimeout(flushParams, PARAM_SEND_MS);
  }
  function flushParams() {
    clearTimeout(state.sendTimer);
    state.sendTimer = 0;
    if (!state.connected) { if (state.pending.size) toast("offline: change not sent", true); state.pending.clear(); return; }
    for (const [name, value] of state.pending) {
      const id = ++state.msgId;
      pendingIds.set(id, name);
      if (pendingIds.size > 100) pendingIds.delete(pendingIds.keys().next().value);
      send({ type: "param", id, changes: { [name]: value } });
      const w = state.byName.get(name);
      if (w) w.row.classList.remove("error");
    }
    state.pending.clear();
  }
  function sendReset(names) {
    send({ type: "reset", id: ++state.msgId, names });
  }

  // ---- presets ------------------------------------------------------------------------
  function authHeader() { return { Authorization: "Bearer " + state.token }; }
  async function api(method, path) {
    const r = await fetch(path, { method, headers: authHeader() });
    const text = await r.text();
    if (!r.ok) {
      let reason = text;
      try { reason = JSON.parse(text).reason || text; } catch (e) { /* plain text */ }
      throw new Error(r.status + " " + reason);
    }
    return JSON.parse(text);
  }
  async function refreshPresets() {
    const names = await api("GET", "/api/presets");
    $("preset-list").replaceChildren(...names.map((n) => el("option", { value: n, text: n })));
  }
  $("preset-save").addEventListener("click", async () => {
    const name = $("preset-name").value.trim();
    try { await api("POST", "/api/presets/" + encodeURIComponent(name)); toast("saved " + name); refreshPresets(); }
    catch (e) { toast("save refused: " + e.message, true); }
  });
  $("preset-load").addEventListener("click", async () => {
    const name = $("preset-list").value;
    if (!name) return;
    try { await api("POST", "/api/presets/" + encodeURIComponent(name) + "/load"); toast("loaded " + name); }
    catch (e) { toast("load refused: " + e.message, true); }
  });

  // ---- hold to drive ------------------------------------------------------------------
  const hold = $("hold");
  function beat() { send({ type: "deadman", held: true }); }
  function startHold() {
    if (state.holding || !state.connected || state.role === "spectator") return;
    state.holding = true;
    hold.classList.add("held"); hold.classList.remove("refused");
    hold.setAttribute("aria-pressed", "true");
    beat();
    state.beatTimer = setInterval(beat, HEARTBEAT_MS);
  }
  function stopHold() {
    if (!state.holding) return;
    state.holding = false;
    clearInterval(state.beatTimer);
    state.beatTimer = 0;
    hold.classList.remove("held");
    hold.setAttribute("aria-pressed", "false");
    send({ type: "deadman", held: false });
  }
  hold.addEventListener("pointerdown", (e) => {
    e.preventDefault();
    try { hold.setPointerCapture(e.pointerId); } catch (err) { /* synthetic pointer */ }
    startHold();
  });
  for (const ev of ["pointerup", "pointercancel", "lostpointercapture"]) hold.addEventListener(ev, stopHold);
  hold.addEventListener("contextmenu", (e) => e.preventDefault());
  const typing = (t) => t && (t.tagName === "INPUT" || t.tagName === "SELECT" || t.tagName === "TEXTAREA");
  window.addEventListener("keydown", (e) => {
    if (e.code !== "Space" || typing(e.target)) return;
    e.preventDefault();
    if (!e.repeat) startHold();
  });
  window.addEventListener("keyup", (e) => {
    if (e.code !== "Space") return;
    if (!typing(e.target)) e.preventDefault(); // no click on a focused button
    stopHold();
  });
  window.addEventListener("blur", stopHold);
  window.addEventListener("pagehide", stopHold);
  document.addEventListener("visibilitychange", () => { if (document.hidden) stopHold(); });

  // ---- start --------------------------------------------------------------------------
  makePlot("plot-speed", "speed vs driver max (m/s)", [["speed", "#4aa3ff", "speed"], ["max", "#f0b429", "max"]]);
  makePlot("plot-accel", "acceleration (m/s²)", [["raw", "#3ec46d", "accel"], ["smooth", "#9ee6b4", "accelSmooth"]]);
  makePlot("plot-steer", "steering (°)", [["angle", "#c678dd", "steer"]]);
  new ResizeObserver(() => { state.dirtyScan = true; schedule(); }).observe(canvas);
  function loadSchema() {
    api("GET", "/api/params/schema").then((schema) => {
      state.schema = schema;
      buildPanel(schema);
      for (const name of state.byName.keys()) applyServer(name);
      document.body.dataset.ready = "1";
    }).catch((e) => toast("parameters: " + e.message, true));
  }
  loadSchema();
  refreshPresets().catch(() => {});
  connect();
  drawScan();
})();
