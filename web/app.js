// The dashboard: sign-in, the safety strip, mode and HuMRAC, live view, tuning, change log.
import { T, clock, language, LANGUAGES, num, setLanguage, translatePage } from "./messages.js";
import { api, ApiError, problemText, setCsrf } from "./api.js";
import { confirmDialog } from "./dialog.js";
import { connectStream, eventNames, flagsOf, gaitNumbers, initPlots, initStridePlot, setSchedule,
         seedDwell, stuckHint } from "./live.js";
import { AlarmRates } from "./alarms.js";
import { HumracMonitor, humracWords } from "./humrac.js";
import { SafetyStrip } from "./strip.js";
import { GainsTable, SYMBOLS, describeDiff, modelOf } from "./tuning.js";
import { SuggestPanel } from "./suggest.js";

const $ = (id) => document.getElementById(id);
const state = { me: null, meta: null, mode: null, table: null, canTune: false, busy: false, lastEvents: new Set(),
                strip: null, suggest: null, suggestion: null, humrac: new HumracMonitor(), falls: null,
                alarms: new AlarmRates() };
// always a problem, whatever the schedule: never compared with a baseline
const ALWAYS_BAD = ["ESTOP", "BOARD_ESTOP", "KNEE_STALE", "KNEE_NONFINITE", "OUTPUT_NONFINITE", "FALL"];  // suggestion: the job whose proposal the edits hold

function translate() {
  translatePage();
  $("alarm-list").dataset.empty = T.noAlarms;
  const seg = document.querySelector(".segmented");
  seg.setAttribute("aria-label", T.impedance);
  for (const o of $("user-role").options) o.textContent = T.roles[o.value];
  $("language").replaceChildren(...LANGUAGES.map((l) => {
    const o = document.createElement("option");
    o.value = l;
    o.textContent = T.languageNames[l];
    o.selected = l === language();
    return o;
  }));
}
setLanguage("");
translate();

// ---------------------------------------------------------------- feedback
let toastTimer = null;
function toast(text, bad = false) {
  const el = $("toast");
  el.textContent = text;
  el.classList.toggle("bad", bad);
  el.hidden = false;
  clearTimeout(toastTimer);
  toastTimer = setTimeout(() => { el.hidden = true; }, bad ? 7000 : 3500);
}

function failed(err) {
  if (err instanceof ApiError && err.status === 401) { showGate(); return; }
  toast(err.message, true);
}

/** A warning and a box to tick when a trial records (a change then is marked on it). */
function duringTrial() {
  const n = state.strip && state.strip.trialId;
  return n ? { warn: T.duringTrial(n), checks: [T.confirmDuringTrial(n)] } : { warn: "", checks: [] };
}

// ---------------------------------------------------------------- sign-in
function showGate() {
  $("dash").hidden = true;
  $("gate").hidden = false;
  const setup = location.hash.startsWith("#setup=");
  $("setup-form").hidden = !setup;
  $("login-form").hidden = setup;
  $("setup-used").hidden = true;
  api("GET", "/api/auth/setup").then(({ data }) => {
    $("setup-needed").hidden = setup || !data.needed;
    if (setup && !data.needed) {   // a used link: its form could only fail
      history.replaceState(null, "", location.pathname);
      $("setup-form").hidden = true;
      $("login-form").hidden = false;
      $("setup-used").hidden = false;
      $("login-form").querySelector("input").focus();
    }
  }).catch(() => {});
  (setup ? $("setup-form") : $("login-form")).querySelector("input").focus();
}

// The setup link pasted into a tab that shows the sign-in form: show the setup form at once.
window.addEventListener("hashchange", () => { if (!started) showGate(); });

function formError(form, text) {
  const p = form.querySelector(".form-error");
  p.textContent = text || "";
  p.hidden = !text;
}

$("login-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const f = ev.target;
  formError(f, "");
  try {
    const { data } = await api("POST", "/api/auth/login", { username: f.username.value, password: f.password.value });
    f.password.value = "";
    start(data);
  } catch (err) {
    formError(f, err.message);
  }
});

