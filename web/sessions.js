// The sessions page: subjects, sessions, the protocol runner (where the session is, what comes next,
// a timer, the marks of each trial), questionnaires, report with progress, exports. Same login, roles,
// language and safety strip as the dashboard.
import { LANGUAGES, T, dateTime, jobStep, language, num, parseNumber, setLanguage, translatePage } from "./messages.js";
import { api, setCsrf, problemText } from "./api.js";
import { confirmDialog } from "./dialog.js";
import { openQuestionnaire } from "./questionnaire.js";
import { SafetyStrip } from "./strip.js";
import { el } from "./dom.js";

const $ = (id) => document.getElementById(id);

const S = { me: null, subjects: [], subject: null, protocols: [], sessionId: null, state: null, timerId: null,
            strip: null };

function toast(msg) {
  const t = $("toast");
  t.textContent = msg;
  t.hidden = false;
  clearTimeout(toast._id);
  toast._id = setTimeout(() => { t.hidden = true; }, 5000);
}

function showError(form, err) {
  const box = form.querySelector(".form-error");
  box.textContent = err.problems && err.problems.length ? err.problems.map((p) => problemText(p)).join("; ")
    : err.message;
  box.hidden = false;
}

const fmtS = (s) => {
  const m = Math.floor(s / 60), r = Math.floor(s % 60);
  return `${m}:${String(r).padStart(2, "0")}`;
};
const when = dateTime;

// -- subjects ---------------------------------------------------------------------------------
async function loadSubjects() {
  S.subjects = (await api("GET", "/api/subjects")).data;
  const ul = $("subject-list");
  ul.replaceChildren(...S.subjects.map((s) => {
    const b = el("button", { type: "button", class: S.subject && S.subject.id === s.id ? "picked" : "",
                             text: `${s.code} · ${T.sides[s.prosthetic_side]} · ${s.amputation_level}` });
    b.addEventListener("click", () => pickSubject(s));
    return el("li", {}, b);
  }));
  if (!S.subjects.length) ul.append(el("li", { class: "muted small", text: T.noSubjects }));
}

async function pickSubject(s) {
  S.subject = s;
  $("sessions-card").hidden = false;
  $("subject-code").textContent = s.code;
  $("subject-facts").textContent = T.subjectFacts(num(s.height_m, 2, true), num(s.mass_kg, 1, true), T.sides[s.prosthetic_side],
                                                  s.amputation_level);
  await loadSubjects();
  const sessions = (await api("GET", `/api/sessions?subject_id=${s.id}`)).data;
  $("session-list").replaceChildren(...sessions.map((x) => {
    const b = el("button", { type: "button", text: T.sessionItem(x.id, when(x.started_at), x.plan.protocol.id) +
      (x.closed_at ? T.closedTag : "") });
    b.addEventListener("click", () => openSession(x.id));
    return el("li", {}, b);
  }));
}

$("subject-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const f = ev.target;
  f.querySelector(".form-error").hidden = true;
  const number = (input) => { const p = parseNumber(input.value); return p.value !== undefined ? p.value : input.value; };
  const body = { code: f.code.value.trim(), height_m: number(f.height_m), mass_kg: number(f.mass_kg),
                 prosthetic_side: f.prosthetic_side.value, amputation_level: f.amputation_level.value.trim(),
                 notes: f.notes.value };
  try {
    const { data } = await api("POST", "/api/subjects", body);
    f.reset();
    $("subject-new").open = false;
    await pickSubject(data);
  } catch (err) { showError(f, err); }
});

// -- sessions ---------------------------------------------------------------------------------
async function loadProtocols() {
  S.protocols = (await api("GET", "/api/protocols")).data;
  const sel = $("protocol-select");
  sel.replaceChildren(...S.protocols.map((p) => el("option", { value: p.id,
                                                                text: `${localised(p, "title")} (${p.id} v${p.version})` })));
  const describe = () => {
    const p = S.protocols.find((x) => x.id === sel.value);
    $("protocol-description").textContent = p ? localised(p, "description") : "";
  };
  sel.addEventListener("change", describe);
  describe();
}

