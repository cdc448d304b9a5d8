/* carctl HUD: the race view (docs/hud.md#race-view).
 *
 * A panel of its own: the race driver's map (walls as dots), its raceline coloured by the
 * planned speed (blue slow → red fast), the car's pose with its localisation confidence
 * (the share of scan points matched to the map), the phase and the mapping progress, and
 * a lap table. The map and the line arrive once per change ("racemap"), the pose with
 * every telemetry row (the Race.* cells), the table when a lap ends ("racelaps"). It
 * listens through hud.js's carctlHud.onMessage and touches nothing else on the page.
 */
(function () {
  "use strict";

  const section = document.getElementById("raceview");
  const canvas = document.getElementById("race-map");
  const ctx = canvas.getContext("2d");
  const status = document.getElementById("race-status");
  const tbody = document.querySelector("#race-laps tbody");
  const view = { walls: [], line: [], vMax: 0, pose: null, phase: "", inliers: null,
    nodes: null, error: null, dirty: false, bounds: null };

  function speedColour(v, vMax) {
    const f = vMax > 0 ? Math.max(0, Math.min(1, v / vMax)) : 0;
    return "hsl(" + Math.round(220 - 220 * f) + ", 90%, 55%)";
  }

  function confidenceColour(inliers) {
    if (inliers === null) return "#8b95a3";
    return inliers >= 0.6 ? "#3ec46d" : inliers >= 0.35 ? "#f0b429" : "#ef5350";
  }

  function bounds() {
    let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
    for (const p of view.walls.concat(view.line)) {
      x0 = Math.min(x0, p[0]); x1 = Math.max(x1, p[0]);
      y0 = Math.min(y0, p[1]); y1 = Math.max(y1, p[1]);
    }
    return isFinite(x0) ? { x0, y0, x1, y1 } : null;
  }

  function draw() {
    view.dirty = false;
    const dpr = window.devicePixelRatio || 1;
    const w = Math.round(canvas.clientWidth * dpr), h = Math.round(canvas.clientHeight * dpr);
    if (!w || !h) return;
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
    ctx.fillStyle = "#0c0e11";
    ctx.fillRect(0, 0, w, h);
    const b = view.bounds;
    if (!b) return;
    // Map frame in cm, y up; uniform scale with a margin, centred.
    const pad = 12 * dpr;
    const s = Math.min((w - 2 * pad) / Math.max(1, b.x1 - b.x0), (h - 2 * pad) / Math.max(1, b.y1 - b.y0));
    const ox = (w - s * (b.x1 - b.x0)) / 2, oy = (h - s * (b.y1 - b.y0)) / 2;
    const X = (x) => ox + (x - b.x0) * s, Y = (y) => h - oy - (y - b.y0) * s;
    ctx.fillStyle = "#9aa4b1";
    const dot = Math.max(1, 1.5 * dpr);
    for (const p of view.walls) ctx.fillRect(X(p[0]) - dot / 2, Y(p[1]) - dot / 2, dot, dot);
    ctx.lineWidth = 3 * dpr;
    const n = view.line.length;
    for (let i = 0; i < n; i++) {
      const p = view.line[i], q = view.line[(i + 1) % n];
      ctx.strokeStyle = speedColour(p[2] / 100, view.vMax);
      ctx.beginPath(); ctx.moveTo(X(p[0]), Y(p[1])); ctx.lineTo(X(q[0]), Y(q[1])); ctx.stroke();
    }
    if (view.pose) drawCar(X(view.pose[0] * 100), Y(view.pose[1] * 100), view.pose[2], dpr);
    // What the last drawing drew, for the browser tests (the CSP allows them no eval).
    section.dataset.drawnLine = String(n);
    section.dataset.drawn = String(Number(section.dataset.drawn || 0) + 1);
  }

  function drawCar(x, y, yaw, dpr) {
    const r = 9 * dpr;
    ctx.save();
    ctx.translate(x, y);
    ctx.rotate(-yaw); // canvas y points down
    ctx.fillStyle = confidenceColour(view.inliers);
    ctx.strokeStyle = "#e6e9ee";
    ctx.lineWidth = 1.5 * dpr;
    ctx.beginPath(); ctx.moveTo(r, 0); ctx.lineTo(-r * 0.7, r * 0.6); ctx.lineTo(-r * 0.7, -r * 0.6);
    ctx.closePath(); ctx.fill(); ctx.stroke();
    ctx.restore();
  }

  function schedule() {
    if (view.dirty) return;
    view.dirty = true;
    requestAnimationFrame(draw);
  }

  const fmt = (v, digits) => (v === null || v === undefined ? "—" : Number(v).toFixed(digits));

  function onMap(m) {
    view.walls = Array.isArray(m.walls) ? m.walls : [];
    view.line = Array.isArray(m.line) ? m.line : [];
    view.vMax = Number(m.v_max) || 0;
    view.bounds = bounds();
    section.dataset.walls = String(view.walls.length);
    section.dataset.line = String(view.line.length);
    document.getElementById("race-vmax").textContent = fmt(view.vMax, 1);
    schedule();
  }

  function onTelemetry(m) {
    const row = m.row || {};
    if (row["Race.phase"] === undefined) return;
    view.phase = String(row["Race.phase"]);
    view.inliers = typeof row["Race.inliers"] === "number" ? row["Race.inliers"] : null;
    view.nodes = typeof row["Race.nodes"] === "number" ? row["Race.nodes"] : null;
    view.error = typeof row["Race.lateral_error"] === "number" ? row["Race.lateral_error"] : null;
    const x = row["Race.x"], y = row["Race.y"], yaw = row["Race.yaw"];
    view.pose = typeof x === "number" && typeof y === "number" && typeof yaw === "number"
      ? [x, y, yaw] : null;
    section.dataset.phase = view.phase;
    section.dataset.pose = view.pose ? "1" : "0";
    let text = view.phase;
    if (view.phase === "mapping" || view.phase === "planning") {
      text += view.nodes !== null ? " · " + view.nodes + " nodes" : "";
    } else {
      text += " · confidence " + (view.inliers === null ? "—" : Math.round(view.inliers * 100) + " %");
      if (view.error !== null) text += " · lateral " + fmt(view.error * 100, 0) + " cm";
    }
    status.textContent = text;
    status.className = "pill " + (view.phase === "racing" ? "ok" : view.phase === "lost" ? "bad" : "warn");
    if (view.bounds) schedule();
  }

  function cell(text) {
    const td = document.createElement("td");
    td.textContent = text;
    return td;
  }

  function onLaps(m) {
    const laps = Array.isArray(m.laps) ? m.laps : [];
    const rows = laps.slice().reverse().map((lap) => {
      const tr = document.createElement("tr");
      const delta = lap.delta === null || lap.delta === undefined ? "—"
        : lap.delta === 0 ? "best" : "+" + fmt(lap.delta, 2);
      tr.append(cell(String(lap.lap)), cell(fmt(lap.time, 2)), cell(delta), cell(fmt(lap.min_wall, 2)),
        cell(lap.max_error === null ? "—" : fmt(lap.max_error * 100, 1)),
        cell(lap.mean_error === null ? "—" : fmt(lap.mean_error * 100, 1)));
      return tr;
    });
    tbody.replaceChildren(...rows);
    section.dataset.laps = String(laps.length);
  }

  const hud = window.carctlHud;
  if (!hud || typeof hud.onMessage !== "function") return;
  hud.onMessage((msg) => {
    if (msg.type === "racemap") onMap(msg);
    else if (msg.type === "telemetry") onTelemetry(msg);
    else if (msg.type === "racelaps") onLaps(msg);
  });
  new ResizeObserver(schedule).observe(canvas);
})();
