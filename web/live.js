// The live view: telemetry socket, knee-angle and torque plots (uPlot), gait-state timeline, alarms,
// and the gait in numbers (strides from the prosthetic heel strikes, time per state, why a state
// does not exit) from the telemetry and the running schedule's exit conditions (Table I).
import uPlot from "./vendor/uplot/uPlot.esm.js";
import { T, EVENT_BITS, FLAG, num } from "./messages.js";

const WINDOW_S = 10;          // seconds of history on screen
const MAX_POINTS = 2600;      // 250 Hz x 10 s, a little slack
const BAND_DEG = 5;           // half-width of the band around the reference
const STATE_COLOURS = { 1: "#2f5f8a", 2: "#6a9fcf", 3: "#e08a3c", 4: "#f2c27a" };

const STRIDES = 5;            // strides drawn over the gait cycle
const CYCLE = Array.from({ length: 51 }, (_, i) => 2 * i);   // % gait cycle
const STUCK_S = 6;            // a state held this long while its exit is not met gets a hint
const buf = { t: [], knee: [], ref: [], lo: [], hi: [], tau: [], imp: [], ada: [], state: [], heel: [], exit: [] };
// Since the current state was entered: when, the highest and lowest knee angle, and whether the
// angle part of the exit held while the velocity part did not.
const dwell = { state: null, t0: null, peak: -Infinity, low: Infinity, prevT: null, crossed: false };
let exitTheta = null;         // [4] exit angle per state, deg (the running schedule)
let exitRate = null;          // [4] exit velocity per state, deg/s
const stats = { batches: 0, samples: 0, last: null, dropped: 0 };
let plots = null;
let dirty = false;
let strideDirty = false;
let handlers = {};

function axisStyle(label) {
  return { stroke: "#5f6b7a", grid: { stroke: "#e8ecf1", width: 1 }, ticks: { stroke: "#dde3ea" },
           label, labelSize: 14, size: 40, font: "12px system-ui", labelFont: "12px system-ui" };
}

function makePlot(el, series, bands, yRange) {
  const opts = {
    width: el.clientWidth || 600, height: 150, pxAlign: false,
    cursor: { show: false }, legend: { show: false },
    scales: { x: { time: false, range: [-WINDOW_S, 0] }, y: yRange ? { range: yRange } : { auto: true } },
    axes: [{ ...axisStyle(), values: (u, v) => v.map((s) => `${num(s, 1)} s`) }, axisStyle()],
    series: [{}, ...series], bands,
  };
  const data = [[], ...series.map(() => [])];
  return new uPlot(opts, data, el);
}

function makeStridePlot(el, normative) {
  const strideSeries = Array.from({ length: STRIDES }, (_, i) => ({
    label: `stride ${i}`, stroke: `rgba(47,95,138,${(0.25 + 0.75 * (i + 1) / STRIDES).toFixed(2)})`,
    width: i === STRIDES - 1 ? 2.2 : 1.2, points: { show: false } }));
  const opts = {
    width: el.clientWidth || 300, height: 150, pxAlign: false, cursor: { show: false }, legend: { show: false },
    scales: { x: { time: false, range: [0, 100] }, y: { range: (u, lo, hi) => [Math.min(-10, lo), Math.max(80, hi)] } },
    axes: [{ ...axisStyle(), values: (u, v) => v.map((p) => `${p}%`) }, axisStyle()],
    series: [{}, { stroke: "rgba(0,0,0,0)", points: { show: false } }, { stroke: "rgba(0,0,0,0)", points: { show: false } },
             { stroke: "#8a94a3", width: 1.5, dash: [6, 4], points: { show: false } }, ...strideSeries],
    bands: [{ series: [2, 1], fill: "rgba(95,107,122,0.16)" }],
  };
  const lo = CYCLE.map((p) => interp(normative.pct, normative.minus_sd_deg, p));
  const hi = CYCLE.map((p) => interp(normative.pct, normative.plus_sd_deg, p));
  const mean = CYCLE.map((p) => interp(normative.pct, normative.mean_deg, p));
  const empty = CYCLE.map(() => null);
  const u = new uPlot(opts, [CYCLE, lo, hi, mean, ...strideSeries.map(() => empty)], el);
  return { u, base: [CYCLE, lo, hi, mean] };
}