$("session-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const f = ev.target;
  f.querySelector(".form-error").hidden = true;
  const body = { subject_id: S.subject.id, protocol_id: f.protocol_id.value, randomise: f.randomise.checked,
                 blinded: f.blinded.checked, notes: f.notes.value };
  if (f.seed.value !== "") body.seed = Number(f.seed.value);
  try {
    const { data } = await api("POST", "/api/sessions", body);
    f.closest("details").open = false;
    await pickSubject(S.subject);
    await openSession(data.id);
  } catch (err) { showError(f, err); }
});

async function openSession(id) {
  S.sessionId = id;
  history.replaceState(null, "", `#session=${id}`);
  $("run-card").hidden = false;
  await refresh();
  renderNotes(S.state);
  clearInterval(S.timerId);
  S.timerId = setInterval(() => { refresh().catch(() => {}); }, 1000);
}

// -- the runner -------------------------------------------------------------------------------
function stepText(st, labels, blinded) {
  if (st.kind === "questionnaire") return T.stepQuestionnaire(st.condition);
  const mode = labels[st.mode];
  if (st.slot === 0) return T.stepFamiliarisation(mode);
  return T.stepWalk(st.condition, st.slot, mode) + (blinded ? T.doNotTell : "");
}

/** What a finished trial's analysis must know, and whether it leaves its step due. */
function trialMarks(t, plan, trials) {
  const st = plan.steps[t.step_index];
  const short = t.status === "done" && t.ended_at && st.min_duration_s && t.ended_at - t.started_at < st.min_duration_s;
  const out = [];
  if (t.marks.estop) out.push(T.markEstop);
  if (short) out.push(T.markShort);
  if (t.marks.gain_changes) out.push(T.markGains(t.marks.gain_changes));
  const left = t.status === "done" && (t.marks.estop || short) && !t.accepted_by;
  // the step walked again: a later trial of it counts
  const redone = left && trials.find((x) => x.id > t.id && x.step_index === t.step_index && x.status === "done"
    && !trialMarks(x, plan, []).due);
  const due = left && !redone;
  if (t.accepted_by) out.push(T.markAccepted(t.accepted_by));
  else if (redone) out.push(T.stepRedone(redone.id));
  else if (due) out.push(T.stepStaysDue);
  return { text: out.join(" · "), due, bad: t.marks.estop };
}

async function acceptTrial(t) {
  const { ok, reason } = await confirmDialog({ title: T.acceptTitle(t.id), hint: T.acceptHint, reason: true,
                                               ok: T.acceptTrial });
  if (ok) await act(() => api("POST", `/api/trials/${t.id}/accept`, { reason }));
}

async function refresh() {
  const { data } = await api("GET", `/api/sessions/${S.sessionId}`);
  S.state = data;
  const plan = data.session.plan;
  const labels = data.mode_labels;
  $("run-title").textContent = T.runTitle(data.session.id, data.subject.code, localised(plan.protocol, "title"));
  $("suggest-link").href = `./#suggest=${data.session.id}`;
  $("suggest-link").hidden = data.session.closed_at !== null;
  $("run-order").textContent = (plan.randomised ? T.orderRandom(plan.seed) : T.orderListed) +
    (plan.blinded ? T.blindedTag : "") + T.conditionsList(plan.condition_order.join(", "));
  const done = new Set(data.progress.done);
  $("step-list").replaceChildren(...plan.steps.map((st) => {
    const cls = done.has(st.index) ? "done" : st.index === data.progress.current ? "current" :
      st.index === data.progress.next ? "next" : "";
    const min = st.kind === "walk" && st.min_duration_s ? T.atLeast(fmtS(st.min_duration_s)) : "";
    return el("li", { class: cls, text: stepText(st, labels, plan.blinded) + min });
  }));
  renderNow(data);
  const H = T.trialHead;
  $("trial-head").replaceChildren(el("tr", {}, ...[H.trial, H.condition, H.mode, H.status, H.duration, H.marks,
                                                   H.exports].map((h) => el("th", { text: h }))));
  const therapist = S.me.role !== "viewer";
  $("trial-body").replaceChildren(...data.trials.map((t) => {
    const m = trialMarks(t, plan, data.trials);
    const marks = el("td", { class: m.bad ? "marks bad" : "marks", text: m.text });
    if (m.due && therapist && !data.session.closed_at) {
      const b = el("button", { type: "button", class: "link accept", text: T.acceptTrial });
      b.addEventListener("click", () => acceptTrial(t));
      marks.append(" ", b);
    }
    return el("tr", { "data-trial": String(t.id) },
      el("td", { text: `#${t.id}` }), el("td", { text: `${t.condition}/${t.slot || "F"}` }),
      el("td", { text: labels[t.control_mode] }), el("td", { text: T.trialStatus[t.status] || t.status }),
      el("td", { text: t.ended_at ? `${num(t.ended_at - t.started_at, 0)} s` : "…" }), marks,
      el("td", {}, el("a", { href: `/api/trials/${t.id}/export.csv`, text: "CSV" }), " ",
         el("a", { href: `/api/trials/${t.id}/export.c3d`, text: "C3D" })));
  }));
}

