// The dashboard: sign-in, top bar (mode, HuMRAC, e-stop), live view, tuning, change log.
import { T } from "./messages.js";
import { api, ApiError, problemText, setCsrf } from "./api.js";
import { connectStream, eventNames, flagsOf, initPlots, initStridePlot } from "./live.js";
import { GainsTable, describeDiff, fmt } from "./tuning.js";

const $ = (id) => document.getElementById(id);
const state = { me: null, meta: null, mode: null, table: null, canTune: false, busy: false, lastEvents: new Set(), estop: false };

$("alarm-list").dataset.empty = T.noAlarms;
for (const el of document.querySelectorAll("[data-ph]")) el.placeholder = T[el.dataset.ph];
for (const el of document.querySelectorAll("[data-t]")) {
  const v = T[el.dataset.t];
  if (typeof v === "string") el.textContent = v;
}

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

function confirmDialog({ title, hint = "", items = [], reason = false, ok = T.applyNow }) {
  const dlg = $("confirm");
  $("confirm-title").textContent = title;
  $("confirm-hint").textContent = hint;
  $("confirm-hint").hidden = !hint;
  $("confirm-list").innerHTML = "";
  for (const item of items) {
    const li = document.createElement("li");
    li.textContent = item;
    $("confirm-list").append(li);
  }
  $("confirm-reason-label").hidden = !reason;
  $("confirm-reason").value = "";
  $("confirm-ok").textContent = ok;
  dlg.showModal();
  return new Promise((resolve) => {
    dlg.addEventListener("close", () => resolve({ ok: dlg.returnValue === "ok", reason: $("confirm-reason").value.trim() }),
                        { once: true });
  });
}

// ---------------------------------------------------------------- sign-in
function showGate() {
  $("dash").hidden = true;
  $("gate").hidden = false;
  const setup = location.hash.startsWith("#setup=");
  $("setup-form").hidden = !setup;
  $("login-form").hidden = setup;
  if (!setup) {
    api("GET", "/api/auth/setup").then(({ data }) => { $("setup-needed").hidden = !data.needed; }).catch(() => {});
  }
  (setup ? $("setup-form") : $("login-form")).querySelector("input").focus();
}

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

// ---------------------------------------------------------------- dashboard
let started = false;
async function start(me) {
  state.me = me;
  setCsrf(me.csrf_token);
  state.canTune = me.user.role === "therapist" || me.user.role === "admin";
  $("gate").hidden = true;
  $("dash").hidden = false;
  $("who-name").textContent = me.user.name;
  $("who-role").textContent = me.user.role;
  $("readonly-banner").hidden = state.canTune;
  for (const el of document.querySelectorAll(".needs-therapist")) el.disabled = !state.canTune;
  $("estop").disabled = !state.canTune;
  if (started) return;
  started = true;
  state.table = new GainsTable($("gains-table"), updateEditSummary);
  state.table.setReadOnly(!state.canTune);
  initPlots();
  try {
    state.meta = (await api("GET", "/api/gains/meta")).data;
    state.table.setMeta(state.meta);
  } catch (err) { failed(err); }
  $("accounts").hidden = me.user.role !== "admin";
  api("GET", "/api/normative").then(({ data }) => initStridePlot(data)).catch(failed);
  await Promise.all([loadGains(), loadMode(), loadView(), loadAudit(), pollStatus(),
                     me.user.role === "admin" ? loadUsers() : null]);
  setInterval(pollStatus, 1000);
  connectStream({ onBatch, onStale: (s) => { $("stream-banner").hidden = !s; }, onUnauthenticated: showGate });
}

async function loadGains() {
  try {
    const { data } = await api("GET", "/api/gains");
    state.table.setRunning(data.schedule, data.version);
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
    } else {
      $("view3d-none").hidden = false;
    }
  } catch (err) { failed(err); }
}

async function pollStatus() {
  try {
    const { data } = await api("GET", "/api/status");
    const c = data.controller;
    const chip = $("chip-controller");
    chip.textContent = c.running ? `${T.controllerRunning} · ${c.plant}` : (c.lifecycle === "absent" ? T.controllerAbsent : T.controllerStopped(c.lifecycle));
    chip.className = `chip ${c.running ? "ok" : "bad"}`;
    $("chip-loop").textContent = T.loop(c.loop_hz, c.period_err_p99_us);
    showPatient(data.patient);
    if (data.safety && data.safety.estop !== null) showEstop(data.safety.estop);
  } catch (err) {
    if (err.status === 401) showGate();
    else { $("chip-controller").textContent = T.errors.network; $("chip-controller").className = "chip bad"; }
  }
}