$("setup-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const f = ev.target;
  formError(f, "");
  const token = decodeURIComponent(location.hash.slice("#setup=".length));
  try {
    const { data } = await api("POST", "/api/auth/setup", { token, username: f.username.value, password: f.password.value });
    history.replaceState(null, "", location.pathname);
    start(data);
  } catch (err) {
    formError(f, err.problems.length ? err.problems.map((p) => p.message).join("; ") : err.message);
  }
});

$("logout").addEventListener("click", async () => {
  try { await api("POST", "/api/auth/logout"); } catch { /* the session is gone either way */ }
  location.reload();
});

$("language").addEventListener("change", async (ev) => {
  try {
    await api("PUT", "/api/auth/me/language", { language: ev.target.value });
    location.reload();
  } catch (err) { failed(err); }
});

// ---------------------------------------------------------------- dashboard
let started = false;
async function start(me) {
  state.me = me;
  setCsrf(me.csrf_token);
  setLanguage(me.user.language);
  translate();
  state.canTune = me.user.role === "therapist" || me.user.role === "admin";
  $("gate").hidden = true;
  $("dash").hidden = false;
  $("who-name").textContent = me.user.name;
  $("who-role").textContent = T.roles[me.user.role] || me.user.role;
  $("readonly-banner").hidden = state.canTune;
  for (const el of document.querySelectorAll(".needs-therapist")) el.disabled = !state.canTune;
  if (started) return;
  started = true;
  state.strip = new SafetyStrip($("safety-strip"), me.user, {
    onStatus, onFailed: failed, onEstop: () => loadAudit() });
  state.table = new GainsTable($("gains-table"), updateEditSummary);
  state.table.setReadOnly(!state.canTune);
  initPlots();
  try {
    state.meta = (await api("GET", "/api/gains/meta")).data;
    state.table.setMeta(state.meta);
  } catch (err) { failed(err); }
  $("accounts").hidden = me.user.role !== "admin";
  api("GET", "/api/normative").then(({ data }) => initStridePlot(data)).catch(failed);
  await Promise.all([loadGains(), loadMode(), loadView(), loadAudit(), me.user.role === "admin" ? loadUsers() : null]);
  state.suggest = new SuggestPanel({
    canTune: state.canTune, table: state.table, onFailed: failed, onAudit: loadAudit, onReview: reviewSuggestion,
    runningMode: () => (state.mode ? state.mode.impedance + (state.mode.humrac ? "+humrac" : "") : "") });
  state.suggest.init().catch(failed);
  showGait();
  setInterval(showGait, 500);
  connectStream({ onBatch, onStale: (s) => { $("stream-banner").hidden = !s; }, onUnauthenticated: showGate });
}

function onStatus(data) {
  if (data === null) return;
  const c = data.controller;
  seedDwell(c.state, c.state_since_s, c.state_knee_peak_deg, c.state_knee_low_deg);
  // a fall of the simulated patient is a safety event with its time (the count is since the controller started)
  const falls = data.patient ? data.patient.falls : null;
  if (falls !== null && state.falls !== null && falls > state.falls) {
    addAlarm("FALL", falls - state.falls);
    setTimeout(loadAudit, 1000);   // the server stores a fall outside a trial within 0.25 s (server/fall_log.py)
  }
  state.falls = falls;
  if (data.controller.state && !$("gait-now").dataset.live) $("gait-now").textContent = T.states[data.controller.state];
}

async function loadGains() {
  try {
    const { data } = await api("GET", "/api/gains");
    state.table.setRunning(data.schedule, data.version);
    setSchedule(data.schedule);
    $("gains-version").textContent = T.running(data.version);
    updateEditSummary();
  } catch (err) { if (err.status !== 503) failed(err); }
}