function renderNow(data) {
  const box = $("now-card");
  box.replaceChildren();
  const plan = data.session.plan;
  const therapist = S.me.role !== "viewer";
  if (data.timer) {
    const t = data.timer;
    const trial = data.trials.find((x) => x.id === t.trial_id);
    const st = plan.steps[trial.step_index];
    const ok = t.remaining_s <= 0;
    const estop = trial.marks.estop || (S.strip && S.strip.latched);
    box.append(el("p", { class: "now-what", text: T.walking(stepText(st, data.mode_labels, plan.blinded)) }));
    const latched = S.strip && S.strip.latched;   // latched now, or latched earlier and reset
    if (estop) box.append(el("p", { class: "estop-note", role: "alert", text: latched ? T.estopInTrial : T.estopWasReset }));
    box.append(el("p", { class: `timer ${ok && !estop ? "ok" : ""} ${estop ? "stopped" : ""}`, text: fmtS(t.elapsed_s) }),
      el("p", { class: "muted", text: ok ? T.minReached : T.toMinimum(fmtS(t.remaining_s), fmtS(t.min_duration_s)) }));
    if (trial.marks.gain_changes) box.append(el("p", { class: "muted small", text: T.markGains(trial.marks.gain_changes) }));
    if (therapist) {
      const stop = el("button", { class: "primary big", text: T.stopTrial });
      stop.addEventListener("click", () => stopTrial(t));
      const abort = el("button", { class: "big", text: T.abortTrial });
      abort.addEventListener("click", () => act(() => api("POST", `/api/trials/${t.trial_id}/stop`,
                                                          { abort: true, reason: T.abortReason })));
      box.append(el("div", { class: "row" }, stop, abort));
    }
    return;
  }
  if (data.progress.complete) {
    box.append(el("p", { class: "now-what", text: T.protocolComplete }),
      el("p", { class: "muted", text: data.session.closed_at ? T.closedAt(when(data.session.closed_at)) :
        T.buildThenClose }));
    if (therapist && !data.session.closed_at) {
      const b = el("button", { text: T.closeSession });
      b.addEventListener("click", async () => {
        const after = await modeAfterClose(data.session);
        const { ok, value } = await confirmDialog({ title: T.closeSession, hint: `${T.closeConfirm} ${after.hint}`,
                                                    ok: T.closeSession, buttons: after.buttons });
        if (ok) await act(() => api("POST", `/api/sessions/${S.sessionId}/close`,
                                    { return_to_start_mode: value === "return" }));
      });
      box.append(b);
    }
    return;
  }
  const st = data.current_step;
  if (data.session.closed_at) {   // ended early: what was left
    const left = plan.steps.filter((x) => !data.progress.done.includes(x.index)).map((x) => x.index + 1);
    box.append(el("p", { class: "now-what", text: T.endedEarly(left.join(", ")) }),
      el("p", { class: "muted", text: T.closedAt(when(data.session.closed_at)) }));
    return;
  }
  box.append(el("p", { class: "now-what", text: T.next(stepText(st, data.mode_labels, plan.blinded)) }));
  if (data.next_step) box.append(el("p", { class: "muted", text: T.then(stepText(data.next_step, data.mode_labels, plan.blinded)) }));
  if (!therapist) return;
  if (st.kind === "walk") {
    const b = el("button", { class: "primary big", text: T.startTrial });
    b.addEventListener("click", () => act(() => startTrial(st.index)));
    box.append(b);
  } else {
    const b = el("button", { class: "primary big", text: T.openQuestionnaire });
    b.addEventListener("click", async () => {
      try { if (await openQuestionnaire(S.sessionId, st.index)) toast(T.answersSaved); } catch (err) { toast(err.message); }
      refresh();
    });
    box.append(b);
  }
  const left = plan.steps.filter((x) => !data.progress.done.includes(x.index)).map((x) => x.index + 1);
  const early = el("button", { id: "end-early", text: T.endEarly });
  early.addEventListener("click", async () => {
    const after = await modeAfterClose(data.session);
    const { ok, reason, value } = await confirmDialog({ title: T.endEarly, reason: true, ok: T.endEarly,
      hint: `${T.endEarlyConfirm(left.join(", "))} ${after.hint}`, buttons: after.buttons });
    if (ok) await act(() => api("POST", `/api/sessions/${S.sessionId}/close`,
                                { reason, return_to_start_mode: value === "return" }));
  });
  box.append(el("div", { class: "row" }, early));
}