function interp(xs, ys, x) {
  let i = 1;
  while (i < xs.length - 1 && xs[i] < x) i++;
  const f = (x - xs[i - 1]) / (xs[i] - xs[i - 1]);
  return ys[i - 1] + f * (ys[i] - ys[i - 1]);
}

// The last strides (heel strike to heel strike) of the knee angle, each resampled to CYCLE.
function strides() {
  const out = [];
  const hs = buf.heel.filter((h) => buf.t.length && h >= buf.t[0]);
  for (let k = hs.length - 1; k > 0 && out.length < STRIDES; k--) {
    const a = hs[k - 1], b = hs[k];
    if (b - a < 0.4 || b - a > 3) continue;
    let i = 0;
    const curve = [];
    for (const p of CYCLE) {
      const t = a + (p / 100) * (b - a);
      while (i < buf.t.length - 1 && buf.t[i + 1] < t) i++;
      curve.push(buf.knee[i]);
    }
    out.unshift(curve);
  }
  return out;
}

export function initStridePlot(normative) {
  const el = document.getElementById("plot-stride");
  plots.stride = makeStridePlot(el, normative);
  plots.strideEl = el;
  legend(el, [["band", "rgba(95,107,122,0.2)", T.normativeBand(normative.band)], ["dash", "#8a94a3", T.normativeMean],
              ["", "#2f5f8a", T.lastStrides(STRIDES)]]);
  new ResizeObserver(() => plots.stride.u.setSize({ width: el.clientWidth, height: 150 })).observe(el);
}

export function initPlots() {
  const angleEl = document.getElementById("plot-angle");
  const torqueEl = document.getElementById("plot-torque");
  const angle = makePlot(angleEl, [
    { label: T.band, stroke: "rgba(47,95,138,0)", points: { show: false } },
    { label: "", stroke: "rgba(47,95,138,0)", points: { show: false } },
    { label: T.reference, stroke: "#8a94a3", width: 1.5, dash: [6, 4], points: { show: false } },
    { label: T.exitThreshold, stroke: "#c0392b", width: 1.2, dash: [3, 3], points: { show: false } },
    { label: T.kneeAngle, stroke: "#2f5f8a", width: 2.2, points: { show: false } },
  ], [{ series: [2, 1], fill: "rgba(47,95,138,0.12)" }], (u, lo, hi) => [Math.min(-10, lo), Math.max(80, hi)]);
  const torque = makePlot(torqueEl, [
    { label: T.tauTotal, stroke: "#1d2733", width: 2, points: { show: false } },
    { label: T.tauImp, stroke: "#e08a3c", width: 1.5, points: { show: false } },
    { label: T.tauAdapt, stroke: "#1b7f4b", width: 1.5, points: { show: false } },
  ], []);
  legend(angleEl, [["band", "rgba(47,95,138,0.18)", T.band], ["dash", "#8a94a3", T.reference],
                   ["dash", "#c0392b", T.exitThreshold], ["", "#2f5f8a", T.kneeAngle]]);
  legend(torqueEl, [["", "#1d2733", T.tauTotal], ["", "#e08a3c", T.tauImp], ["", "#1b7f4b", T.tauAdapt]]);
  plots = { angle, torque, angleEl, torqueEl };
  const ro = new ResizeObserver(() => {
    angle.setSize({ width: angleEl.clientWidth, height: 150 });
    torque.setSize({ width: torqueEl.clientWidth, height: 130 });
    dirty = true;
  });
  ro.observe(angleEl);
  document.getElementById("timeline-legend").innerHTML = Object.entries(T.states)
    .map(([s, name]) => `<span><i style="background:${STATE_COLOURS[s]}"></i>${name}</span>`).join("");
  requestAnimationFrame(frame);
}

function legend(el, items) {
  const div = document.createElement("div");
  div.className = "plot-legend";
  for (const [kind, colour, text] of items) {
    const span = document.createElement("span");
    const i = document.createElement("i");
    i.className = kind;
    if (kind === "band") i.style.background = colour; else i.style.borderColor = colour;
    span.append(i, text);
    div.append(span);
  }
  el.after(div);
}

function push(arr, values) {
  for (const v of values) arr.push(v);
  if (arr.length > MAX_POINTS) arr.splice(0, arr.length - MAX_POINTS);
  if (arr === buf.heel && arr.length > 40) arr.splice(0, arr.length - 40);
}

