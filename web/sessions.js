// The sessions page: subjects, sessions, the protocol runner (where the session is, what comes next,
// a timer), questionnaires, report with progress, exports. Same login and roles as the dashboard.
import { api, setCsrf, problemText } from "./api.js";
import { openQuestionnaire } from "./questionnaire.js";

const $ = (id) => document.getElementById(id);
const el = (tag, attrs = {}, ...kids) => {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v; else if (k === "text") e.textContent = v; else e.setAttribute(k, v);
  }
  for (const k of kids) e.append(k);
  return e;
};

const S = { me: null, subjects: [], subject: null, protocols: [], sessionId: null, state: null, timerId: null };

function toast(msg) {
  const t = $("toast");
  t.textContent = msg;
  t.hidden = false;
  clearTimeout(toast._id);
  toast._id = setTimeout(() => { t.hidden = true; }, 5000);
}

function showError(form, err) {
  const box = form.querySelector(".form-error");
  box.textContent = err.problems && err.problems.length ? err.problems.map(problemText).join("; ") : err.message;
  box.hidden = false;
}

const fmtS = (s) => {
  const m = Math.floor(s / 60), r = Math.floor(s % 60);
  return `${m}:${String(r).padStart(2, "0")}`;
};
const when = (t) => (t ? new Date(t * 1000).toLocaleString() : "–");

// -- subjects ---------------------------------------------------------------------------------
async function loadSubjects() {
  S.subjects = (await api("GET", "/api/subjects")).data;
  const ul = $("subject-list");
  ul.replaceChildren(...S.subjects.map((s) => {
    const b = el("button", { type: "button", class: S.subject && S.subject.id === s.id ? "picked" : "",
                             text: `${s.code} · ${s.prosthetic_side} · ${s.amputation_level}` });
    b.addEventListener("click", () => pickSubject(s));
    return el("li", {}, b);
  }));
  if (!S.subjects.length) ul.append(el("li", { class: "muted small", text: "No subjects yet." }));
}

async function pickSubject(s) {
  S.subject = s;
  $("sessions-card").hidden = false;
  $("subject-code").textContent = s.code;
  $("subject-facts").textContent = `${s.height_m.toFixed(2)} m, ${s.mass_kg.toFixed(1)} kg, prosthesis ${s.prosthetic_side}, ` +
    `${s.amputation_level}`;
  await loadSubjects();
  const sessions = (await api("GET", `/api/sessions?subject_id=${s.id}`)).data;
  $("session-list").replaceChildren(...sessions.map((x) => {
    const b = el("button", { type: "button", text: `Session ${x.id} · ${when(x.started_at)} · ${x.plan.protocol.id}` +
      (x.closed_at ? " · closed" : "") });
    b.addEventListener("click", () => openSession(x.id));
    return el("li", {}, b);
  }));
}