/** A protocol's text in the page's language, English where its file has none. */
function localised(protocol, key) {
  return ((protocol.translations || {})[language()] || {})[key] || protocol[key];
}

/** What the controller runs after the session closes: the last condition's mode stays, or, where the
 *  session started with another and the therapist chooses it, that one returns (the dialog's buttons). */
async function modeAfterClose(sess) {
  const name = (imp, humrac) => T.modeNames[`${imp}${humrac ? "+humrac" : ""}`] || imp;
  let now;
  try {
    const m = (await api("GET", "/api/mode")).data;
    now = name(m.impedance, m.humrac);
  } catch { return { hint: "", buttons: null }; }
  const start = sess.start_impedance ? name(sess.start_impedance, sess.start_humrac) : null;
  if (!start || start === now) return { hint: T.modeStays(now), buttons: null };
  return { hint: T.modeChoice(now, start),
           buttons: [{ value: "return", text: T.closeReturn(start) }, { value: "ok", text: T.closeKeep(now), primary: true }] };
}

/** Start the walk of step `index`; beside a running tuning job on the hardware, only after a confirmation. */
async function startTrial(index) {
  try {
    await api("POST", `/api/sessions/${S.sessionId}/trials`, { step_index: index });
  } catch (err) {
    if (err.status !== 409 || !err.detail || err.detail.confirm !== "confirm_tuning_job") throw err;
    const { ok } = await confirmDialog({ title: T.startTrial, warn: err.detail.message,
                                         checks: [T.trialBesideTuningConfirm], ok: T.startTrial });
    if (ok) await api("POST", `/api/sessions/${S.sessionId}/trials`, { step_index: index, confirm_tuning_job: true });
  }
}

/** Stop the running trial; before its minimum time, ask whether its step stays due or the trial is accepted. */
async function stopTrial(t) {
  let body = {};
  if (t.remaining_s > 0) {
    const { ok, value } = await confirmDialog({
      title: T.earlyStopTitle, hint: T.earlyStopHint(fmtS(t.elapsed_s), fmtS(t.min_duration_s)),
      buttons: [{ value: "again", text: T.stopWalkAgain, primary: true }, { value: "accept", text: T.stopAccept }] });
    if (!ok) return;
    if (value === "accept") body = { accept: true, reason: T.earlyAcceptReason };
  }
  await act(() => api("POST", `/api/trials/${t.trial_id}/stop`, body));
}

async function act(fn) {
  try { await fn(); } catch (err) { toast(err.message); }
  await refresh();
}

// -- report -----------------------------------------------------------------------------------
$("report-build").addEventListener("click", async () => {
  const bar = $("report-progress");
  $("report-links").replaceChildren();
  try {
    let { data: job } = await api("POST", `/api/sessions/${S.sessionId}/report?lang=${reportLang()}`,
                                  { reference: $("report-reference").value });
    bar.hidden = false;
    while (job.state === "running") {
      bar.value = job.progress;
      $("report-what").textContent = jobStep(job.what);
      await new Promise((r) => setTimeout(r, 250));
      job = (await api("GET", `/api/reports/${job.id}`)).data;
    }
    bar.value = 1;
    if (job.state !== "done") throw new Error(job.error || T.reportFailed);
    $("report-what").textContent = T.reportDone(num(job.took_s, 1));
    $("report-links").replaceChildren(
      el("a", { href: `/api/reports/${job.id}/report.html`, target: "_blank", text: T.reportHtml }), " · ",
      el("a", { href: `/api/reports/${job.id}/report.pdf`, text: T.reportPdf }));
  } catch (err) { toast(err.message); bar.hidden = true; }
});