async function loadMode() {
  try {
    state.mode = (await api("GET", "/api/mode")).data;
    showMode(state.mode.impedance, state.mode.humrac);
  } catch (err) { if (err.status !== 503) failed(err); }
}

function showMode(impedance, humrac) {
  $("mode-viscimp").setAttribute("aria-checked", String(impedance === "viscimp"));
  $("mode-neurimp").setAttribute("aria-checked", String(impedance === "neurimp"));
  if (!state.busy) $("humrac").checked = humrac;
}

async function loadView() {
  try {
    const { data } = await api("GET", "/api/view");
    if (data.available) {
      $("view3d").src = data.url;
      $("view3d").hidden = false;
      $("view3d-full").hidden = false;
      $("view3d-legend").hidden = false;
    } else {
      $("view3d-none").hidden = false;
    }
  } catch (err) { failed(err); }
}

$("view3d-full").addEventListener("click", () => {
  const full = $("view3d-box").classList.toggle("full");
  $("view3d-full").textContent = full ? T.view3dClose : T.view3dFull;
});
document.addEventListener("keydown", (ev) => {
  if (ev.key === "Escape" && $("view3d-box").classList.contains("full")) $("view3d-full").click();
});

// ---------------------------------------------------------------- telemetry
function onBatch(m) {
  const s = m.gait_state.length ? m.gait_state[m.gait_state.length - 1] : null;
  if (s) { $("gait-now").textContent = T.states[s]; $("gait-now").dataset.live = "1"; }
  const f = flagsOf(m);
  state.humrac.ingest(m);
  if (state.strip) state.strip.show(f.estop);
  showMode(f.neurimp ? "neurimp" : "viscimp", f.humrac);
  if (state.mode && !state.busy) state.mode = { ...state.mode, impedance: f.neurimp ? "neurimp" : "viscimp", humrac: f.humrac };
  if (state.table && state.table.version !== null && m.schedule_version !== state.table.version) {
    state.table.version = m.schedule_version;  // fetch once per change
    loadGains();
    loadAudit();
  }
  const names = eventNames(m.safety_events).filter((n) => n !== "RATE_LIMITED");
  state.alarms.schedule(`${m.schedule_version}/${f.neurimp}/${f.humrac}`);
  for (const n of names) {
    if (state.lastEvents.has(n)) continue;  // rising edges only
    state.alarms.start(n);
    addAlarm(n);
  }
  for (let i = 0; i < m.heel_strike_t_s.length; i++) state.alarms.stride();
  state.lastEvents = new Set(names);
}

// HuMRAC's status beside its switch and in the strip (twice a second: it changes within a stride).
function showHumrac() {
  const st = state.humrac.status();
  const words = st && humracWords(st);
  $("humrac-status").textContent = words ? words.now : "";
  $("humrac-status").className = `humrac-status small ${words ? words.cls : ""}`;
  if (state.strip) state.strip.showHumrac(words);
}

// Each alarm's rate per stride beside the running schedule's baseline; raised only where it departs.
function showAlarmRates() {
  for (const li of $("alarm-list").querySelectorAll("li[data-event]")) {
    const name = li.dataset.event;
    if (ALWAYS_BAD.includes(name)) continue;
    const r = state.alarms.rate(name);
    li.querySelector(".rate").textContent = r === null ? ""
      : ` · ${r.baseline === null ? T.alarmRateNew(num(r.now, 1)) : T.alarmRate(num(r.now, 1), num(r.baseline, 1))}`;
    li.classList.toggle("departs", !!r && r.departs);
    li.classList.toggle("usual", !!r && r.baseline !== null && !r.departs);
  }
}

