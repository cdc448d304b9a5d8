/* The racing layer on the scan canvas (docs/racing.md): each tracked object as its box
 * with its id and a velocity arrow (where it will be in half a second over the ground),
 * the car it follows or passes highlighted, and one line saying what the car does and at
 * which time gap. Fed by the scan overlay's "racing" key (carctl/web/racingview.py);
 * hud.js calls draw() after its own overlay, with its car-frame-to-canvas transform. */
(function () {
  "use strict";

  const ARROW_S = 0.5; // s of travel the velocity arrow spans
  const COLORS = { moving: "#ff6b6b", static: "#8b95a3", leader: "#f0b429" };

  function box(ctx, t, X, Y) {
    const c = Math.cos(t.yaw), s = Math.sin(t.yaw), hl = t.length / 2, hw = t.width / 2;
    const corners = [[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]].map(([a, b]) =>
      [t.x + c * a - s * b, t.y + s * a + c * b]);
    ctx.beginPath();
    corners.forEach((p, i) => (i ? ctx.lineTo(X(p), Y(p)) : ctx.moveTo(X(p), Y(p))));
    ctx.closePath(); ctx.stroke();
  }

  function arrow(ctx, t, X, Y, dpr) {
    const from = [t.x, t.y], to = [t.x + t.vx * ARROW_S, t.y + t.vy * ARROW_S];
    const x0 = X(from), y0 = Y(from), x1 = X(to), y1 = Y(to);
    const len = Math.hypot(x1 - x0, y1 - y0);
    if (len < 3 * dpr) return;
    const ux = (x1 - x0) / len, uy = (y1 - y0) / len, head = 6 * dpr;
    ctx.beginPath(); ctx.moveTo(x0, y0); ctx.lineTo(x1, y1);
    ctx.moveTo(x1, y1); ctx.lineTo(x1 - head * (ux - 0.5 * uy), y1 - head * (uy + 0.5 * ux));
    ctx.moveTo(x1, y1); ctx.lineTo(x1 - head * (ux + 0.5 * uy), y1 - head * (uy - 0.5 * ux));
    ctx.stroke();
  }

  function status(r) {
    const s = (v) => (v === null || v === undefined ? "–" : v.toFixed(2) + " s");
    const m = (v) => (v === null || v === undefined ? "–" : v.toFixed(1) + " m");
    let text = r.mode;
    if (r.mode === "follow") text = "following #" + r.leader + ": gap " + m(r.gap) +
      ", " + s(r.time_gap) + " (set " + s(r.set_time_gap) + ")";
    else if (r.mode === "pass") text = "passing #" + r.leader + " on the " + (r.side || "?");
    else if (r.mode === "abort") text = "pass given up, dropping back";
    else if (r.mode === "return") text = "back to the line";
    if (r.why) text += " · " + r.why;
    return "racing: " + text;
  }

  function draw(ctx, r, X, Y, scale, dpr, h) {
    if (!r) return;
    ctx.lineWidth = 2 * dpr;
    ctx.font = 11 * dpr + "px system-ui";
    for (const t of r.tracks || []) {
      const color = t.id === r.leader ? COLORS.leader : t.moving ? COLORS.moving : COLORS.static;
      ctx.strokeStyle = color; ctx.fillStyle = color;
      box(ctx, t, X, Y);
      if (t.moving) arrow(ctx, t, X, Y, dpr);
      const speed = Math.hypot(t.vx, t.vy);
      ctx.fillText("#" + t.id + " " + speed.toFixed(1) + " m/s", X([t.x, t.y]) + 8 * dpr, Y([t.x, t.y]));
    }
    ctx.fillStyle = "#e6e9ee"; ctx.font = 12 * dpr + "px system-ui";
    ctx.fillText(status(r), 8 * dpr, h - 8 * dpr);
  }

  window.carctlRacing = { draw, status };
})();
