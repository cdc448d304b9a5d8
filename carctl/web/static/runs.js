/* carctl HUD: the car's runs (telemetry CSVs, MCAP recordings) and the record switch.
 *
 * A panel of its own, built here so index.html needs only the <script> line. Every call
 * carries the HUD token (the same one hud.js keeps), downloads included: a file is fetched
 * with the Authorization header and handed to the browser as a blob, since a plain link
 * cannot carry the header. A report opens the same way in a new tab.
 */
(function () {
  "use strict";

  const REFRESH_MS = 5000;

  function token() {
    const hud = window.carctlHud;
    if (hud && hud.token) return hud.token;
    try { return localStorage.getItem("carctl.token") || ""; } catch (e) { return ""; }
  }

  async function call(path, options) {
    const opts = Object.assign({}, options || {});
    opts.headers = Object.assign({ Authorization: "Bearer " + token() }, opts.headers || {});
    const r = await fetch(path, opts);
    if (!r.ok) throw new Error(r.status + " " + (await r.text()));
    return r;
  }

  function el(tag, attrs, text) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
    if (text !== undefined) e.textContent = text;
    return e;
  }

  function size(bytes) {
    if (bytes >= 1e9) return (bytes / 1e9).toFixed(2) + " GB";
    if (bytes >= 1e6) return (bytes / 1e6).toFixed(1) + " MB";
    return (bytes / 1e3).toFixed(1) + " kB";
  }

  // ---- the panel ----------------------------------------------------------------------
  const section = el("section", { id: "runs", class: "card", "aria-label": "Runs" });
  const head = el("div", { class: "row" });
  head.appendChild(el("h2", {}, "Runs"));
  const recState = el("span", { id: "rec-state", class: "hint" }, "");
  const recBtn = el("button", { id: "rec-btn", type: "button" }, "record");
  const refreshBtn = el("button", { id: "runs-refresh", type: "button" }, "refresh");
  head.append(recState, recBtn, refreshBtn);
  const table = el("table", { id: "runs-table" });
  table.style.width = "100%";
  table.style.borderCollapse = "collapse";
  table.style.font = ".8rem/1.4 ui-monospace, monospace";
  const body = el("tbody");
  table.appendChild(body);
  const msg = el("p", { id: "runs-msg", class: "hint" }, "");
  section.append(head, table, msg);
  (document.querySelector("main") || document.body).appendChild(section);

  async function download(run) {
    const r = await call(`/api/runs/${run.kind}/${encodeURIComponent(run.name)}`);
    const url = URL.createObjectURL(await r.blob());
    const a = el("a", { href: url, download: run.name });
    document.body.appendChild(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 60000);
  }

  async function report(run) {
    const tab = window.open("", "_blank");
    const r = await call(`/api/runs/${run.kind}/${encodeURIComponent(run.name)}/report`);
    const blob = new Blob([await r.text()], { type: "text/html" });
    const url = URL.createObjectURL(blob);
    if (tab) tab.location.href = url; else window.location.href = url;
    setTimeout(() => URL.revokeObjectURL(url), 60000);
  }

  function guarded(fn) {
    return () => fn().catch((e) => { msg.textContent = String(e.message || e); });
  }

  function row(run) {
    const tr = el("tr");
    tr.style.borderBottom = "1px solid #232a32";
    const when = new Date(run.modified).toLocaleString();
    const cells = [
      el("td", {}, run.name),
      el("td", {}, run.kind === "recordings" ? "mcap" : "csv"),
      el("td", {}, size(run.size)),
      el("td", {}, when),
    ];
    cells[0].style.wordBreak = "break-all";
    cells[2].style.whiteSpace = "nowrap";
    tr.append(...cells);
    const actions = el("td");
    const dl = el("button", { type: "button", class: "ghost" }, "download");
    dl.addEventListener("click", guarded(() => download(run)));
    actions.appendChild(dl);
    if (run.kind === "telemetry") {
      const rep = el("button", { type: "button", class: "ghost" }, "report");
      rep.addEventListener("click", guarded(() => report(run)));
      actions.appendChild(rep);
    }
    tr.appendChild(actions);
    return tr;
  }

  function showRecord(rec) {
    recBtn.disabled = rec.available === false;
    recBtn.textContent = rec.recording ? "stop recording" : "record";
    recBtn.setAttribute("aria-pressed", rec.recording ? "true" : "false");
    recState.textContent = rec.recording ? "● recording " + rec.path.split("/").pop() : "";
  }

  async function refresh() {
    if (!token()) { msg.textContent = "set the token to list the runs"; return; }
    const data = await (await call("/api/runs")).json();
    body.replaceChildren(...data.runs.map(row));
    msg.textContent = data.runs.length ? "" : "no runs yet";
    showRecord(data.record);
  }

  recBtn.addEventListener("click", guarded(async () => {
    const r = await call("/api/record", {
      method: "POST",
      headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ action: "toggle" }),
    });
    showRecord((await r.json()).record);
    await refresh();
  }));
  refreshBtn.addEventListener("click", guarded(refresh));
  setInterval(() => { if (!document.hidden) guarded(refresh)(); }, REFRESH_MS);
  guarded(refresh)();
})();