function ingest(m) {
  stats.batches += 1;
  stats.samples += m.t_s.length;
  stats.last = m;
  stats.dropped = m.dropped || 0;
  push(buf.t, m.t_s);
  push(buf.knee, m.knee_deg);
  push(buf.ref, m.reference_deg);
  push(buf.lo, m.reference_deg.map((r) => (r === null ? null : r - BAND_DEG)));
  push(buf.hi, m.reference_deg.map((r) => (r === null ? null : r + BAND_DEG)));
  push(buf.tau, m.torque_nm);
  push(buf.imp, m.tau_impedance_nm);
  push(buf.ada, m.tau_adaptive_nm);
  push(buf.state, m.gait_state);
  push(buf.exit, m.gait_state.map((g) => (exitTheta ? exitTheta[g - 1] : null)));
  track(m);
  if (m.heel_strike_t_s.length) { push(buf.heel, m.heel_strike_t_s); strideDirty = true; }
  dirty = true;
  if (handlers.onBatch) handlers.onBatch(m);
}

/** The running schedule's exit conditions (from GET /api/gains) for the knee plot and the hints. */
export function setSchedule(schedule) {
  exitTheta = [1, 2, 3, 4].map((s) => schedule[`state${s}`].exit_theta_deg);
  exitRate = [1, 2, 3, 4].map((s) => schedule[`state${s}`].exit_dtheta_deg_s);
  // a changed exit angle: whether the knee passed it is judged again on the peak since the state began
  if (dwell.state !== null) dwell.crossed = dwell.peak > exitTheta[dwell.state - 1];
}

function track(m) {
  for (let i = 0; i < m.t_s.length; i++) {
    const s = m.gait_state[i], t = m.t_s[i], k = m.knee_deg[i];
    if (s !== dwell.state) Object.assign(dwell, { state: s, t0: t, peak: -Infinity, low: Infinity, crossed: false });
    if (k !== null) {
      dwell.peak = Math.max(dwell.peak, k);
      dwell.low = Math.min(dwell.low, k);
      if (exitTheta && k > exitTheta[s - 1]) dwell.crossed = true;
    }
    dwell.prevT = t;
  }
}

/**
 * What the controller says of the current state (GET /api/status): lasting `sinceS` s with the knee
 * between `low` and `peak` deg. A page opened while the state lasts counts from its real start.
 */
export function seedDwell(state, sinceS, peak, low) {
  if (state !== dwell.state || dwell.prevT === null || typeof sinceS !== "number") return;
  dwell.t0 = Math.min(dwell.t0, dwell.prevT - sinceS);
  if (typeof peak === "number") dwell.peak = Math.max(dwell.peak, peak);
  if (typeof low === "number") dwell.low = Math.min(dwell.low, low);
  if (exitTheta && dwell.peak > exitTheta[state - 1]) dwell.crossed = true;
}

/** Why the current state has not exited (null while it is short or the exit has no angle part). */
export function stuckHint() {
  if (dwell.state === null || !exitTheta || dwell.prevT - dwell.t0 < STUCK_S) return null;
  const s = dwell.state, x = exitTheta[s - 1], v = exitRate[s - 1];
  const head = T.stuck(s, num(dwell.prevT - dwell.t0, 0));
  const peak = num(dwell.peak, 0), xs = num(x, 1);
  let why;
  if (s === 4) why = T.needBelow(xs, num(dwell.low, 0));
  else if (!dwell.crossed) why = T.needAbove(xs, peak);
  else if (s === 3) why = T.needExtending(xs, num(v, 1), peak);
  else why = T.needFlexing(xs, num(v, 1), peak);
  return `${head}: ${why}.`;
}