$("subject-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const f = ev.target;
  f.querySelector(".form-error").hidden = true;
  const body = { code: f.code.value.trim(), height_m: Number(f.height_m.value), mass_kg: Number(f.mass_kg.value),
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
  sel.replaceChildren(...S.protocols.map((p) => el("option", { value: p.id, text: `${p.title} (${p.id} v${p.version})` })));
  const describe = () => {
    const p = S.protocols.find((x) => x.id === sel.value);
    $("protocol-description").textContent = p ? p.description : "";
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
  if (st.kind === "questionnaire") return `Questionnaire (condition ${st.condition})`;
  const mode = labels[st.mode];
  if (st.slot === 0) return `Familiarisation: ${mode}`;
  return `Condition ${st.condition}, mode ${st.slot}: ${mode}` + (blinded ? " (do not tell the subject)" : "");
}

async function refresh() {
  const { data } = await api("GET", `/api/sessions/${S.sessionId}`);
  S.state = data;
  const plan = data.session.plan;
  const labels = data.mode_labels;
  $("run-title").textContent = `Session ${data.session.id} · ${data.subject.code} · ${plan.protocol.title}`;
  $("run-order").textContent = (plan.randomised ? `randomised (seed ${plan.seed})` : "order as listed") +
    (plan.blinded ? " · blinded" : "") + ` · conditions ${plan.condition_order.join(", ")}`;
  const done = new Set(data.progress.done);
  $("step-list").replaceChildren(...plan.steps.map((st) => {
    const cls = done.has(st.index) ? "done" : st.index === data.progress.current ? "current" :
      st.index === data.progress.next ? "next" : "";
    const min = st.kind === "walk" && st.min_duration_s ? ` · ≥ ${fmtS(st.min_duration_s)}` : "";
    return el("li", { class: cls, text: stepText(st, labels, plan.blinded) + min });
  }));
  renderNow(data);
  const rec = data.recorder;
  $("recorder-line").textContent = !rec ? "Recorder: no status (is it running?)" :
    rec.age_s > 3 ? `Recorder: silent for ${rec.age_s.toFixed(0)} s` :
    `Recorder: running · ${Object.keys(rec.open).length ? "recording trial " + Object.keys(rec.open).join(", ") : "idle"}`;
  $("recorder-line").className = !rec || rec.age_s > 3 ? "bad small" : "muted small";
  $("trial-body").replaceChildren(...data.trials.map((t) => el("tr", {},
    el("td", { text: `#${t.id}` }), el("td", { text: `${t.condition}/${t.slot || "F"}` }),
    el("td", { text: labels[t.control_mode] }), el("td", { text: t.status }),
    el("td", { text: t.ended_at ? `${(t.ended_at - t.started_at).toFixed(0)} s` : "…" }),
    el("td", {}, el("a", { href: `/api/trials/${t.id}/export.csv`, text: "CSV" }), " ",
       el("a", { href: `/api/trials/${t.id}/export.c3d`, text: "C3D" })))));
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
    box.append(el("p", { class: "now-what", text: `Walking: ${stepText(st, data.mode_labels, plan.blinded)}` }),
      el("p", { class: `timer ${ok ? "ok" : ""}`, text: fmtS(t.elapsed_s) }),
      el("p", { class: "muted", text: ok ? "Minimum time reached: stop when ready." :
        `${fmtS(t.remaining_s)} to the minimum of ${fmtS(t.min_duration_s)}` }));
    if (therapist) {
      const stop = el("button", { class: "primary big", text: "Stop trial" });
      stop.addEventListener("click", () => act(() => api("POST", `/api/trials/${t.trial_id}/stop`, {})));
      const abort = el("button", { class: "big", text: "Abort trial" });
      abort.addEventListener("click", () => act(() => api("POST", `/api/trials/${t.trial_id}/stop`,
                                                          { abort: true, reason: "aborted by the therapist" })));
      box.append(el("div", { class: "row" }, stop, abort));
    }
    return;
  }
  if (data.progress.complete) {
    box.append(el("p", { class: "now-what", text: "Protocol complete." }),
      el("p", { class: "muted", text: data.session.closed_at ? `Closed ${when(data.session.closed_at)}.` :
        "Build the report below; close the session when nothing more is to be recorded." }));
    if (therapist && !data.session.closed_at) {
      const b = el("button", { text: "Close session" });
      b.addEventListener("click", () => act(() => api("POST", `/api/sessions/${S.sessionId}/close`)));
      box.append(b);
    }
    return;
  }
  const st = data.current_step;
  box.append(el("p", { class: "now-what", text: `Next: ${stepText(st, data.mode_labels, plan.blinded)}` }));
  if (data.next_step) box.append(el("p", { class: "muted", text: `Then: ${stepText(data.next_step, data.mode_labels, plan.blinded)}` }));
  if (!therapist) return;
  if (st.kind === "walk") {
    const b = el("button", { class: "primary big", text: "Start trial" });
    b.addEventListener("click", () => act(() => api("POST", `/api/sessions/${S.sessionId}/trials`, { step_index: st.index })));
    box.append(b);
  } else {
    const b = el("button", { class: "primary big", text: "Open questionnaire" });
    b.addEventListener("click", async () => {
      try { if (await openQuestionnaire(S.sessionId, st.index)) toast("Answers saved."); } catch (err) { toast(err.message); }
      refresh();
    });
    box.append(b);
  }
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
      $("report-what").textContent = job.what;
      await new Promise((r) => setTimeout(r, 250));
      job = (await api("GET", `/api/reports/${job.id}`)).data;
    }
    bar.value = 1;
    if (job.state !== "done") throw new Error(job.error || "the report failed");
    $("report-what").textContent = `done in ${job.took_s.toFixed(1)} s`;
    $("report-links").replaceChildren(
      el("a", { href: `/api/reports/${job.id}/report.html`, target: "_blank", text: "Report (HTML)" }), " · ",
      el("a", { href: `/api/reports/${job.id}/report.pdf`, text: "Report (PDF)" }));
  } catch (err) { toast(err.message); bar.hidden = true; }
});

// The report's language follows the page's (en unless the page is German).
const reportLang = () => ((document.documentElement.lang || "en").startsWith("de") ? "de" : "en");

// -- de-identified archive: a background job with progress, like the report ------------------
$("archive-build").addEventListener("click", async () => {
  const bar = $("archive-progress");
  $("archive-links").replaceChildren();
  try {
    let { data: job } = await api("POST", `/api/sessions/${S.sessionId}/archive`);
    bar.hidden = false;
    while (job.state === "running") {
      bar.value = job.progress;
      $("archive-what").textContent = job.what;
      await new Promise((r) => setTimeout(r, 250));
      job = (await api("GET", `/api/archives/${job.id}`)).data;
    }
    bar.value = 1;
    if (job.state !== "done") throw new Error(job.error || "the archive failed");
    $("archive-what").textContent = `done in ${job.took_s.toFixed(1)} s`;
    $("archive-links").replaceChildren(
      el("a", { href: `/api/archives/${job.id}/archive.zip`, text: "De-identified archive (zip)" }));
  } catch (err) { toast(err.message); bar.hidden = true; }
});

// -- notes of the session and its subject ----------------------------------------------------
function renderNotes(data) {
  const f = $("notes-form");
  f.session.value = data.session.notes || "";
  f.subject.value = data.subject.notes || "";
  f.dataset.session = data.session.id;   // loaded: what is typed from now on is kept
  const by = data.session.notes_updated_by;
  $("notes-state").textContent = by ? `last edited by ${by}, ${when(data.session.notes_updated_at)}` : "";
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
    toast("Notes saved.");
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
  $("who-name").textContent = S.me.name;
  $("who-role").textContent = S.me.role;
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