// The simulated patient's falls (null for the hardware: no chip).
function showPatient(p) {
  const chip = $("chip-patient");
  chip.hidden = !p;
  if (!p) return;
  chip.textContent = T.patient(p.falls, p.fallen);
  chip.className = `chip ${p.fallen ? "bad" : p.falls ? "warn" : "muted"}`;
}

function showEstop(on) {
  state.estop = on;
  $("estop-banner").hidden = !on;
}

// ---------------------------------------------------------------- telemetry
function onBatch(m) {
  const s = m.gait_state.length ? m.gait_state[m.gait_state.length - 1] : null;
  if (s) $("gait-now").textContent = T.states[s];
  const f = flagsOf(m);
  showEstop(f.estop);
  showMode(f.neurimp ? "neurimp" : "viscimp", f.humrac);
  if (state.mode && !state.busy) state.mode = { ...state.mode, impedance: f.neurimp ? "neurimp" : "viscimp", humrac: f.humrac };
  if (state.table && state.table.version !== null && m.schedule_version !== state.table.version) {
    state.table.version = m.schedule_version;  // fetch once per change
    loadGains();
    loadAudit();
  }
  const names = eventNames(m.safety_events).filter((n) => n !== "RATE_LIMITED");
  for (const n of names) if (!state.lastEvents.has(n)) addAlarm(n);  // rising edges only
  state.lastEvents = new Set(names);
}

// One line per kind of event: its last time and how often it started.
function addAlarm(name) {
  const list = $("alarm-list");
  let li = list.querySelector(`li[data-event="${name}"]`);
  if (!li) {
    li = document.createElement("li");
    li.dataset.event = name;
    li.dataset.count = "0";
    li.className = ["ESTOP", "BOARD_ESTOP", "KNEE_STALE", "KNEE_NONFINITE", "OUTPUT_NONFINITE"].includes(name) ? "bad" : "";
    const text = document.createElement("span");
    text.textContent = T.events[name] || name;
    const count = document.createElement("span");
    count.className = "count";
    text.append(count);
    li.append(document.createElement("time"), text);
  }
  li.dataset.count = String(Number(li.dataset.count) + 1);
  li.querySelector("time").textContent = new Date().toLocaleTimeString();
  li.querySelector(".count").textContent = li.dataset.count === "1" ? "" : ` ×${li.dataset.count}`;
  list.prepend(li);
}

// ---------------------------------------------------------------- commands
$("estop").addEventListener("click", async () => {
  showEstop(true);
  try { await api("POST", "/api/estop"); loadAudit(); } catch (err) { failed(err); }
});

$("estop-reset").addEventListener("click", async () => {
  const { ok } = await confirmDialog({ title: T.estopReset, hint: T.estopResetConfirm, ok: T.estopReset });
  if (!ok) return;
  try { await api("POST", "/api/estop/reset"); showEstop(false); loadAudit(); } catch (err) { failed(err); }
});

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
    const { ok, reason } = await confirmDialog({ title: T.impedance, hint: T.modeConfirm(T[model]), reason: true });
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
  state.busy = true;
  try {
    state.mode = (await api("PUT", "/api/mode", { humrac: want })).data;
    toast(want ? T.humracOn : T.humracOff);
    loadAudit();
  } catch (err) {
    ev.target.checked = !want;
    failed(err);
  } finally {
    state.busy = false;
  }
});

// ---------------------------------------------------------------- tuning
function updateEditSummary() {
  const n = state.table ? state.table.diff().length : 0;
  $("edit-summary").textContent = n ? T.edited(n) : T.noEdits;
  $("btn-review").disabled = !state.canTune || n === 0;
  $("btn-discard").disabled = !state.canTune || n === 0;
}

function showProblems(title, problems) {
  const box = $("gains-problems");
  box.innerHTML = "";
  const strong = document.createElement("strong");
  strong.textContent = title;
  box.append(strong);
  if (problems.length) {
    const ul = document.createElement("ul");
    for (const p of problems) {
      const li = document.createElement("li");
      li.textContent = problemText(p);
      ul.append(li);
    }
    box.append(ul);
  }
  box.hidden = false;
  state.table.markProblems(problems);
}