/** The strides of the window in numbers (null without two heel strikes). */
export function gaitNumbers() {
  const hs = buf.heel.filter((h) => buf.t.length && h >= buf.t[0]);
  const strides = [];
  for (let k = 1; k < hs.length; k++) {
    const a = hs[k - 1], b = hs[k];
    if (b - a < 0.4 || b - a > 3) continue;
    let peak = -Infinity, stance = -Infinity;
    const inState = { 1: 0, 2: 0, 3: 0, 4: 0 };
    const order = [];
    for (let i = 0; i < buf.t.length; i++) {
      const t = buf.t[i];
      if (t < a || t >= b) continue;
      const knee = buf.knee[i];
      if (knee !== null) {
        peak = Math.max(peak, knee);
        if (t < a + 0.4 * (b - a)) stance = Math.max(stance, knee);
      }
      const dt = i + 1 < buf.t.length ? Math.min(buf.t[i + 1], b) - t : 0;
      inState[buf.state[i]] = (inState[buf.state[i]] || 0) + dt;
      if (order[order.length - 1] !== buf.state[i]) order.push(buf.state[i]);
    }
    const cycle = order.join("").includes("1234") || order.join("").includes("2341")
      || order.join("").includes("3412") || order.join("").includes("4123");
    strides.push({ T: b - a, peak, stance, inState, cycle });
  }
  if (!strides.length) return null;
  const mean = (f) => strides.reduce((acc, x) => acc + f(x), 0) / strides.length;
  const strideT = mean((x) => x.T);
  return {
    n: strides.length, strideT, cadence: 120 / strideT, peak: mean((x) => x.peak), stance: mean((x) => x.stance),
    inState: Object.fromEntries([1, 2, 3, 4].map((s) => [s, mean((x) => x.inState[s])])),
    cycles: strides.filter((x) => x.cycle).length,
  };
}

function frame() {
  if (dirty && plots && buf.t.length) {
    dirty = false;
    const t0 = buf.t[buf.t.length - 1];
    const x = buf.t.map((t) => t - t0);
    plots.angle.setData([x, buf.lo, buf.hi, buf.ref, buf.exit, buf.knee]);
    plots.torque.setData([x, buf.tau, buf.imp, buf.ada]);
    drawTimeline(x);
  }
  if (strideDirty && plots && plots.stride) {
    strideDirty = false;
    const curves = strides();
    const pad = Array.from({ length: STRIDES - curves.length }, () => CYCLE.map(() => null));
    plots.stride.u.setData([...plots.stride.base, ...pad, ...curves]);
  }
  requestAnimationFrame(frame);
}

function drawTimeline(x) {
  const cv = document.getElementById("timeline");
  const w = cv.clientWidth;
  if (cv.width !== w * devicePixelRatio) { cv.width = w * devicePixelRatio; cv.height = 28 * devicePixelRatio; }
  const ctx = cv.getContext("2d");
  ctx.setTransform(devicePixelRatio, 0, 0, devicePixelRatio, 0, 0);
  ctx.clearRect(0, 0, w, 28);
  let start = 0;
  for (let i = 1; i <= x.length; i++) {
    if (i === x.length || buf.state[i] !== buf.state[start]) {
      const a = ((x[start] + WINDOW_S) / WINDOW_S) * w;
      const b = ((x[i - 1] + WINDOW_S) / WINDOW_S) * w;
      if (b > 0) {
        ctx.fillStyle = STATE_COLOURS[buf.state[start]] || "#ccc";
        ctx.fillRect(Math.max(0, a), 0, Math.max(1, b - a + 1), 28);
      }
      start = i;
    }
  }
}

export function eventNames(bits) {
  return Object.entries(EVENT_BITS).filter(([, b]) => bits & b).map(([name]) => name);
}

export function flagsOf(m) {
  return { estop: !!(m.flags & FLAG.ESTOP), humrac: !!(m.flags & FLAG.HUMRAC), neurimp: !!(m.flags & FLAG.NEURIMP) };
}

export function connectStream(h) {
  handlers = h;
  let retry = 500;
  let staleTimer = null;
  const open = () => {
    const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/api/stream`);
    ws.onmessage = (ev) => {
      retry = 500;
      clearTimeout(staleTimer);
      staleTimer = setTimeout(() => h.onStale && h.onStale(true), 1500);
      h.onStale && h.onStale(false);
      ingest(JSON.parse(ev.data));
    };
    ws.onclose = (ev) => {
      if (ev.code === 4401) { h.onUnauthenticated && h.onUnauthenticated(); return; }
      h.onStale && h.onStale(true);
      setTimeout(open, retry);
      retry = Math.min(retry * 2, 5000);
    };
  };
  open();
}

window.__kneetune = { stats, buf };