function showGait() {
  showHumrac();
  showAlarmRates();
  const hint = stuckHint();
  $("stuck-hint").hidden = !hint;
  $("stuck-hint").textContent = hint || "";
  const g = gaitNumbers();
  const dl = $("gait-numbers");
  if (!g) { dl.innerHTML = `<div><dd class="muted">${T.noStrides}</dd></div>`; return; }
  const rows = [
    [T.cadence, `${num(g.cadence, 0)} ${T.cadenceUnit}`],
    [T.strideTime, `${num(g.strideT, 2)} s`],
    [T.peakSwing, `${num(g.peak, 0)}°`],
    [T.stanceFlexion, `${num(g.stance, 0)}°`],
    [T.timeInStates, [1, 2, 3, 4].map((s) => `${s}: ${num(g.inState[s], 2)} s`).join(" · ")],
    [T.fsmCycles, T.ofStrides(g.cycles, g.n)],
  ];
  dl.replaceChildren(...rows.map(([k, v]) => {
    const div = document.createElement("div");
    const dt = document.createElement("dt");
    dt.textContent = k;
    const dd = document.createElement("dd");
    dd.textContent = v;
    div.append(dt, dd);
    return div;
  }));
}

// One line per kind of event: its last time and how often it started.
function addAlarm(name, times = 1) {
  const list = $("alarm-list");
  let li = list.querySelector(`li[data-event="${name}"]`);
  if (!li) {
    li = document.createElement("li");
    li.dataset.event = name;
    li.dataset.count = "0";
    li.className = ALWAYS_BAD.includes(name) ? "bad" : "";
    const text = document.createElement("span");
    text.textContent = T.events[name] || name;
    const count = document.createElement("span");
    count.className = "count";
    const rate = document.createElement("span");
    rate.className = "rate";
    text.append(count, rate);
    li.append(document.createElement("time"), text);
  }
  li.dataset.count = String(Number(li.dataset.count) + times);
  li.querySelector("time").textContent = clock(Date.now() / 1000);
  li.querySelector(".count").textContent = li.dataset.count === "1" ? "" : ` ×${li.dataset.count}`;
  list.prepend(li);
}

// ---------------------------------------------------------------- commands
$("tare").addEventListener("click", async () => {
  const { ok } = await confirmDialog({ title: T.tare, hint: T.tareConfirm, ok: T.tareStart });
  if (!ok) return;
  const btn = $("tare");
  btn.disabled = true;
  toast(T.tareRunning);
  try {
    const { data } = await api("POST", "/api/tare");
    toast(data.state === "done" ? T.tareDone(Object.keys(data.segments || {}).length) : T.tarePending);
  } catch (err) { failed(err); } finally {
    btn.disabled = !state.canTune;
    loadAudit();
  }
});

for (const model of ["viscimp", "neurimp"]) {
  $(`mode-${model}`).addEventListener("click", async () => {
    if (state.mode && state.mode.impedance === model) return;
    const { ok, reason } = await confirmDialog({ title: T.impedance, hint: T.modeConfirm(T[model]), reason: true,
                                                 ...duringTrial() });
    if (!ok) return;
    try {
      state.mode = (await api("PUT", "/api/mode", { impedance: model, reason })).data;
      showMode(state.mode.impedance, state.mode.humrac);
      toast(`${T[model]} ✓`);
      await Promise.all([loadGains(), loadAudit()]);
    } catch (err) { failed(err); loadMode(); }
  });
}

$("humrac").addEventListener("change", async (ev) => {
  const want = ev.target.checked;
  ev.target.checked = !want;  // stays as it runs until confirmed and applied
  state.busy = true;
  try {
    const { ok, reason } = await confirmDialog({ title: T.humrac, hint: want ? T.humracConfirmOn : T.humracConfirmOff,
                                                 reason: true, ...duringTrial() });
    if (!ok) return;
    state.mode = (await api("PUT", "/api/mode", { humrac: want, reason })).data;
    ev.target.checked = state.mode.humrac;
    toast(want ? T.humracOn : T.humracOff);
    loadAudit();
  } catch (err) {
    failed(err);
  } finally {
    state.busy = false;
  }
});