async function applyChange(change, title, reason0 = "") {
  const t = state.table;
  const items = t.diff().map((d) => describeDiff(d, state.meta));
  const { ok, reason } = await confirmDialog({ title, hint: T.applyHint, items, reason: true });
  if (!ok) return;
  $("gains-problems").hidden = true;
  try {
    const { data } = await api("PUT", "/api/gains", { schedule: change, reason: reason || reason0 },
                               { "If-Match": `"${t.version}"` });
    t.setRunning(data.schedule, data.version);
    $("gains-version").textContent = T.running(data.version);
    toast(T.applied(data.version));
    updateEditSummary();
    loadAudit();
  } catch (err) {
    if (err.status === 422) showProblems(T.refused, err.problems);
    else if (err.status === 409 && err.detail && err.detail.version !== undefined) {
      showProblems(T.stale, []);
      await loadGains();
    } else if (err.status === 409) showProblems(err.message, []);
    else failed(err);
  }
}

$("btn-review").addEventListener("click", () => applyChange(state.table.change(), T.applyTitle));
$("gains-table").addEventListener("keydown", (ev) => {  // Enter in a cell: review the edits
  if (ev.key === "Enter" && !$("btn-review").disabled) { ev.preventDefault(); $("btn-review").click(); }
});
$("btn-discard").addEventListener("click", () => { state.table.discard(); $("gains-problems").hidden = true; });
$("btn-defaults").addEventListener("click", () => { state.table.loadTarget(state.meta.defaults); $("gains-problems").hidden = true; });
$("btn-undo").addEventListener("click", async () => {
  try {
    const { data } = await api("GET", "/api/audit?action=gains&limit=50");
    const last = data.find((e) => e.applied);
    if (!last) { toast(T.nothingToUndo); return; }
    state.table.loadTarget(last.old);
    await applyChange(state.table.change(), T.undoTitle, `undo of change #${last.id}`);
  } catch (err) { failed(err); }
});

// ---------------------------------------------------------------- change log
function summarise(e) {
  if (e.action === "gains" && e.old && e.new) {
    const parts = [];
    for (const s of ["state1", "state2", "state3", "state4"]) {
      for (const [k, v] of Object.entries(e.new[s] || {})) {
        if (e.old[s] && e.old[s][k] !== v) parts.push(`${s.replace("state", "S")} ${k} ${fmt(e.old[s][k])}→${fmt(v)}`);
      }
    }
    return `Gains v${e.old.version}→v${e.new.version}: ${parts.join(", ") || "no value changed"}`;
  }
  if (e.action === "humrac") return `HuMRAC ${e.old ? "on" : "off"} → ${e.new ? "on" : "off"}`;
  if (e.action === "impedance") return `Impedance ${T[e.old] || e.old} → ${T[e.new] || e.new}`;
  if (e.action === "estop") return e.new ? "E-stop latched" : "E-stop reset";
  if (e.action === "tare") return e.applied && e.new && !("seq" in e.new) ? `IMU tare (${Object.keys(e.new).join(", ")})` : "IMU tare";
  if (e.action === "user.add") return `Account ${e.new.name} (${e.new.role}) added`;
  if (e.action === "user.delete") return `Account ${e.old.name} removed`;
  return e.action;
}

async function loadAudit() {
  try {
    const { data } = await api("GET", "/api/audit?limit=100");
    const body = $("audit-body");
    body.innerHTML = "";
    if (!data.length) {
      body.innerHTML = `<tr><td class="muted">${T.auditEmpty}</td></tr>`;
      return;
    }
    for (const e of data) {
      const tr = document.createElement("tr");
      const when = document.createElement("td");
      when.className = "when";
      when.textContent = new Date(e.at * 1000).toLocaleTimeString();
      const who = document.createElement("td");
      who.textContent = e.user;
      const what = document.createElement("td");
      what.className = "what";
      what.textContent = summarise(e);
      if (e.reason) {
        const r = document.createElement("div");
        r.className = "reason";
        r.textContent = e.reason;
        what.append(r);
      }
      const ok = document.createElement("td");
      ok.className = e.applied ? "yes" : "no";
      ok.textContent = e.applied ? `✓ ${T.auditApplied}` : `✗ ${T.auditNotApplied}`;
      if (e.detail) ok.title = e.detail;
      tr.append(when, who, what, ok);
      body.append(tr);
    }
  } catch (err) { failed(err); }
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
      role.textContent = u.role;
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
    toast(err.problems.length ? err.problems.map(problemText).join("; ") : err.message, true);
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
