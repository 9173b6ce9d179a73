// gpcd monitor: the daemon's rows from /api/stream (SSE) into uPlot charts over a rolling
// window, the status from /api/status each second. Read-only: nothing here sends a command.
"use strict";
(() => {
  const WINDOW_S = 10;
  const DRAW_MS = 100;
  const STATUS_MS = 1000;
  const STATES = ["disarmed", "idle", "running", "fault", "stopping"];
  const PLOTS = [
    {id: "theta1", title: "θ1 [rad]", series: [["theta1", "θ1", "#1f77b4"],
                                               ["theta1_true", "θ1 true", "#ff7f0e"]]},
    {id: "theta1_dot", title: "θ̇1 [rad/s]", series: [["theta1_dot", "θ̇1", "#1f77b4"]]},
    {id: "theta2_dot", title: "θ̇2 [rad/s]", series: [["theta2_dot", "θ̇2", "#2ca02c"]]},
    {id: "u", title: "u [N m] and the clamp", series: [["u", "u", "#d62728"]], clamp: true},
    {id: "state", title: "state (0 disarmed … 4 stopping)", series: [["state", "state", "#9467bd"]]},
    {id: "timing", title: "wake latency, work [µs]",
     series: [["wake_latency_us", "wake", "#8c564b"], ["work_us", "work", "#e377c2"]]},
  ];
  const READOUTS = ["cycle", "t", "theta1", "theta1_true", "theta1_dot", "theta2_dot", "u",
                    "state", "wake_latency_us", "work_us"];

  const $ = (id) => document.getElementById(id);
  const mon = window.gpcdMonitor = {rows: 0, last: null, arrivals: [], plots: {}, paused: false,
                                    uMax: null, connected: false};
  let buf = null;  // {t: [], <column>: []} of the window
  let columns = null;
  let dirty = false;

  function fresh(cols) {
    const b = {t: []};
    for (const c of cols) b[c] = [];
    return b;
  }

  function build(cols) {
    const host = $("plots");
    host.textContent = "";
    mon.plots = {};
    const width = Math.max(300, Math.floor((host.clientWidth - 12) / 2) - 6);
    for (const p of PLOTS) {
      const present = p.series.filter(([c]) => cols.includes(c));
      if (!present.length) continue;
      const series = [{label: "t [s]"}].concat(present.map(([, label, stroke]) => (
        {label, stroke, width: 1.5, points: {show: false}})));
      if (p.clamp) {
        series.push({label: "+clamp", stroke: "#555", dash: [6, 4], points: {show: false}});
        series.push({label: "−clamp", stroke: "#555", dash: [6, 4], points: {show: false}});
      }
      const div = document.createElement("div");
      div.className = "plot";
      div.id = "plot-" + p.id;
      host.appendChild(div);
      const opts = {title: p.title, width, height: 150, series,
                    scales: {x: {time: false}}, legend: {live: false}, cursor: {show: false},
                    axes: [{}, {size: 60, values: (u, vals) => vals.map((v) => +v.toPrecision(3))}]};
      const u = new uPlot(opts, series.map(() => []), div);
      mon.plots[p.id] = {u, columns: present.map(([c]) => c), clamp: !!p.clamp};
    }
  }

  function add(row) {
    const cols = Object.keys(row).filter((c) => c !== "t");
    if (!buf || cols.join() !== columns.join() || row.t < buf.t[buf.t.length - 1]) {
      // first row, or a daemon started again (t from zero, maybe other columns)
      if (!columns || cols.join() !== columns.join()) build(cols);
      columns = cols;
      buf = fresh(cols);
      document.querySelectorAll(".sim-only").forEach(
        (el) => { el.style.display = cols.includes("theta1_true") ? "" : "none"; });
    }
    buf.t.push(row.t);
    for (const c of columns) {
      const v = row[c];
      buf[c].push(c === "state" ? STATES.indexOf(v) : v);
    }
    let drop = 0;
    const oldest = row.t - WINDOW_S;
    while (drop < buf.t.length && buf.t[drop] < oldest) drop++;
    if (drop) for (const k in buf) buf[k].splice(0, drop);
    mon.rows++;
    mon.last = row;
    mon.arrivals.push([row.cycle, performance.timeOrigin + performance.now()]);
    if (mon.arrivals.length > 5000) mon.arrivals.splice(0, 1000);
    dirty = true;
  }

  function fmt(v) {
    if (v === null || v === undefined) return "–";
    if (typeof v !== "number") return String(v);
    return Number.isInteger(v) ? String(v) : v.toPrecision(6);
  }

  function draw() {
    if (!dirty) return;
    dirty = false;
    const row = mon.last;
    for (const c of READOUTS) {
      const el = $("v-" + c);
      if (el && row) el.textContent = fmt(row[c]);
    }
    $("v-rows").textContent = String(mon.rows);
    if (mon.paused || !buf) return;
    for (const id in mon.plots) {
      const p = mon.plots[id];
      // copies: the buffers go on growing while a paused plot holds its data
      const data = [buf.t.slice()].concat(p.columns.map((c) => buf[c].slice()));
      if (p.clamp) {
        const m = mon.uMax === null ? NaN : mon.uMax;
        data.push(buf.t.map(() => m), buf.t.map(() => -m));
      }
      p.u.setData(data);
    }
  }

  function text(id, v) { $(id).textContent = v === null || v === undefined ? "–" : String(v); }

  async function poll() {
    let s = null;
    let info = null;
    try {
      s = await (await fetch("/api/status", {cache: "no-store"})).json();
      info = await (await fetch("/api/info", {cache: "no-store"})).json();
    } catch (e) {
      s = {state: "monitor unreachable"};
    }
    const d = $("daemon");
    const running = s.state !== "not running" && s.pid !== undefined;
    mon.connected = running;
    if (s.state === "not running") {
      d.textContent = "no daemon";
      d.className = "daemon none";
    } else if (!running) {
      d.textContent = s.error || s.state;
      d.className = "daemon none";
    } else {
      d.textContent = `daemon pid ${s.pid}: ${s.state}`;
      d.className = "daemon " + (s.state === "fault" ? "fault" : "ok");
    }
    text("s-state", s.state);
    text("s-fault", s.fault_reason);
    if (info && info.connected) {
      mon.uMax = info.u_max_nm;
      text("s-arming", info.arming);
    } else {
      text("s-arming", null);
    }
    text("s-period", running ? `${s.period_s * 1000} ms` : null);
    text("s-wake", running && s.wake_latency_us ? `${s.wake_latency_us.p99} µs` : null);
    const tel = running ? s.telemetry : null;
    text("s-telemetry", tel ? `${tel.rows} rows, ${tel.lost} lost${tel.error ? ", " + tel.error : ""}`
                            : null);
    const drv = $("s-drivers");
    drv.textContent = "";
    if (running && s.drivers) {
      for (const role in s.drivers) {
        const r = s.drivers[role];
        const tr = drv.insertRow();
        tr.insertCell().outerHTML = `<th>${role}</th>`;
        const td = tr.insertCell();
        td.id = "s-driver-" + role;
        td.textContent = r.kind;
        if (r.warning) {
          const w = drv.insertRow().insertCell();
          w.colSpan = 2;
          w.className = "warn";
          w.id = "s-warning-" + role;
          w.textContent = "⚠ " + r.warning;
        }
      }
    }
  }

  $("pause").addEventListener("click", () => {
    mon.paused = !mon.paused;
    $("pause").textContent = mon.paused ? "resume" : "pause";
    dirty = true;
  });
  const es = new EventSource("/api/stream");
  es.onmessage = (ev) => add(JSON.parse(ev.data));
  setInterval(draw, DRAW_MS);
  setInterval(poll, STATUS_MS);
  poll();
})();