// ---------------------------------------------------------------- tuning
function updateEditSummary() {
  const t = state.table;
  const n = t ? t.diff().length : 0;
  const bad = t && t.meta && t.running ? t.problems() : [];
  $("edit-summary").textContent = n ? T.edited(n) : T.noEdits;
  $("btn-review").disabled = !state.canTune || n === 0 || bad.length > 0;
  $("btn-discard").disabled = !state.canTune || n === 0;
  const box = $("gains-problems");
  if (bad.length) showProblems(T.cellsToFix(bad.length), bad.map((b) => b.text), "cells");
  else if (box.dataset.kind === "cells") { box.hidden = true; box.dataset.kind = ""; }
}

function showProblems(title, lines, kind = "refused") {
  const box = $("gains-problems");
  box.dataset.kind = kind;
  box.innerHTML = "";
  const strong = document.createElement("strong");
  strong.textContent = title;
  box.append(strong);
  if (lines.length) {
    const ul = document.createElement("ul");
    for (const text of lines) {
      const li = document.createElement("li");
      li.textContent = text;
      ul.append(li);
    }
    box.append(ul);
  }
  box.hidden = false;
}

/** Load a job's proposal into the table as edits; the normal apply path sends it, naming the job. */
function reviewSuggestion(proposal, jobId, mode) {
  const t = state.table;
  state.suggestionImpedance = mode ? mode.split("+")[0] : null;   // the model the job tuned
  const target = {};
  for (const s of ["state1", "state2", "state3", "state4"]) target[s] = { ...t.running[s], ...(proposal[s] || {}) };
  t.loadTarget(target);
  state.suggestion = jobId;
  $("gains-problems").hidden = true;
  toast(T.suggestLoaded(jobId));
  $("gains-table").scrollIntoView({ block: "nearest" });
  $("btn-review").focus();
}

async function applyChange(change, title, reasonValue = "") {
  const t = state.table;
  // gains of the model that does not run are kept for a later switch: the running model ignores them
  const running = state.mode ? state.mode.impedance : null;
  const idle = (d) => running !== null && modelOf(d.field) !== null && modelOf(d.field) !== running;
  const diffs = t.diff();
  const items = diffs.map((d) => describeDiff(d) + (idle(d) ? ` — ${T.notRunning(T[modelOf(d.field)])}` : ""));
  const nIdle = diffs.filter(idle).length;
  const big = t.bigChanges(state.meta.confirm_factor || 2);
  const trial = duringTrial();
  const warn = [nIdle ? T.idleModel(nIdle, T[running === "viscimp" ? "neurimp" : "viscimp"], T[running]) : "",
                trial.warn].filter(Boolean).join(" ");
  const { ok, reason } = await confirmDialog({
    title, hint: big.length ? `${T.applyHint} ${T.bigChanges}` : T.applyHint, items, reason: true, reasonValue,
    warn, checks: [...big.map(T.confirmIt), ...trial.checks] });
  if (!ok) return;
  $("gains-problems").hidden = true;
  try {
    const body = { schedule: change, reason };
    if (state.suggestion !== null) {
      body.tuning_job = state.suggestion;
      // a proposal for the other model runs that model: the change says so (the server refuses it otherwise)
      if (state.suggestionImpedance && state.suggestionImpedance !== running) {
        body.schedule = { ...change, impedance: state.suggestionImpedance };
      }
    }
    const { data } = await api("PUT", "/api/gains", body, { "If-Match": `"${t.version}"` });
    if (state.suggestion !== null) state.suggest.follow(state.suggestion).catch(failed);  // shows it applied
    state.suggestion = null;
    t.setRunning(data.schedule, data.version);
    setSchedule(data.schedule);
    $("gains-version").textContent = T.running(data.version);
    toast(T.applied(data.version));
    updateEditSummary();
    loadAudit();
  } catch (err) {
    if (err.status === 422) {
      showProblems(T.refused, err.problems.map((p) => problemText(p, (k) => t.describe(k))));
      t.markProblems(err.problems);
    } else if (err.status === 409 && err.detail && err.detail.version !== undefined) {
      showProblems(T.stale, []);
      await loadGains();
    } else if (err.status === 409) showProblems(err.message, []);
    else failed(err);
  }
}