// The report is written in the language the page shows (the user's choice, else the browser's).
const reportLang = () => language();

// -- de-identified archive: a background job with progress, like the report ------------------
$("archive-build").addEventListener("click", async () => {
  const bar = $("archive-progress");
  $("archive-links").replaceChildren();
  try {
    let { data: job } = await api("POST", `/api/sessions/${S.sessionId}/archive`);
    bar.hidden = false;
    while (job.state === "running") {
      bar.value = job.progress;
      $("archive-what").textContent = jobStep(job.what);
      await new Promise((r) => setTimeout(r, 250));
      job = (await api("GET", `/api/archives/${job.id}`)).data;
    }
    bar.value = 1;
    if (job.state !== "done") throw new Error(job.error || T.archiveFailed);
    $("archive-what").textContent = T.reportDone(num(job.took_s, 1));
    $("archive-links").replaceChildren(
      el("a", { href: `/api/archives/${job.id}/archive.zip`, text: T.archive }));
  } catch (err) { toast(err.message); bar.hidden = true; }
});

// -- notes of the session and its subject ----------------------------------------------------
function renderNotes(data) {
  const f = $("notes-form");
  f.session.value = data.session.notes || "";
  f.subject.value = data.subject.notes || "";
  f.dataset.session = data.session.id;   // loaded: what is typed from now on is kept
  const by = data.session.notes_updated_by;
  $("notes-state").textContent = by ? T.notesEditedBy(by, when(data.session.notes_updated_at)) : "";
}

$("notes-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const f = ev.target;
  f.querySelector(".form-error").hidden = true;
  try {
    const st = S.state;
    if (f.session.value !== (st.session.notes || "")) {
      await api("PUT", `/api/sessions/${S.sessionId}/notes`, { text: f.session.value });
    }
    if (f.subject.value !== (st.subject.notes || "")) {
      await api("PUT", `/api/subjects/${st.subject.id}/notes`, { text: f.subject.value });
    }
    await refresh();
    renderNotes(S.state);
    toast(T.notesSaved);
  } catch (err) { showError(f, err); }
});

// -- start ------------------------------------------------------------------------------------
async function main() {
  try {
    const { data } = await api("GET", "/api/auth/me");
    S.me = { ...data.user, csrf_token: data.csrf_token };
  } catch {
    location.href = "./";   // the dashboard page signs in
    return;
  }
  setCsrf(S.me.csrf_token);
  setLanguage(S.me.language);
  translatePage();
  document.title = T.sessionsTitle;
  for (const o of document.querySelectorAll("[name=prosthetic_side] option")) o.textContent = T.sides[o.value];
  $("language").replaceChildren(...LANGUAGES.map((l) => el("option", { value: l, text: T.languageNames[l] })));
  $("language").value = language();
  $("language").addEventListener("change", async (ev) => {
    try { await api("PUT", "/api/auth/me/language", { language: ev.target.value }); location.reload(); }
    catch (err) { toast(err.message); }
  });
  $("logout").addEventListener("click", async () => {
    try { await api("POST", "/api/auth/logout"); } catch { /* the session is gone either way */ }
    location.href = "./";   // the dashboard page signs in
  });
  S.strip = new SafetyStrip($("safety-strip"), S.me, { onFailed: (err) => toast(err.message),
                                                       onEstop: () => refresh().catch(() => {}) });
  $("who-name").textContent = S.me.name;
  $("who-role").textContent = T.roles[S.me.role] || S.me.role;
  document.body.classList.toggle("read-only", S.me.role === "viewer");
  await Promise.all([loadSubjects(), loadProtocols()]);
  const m = /session=(\d+)/.exec(location.hash);
  if (m) {
    const { data } = await api("GET", `/api/sessions/${m[1]}`);
    await pickSubject(data.subject);
    await openSession(Number(m[1]));
  }
}

main();