$("btn-review").addEventListener("click", () => applyChange(state.table.change(), T.applyTitle,
  state.suggestion === null ? "" : T.suggestReason(state.suggestion)));
$("gains-table").addEventListener("keydown", (ev) => {  // Enter in a cell: review the edits
  if (ev.key === "Enter" && !$("btn-review").disabled) { ev.preventDefault(); $("btn-review").click(); }
});
$("btn-discard").addEventListener("click", () => {
  state.suggestion = null; state.table.discard(); $("gains-problems").hidden = true;
});
$("btn-defaults").addEventListener("click", () => {
  state.suggestion = null; state.table.loadTarget(state.meta.defaults); $("gains-problems").hidden = true;
});
$("btn-undo").addEventListener("click", async () => {
  state.suggestion = null;
  try {
    const { data } = await api("GET", "/api/audit?action=gains&limit=50");
    const last = data.find((e) => e.applied);
    if (!last) { toast(T.nothingToUndo); return; }
    state.table.loadTarget(last.old);
    await applyChange(state.table.change(), T.undoTitle, T.undoReason(last.id));
  } catch (err) { failed(err); }
});

// ---------------------------------------------------------------- change log
const modeName = (m) => T[m] || m;
const detailId = (e, kind) => { const m = new RegExp(`${kind} (\\d+)`).exec(e.detail || ""); return m ? m[1] : "?"; };

function summarise(e) {
  const L = T.log;
  if (e.action === "gains" && e.old && e.new) {
    const parts = [];
    for (const s of ["state1", "state2", "state3", "state4"]) {
      for (const [k, v] of Object.entries(e.new[s] || {})) {
        if (e.old[s] && e.old[s][k] !== v) {
          const unit = state.meta ? (state.meta.fields.find((f) => f.name === k) || {}).unit : "";
          parts.push(L.gainPart(s.slice(-1), T.fieldLabels[k] || k, SYMBOLS[k] || k, num(e.old[s][k]), num(v),
                                unit && unit !== "-" ? unit : ""));
        }
      }
    }
    if (e.old.impedance !== e.new.impedance) parts.push(L.impedance(modeName(e.old.impedance), modeName(e.new.impedance)));
    return L.gains(e.old.version, e.new.version, parts.join(", ") || L.noValue);
  }
  if (e.action === "humrac") return L.humrac(!!e.new);
  if (e.action === "impedance") return L.impedance(modeName(e.old), modeName(e.new));
  if (e.action === "estop") return L.estop(!!e.new);
  if (e.action === "tare") return e.applied && e.new && !("seq" in e.new) ? L.tareSegments(Object.keys(e.new).join(", ")) : L.tare;
  if (e.action === "user.add") return L.userAdd(e.new.name, T.roles[e.new.role] || e.new.role);
  if (e.action === "user.delete") return L.userDelete(e.old.name);
  if (e.action === "trial.start") return L.trialStart(detailId(e, "trial"), e.new.control_mode, e.new.condition);
  if (e.action === "trial.stop") return L.trialStop(detailId(e, "trial"), T.trialStatus[e.new] || e.new);
  if (e.action === "trial.accept") return L.trialAccept(detailId(e, "trial"));
  if (e.action === "session.create") return L.sessionCreate(detailId(e, "session"), e.new.protocol);
  if (e.action === "session.close") return L.sessionClose(detailId(e, "session"));
  if (e.action === "subject.create") return L.subjectCreate(e.new.code);
  if (e.action === "subject.update") return L.subjectUpdate(detailId(e, "subject"));
  if (e.action === "questionnaire.response") return L.questionnaire;
  if (e.action === "tuning.start") return L.tuningStart(e.new.job, T.modeNames[e.new.mode] || e.new.mode);
  if (e.action === "tuning.cancel") return L.tuningCancel(detailId(e, "tuning job"));
  return L.other(e.action);
}

/** The change log's timeline: every change, with the safety events (falls, stalls, what a trial's recording
 *  showed) between them at their times; an e-stop's latch is a change of its own, so its event is left out. */
async function loadAudit() {
  try {
    const [changes, events] = await Promise.all([api("GET", "/api/audit?limit=100"),
                                                 api("GET", "/api/safety-events?limit=100")]);
    const rows = [...changes.data.map((e) => ({ at: e.at, change: e })),
                  ...events.data.filter((e) => e.kind !== "estop").map((e) => ({ at: e.at, event: e }))];
    rows.sort((a, b) => b.at - a.at);
    const body = $("audit-body");
    body.innerHTML = "";
    if (!rows.length) {
      body.innerHTML = `<tr><td class="muted">${T.auditEmpty}</td></tr>`;
      return;
    }
    for (const row of rows.slice(0, 100)) body.append(row.change ? changeRow(row.change) : safetyRow(row.event));
  } catch (err) { failed(err); }
}

function cell(className, text) {
  const td = document.createElement("td");
  if (className) td.className = className;
  td.textContent = text;
  return td;
}

function changeRow(e) {
  const tr = document.createElement("tr");
  const what = cell("what", summarise(e));
  if (e.reason) {
    const r = document.createElement("div");
    r.className = "reason";
    r.textContent = e.reason;
    what.append(r);
  }
  const ok = cell(e.applied ? "yes" : "no", e.applied ? `✓ ${T.auditApplied}` : `✗ ${T.auditNotApplied}`);
  if (e.detail) ok.title = e.detail;
  tr.append(cell("when", clock(e.at)), cell("", e.user), what, ok);
  return tr;
}

function safetyRow(e) {
  const tr = document.createElement("tr");
  tr.className = "safety-event";
  tr.dataset.kind = e.kind;
  const what = cell("what", T.log.safetyIn(T.log.safety[e.kind] || e.kind, e.trial_id));
  what.title = e.detail;
  tr.append(cell("when", clock(e.at)), cell("muted", T.log.safetyWho), what, cell("no", "⚠"));
  return tr;
}

// ---------------------------------------------------------------- accounts (admin)
async function loadUsers() {
  try {
    const { data } = await api("GET", "/api/users");
    const body = $("users-body");
    body.innerHTML = "";
    for (const u of data) {
      const tr = document.createElement("tr");
      const name = document.createElement("td");
      name.textContent = u.name;
      const role = document.createElement("td");
      role.className = "what";
      role.textContent = T.roles[u.role] || u.role;
      const act = document.createElement("td");
      if (u.id !== state.me.user.id) {
        const b = document.createElement("button");
        b.className = "link";
        b.textContent = T.removeUser;
        b.addEventListener("click", async () => {
          const { ok } = await confirmDialog({ title: T.removeUser, hint: T.removeUserConfirm(u.name), ok: T.removeUser });
          if (!ok) return;
          try { await api("DELETE", `/api/users/${u.id}`); loadUsers(); loadAudit(); } catch (err) { failed(err); }
        });
        act.append(b);
      }
      tr.append(name, role, act);
      body.append(tr);
    }
  } catch (err) { failed(err); }
}

$("user-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const f = ev.target;
  try {
    const name = f.elements.namedItem("name").value;
    await api("POST", "/api/users", { name, role: f.elements.namedItem("role").value,
                                      password: f.elements.namedItem("password").value });
    toast(T.userAdded(name));
    f.reset();
    loadUsers();
    loadAudit();
  } catch (err) {
    toast(err.problems.length ? err.problems.map((p) => problemText(p)).join("; ") : err.message, true);
  }
});

// ---------------------------------------------------------------- boot
(async () => {
  if (location.hash.startsWith("#setup=")) { showGate(); return; }
  try {
    const { data } = await api("GET", "/api/auth/me");
    start(data);
  } catch {
    showGate();
  }
})();
