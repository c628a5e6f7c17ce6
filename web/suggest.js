// Suggested gains: a tuning search on the virtual patient scaled to the open session's subject
// (/api/tuning/jobs), its progress with a cancel button, and its proposal as the usual diff with the
// predicted metrics of what runs and of the proposal. "Review and apply" only loads the proposal into
// the gains table as edits: the therapist applies them through the table's normal path.
import { T, clock, num } from "./messages.js";
import { api } from "./api.js";
import { confirmDialog } from "./dialog.js";
import { el } from "./dom.js";
import { describeDiff } from "./tuning.js";

const $ = (id) => document.getElementById(id);
const MODES = ["neurimp", "viscimp", "neurimp+humrac", "viscimp+humrac"];
const POLL_MS = 1000;
const modeName = (m) => T.modeNames[m] || m;

/** " · about N min left" from the rate so far (the held-out walks at the end are not in it). */
function eta(job) {
  if (job.phase !== "searching" || !job.done || !job.updated_at) return "";
  const rate = job.done / Math.max(1, job.updated_at - job.created_at);
  return T.suggestEta(Math.max(1, Math.round((job.total - job.done) / rate / 60)));
}

export class SuggestPanel {
  /**
   * @param {object} o
   * @param {boolean} o.canTune therapist or admin
   * @param {import("./tuning.js").GainsTable} o.table the gains table (what runs, fields and units)
   * @param {() => string} o.runningMode e.g. "neurimp+humrac"
   * @param {(proposal: object, jobId: number, mode: string) => void} o.onReview load a proposal into the table as edits
   * @param {(err: Error) => void} o.onFailed
   * @param {() => void} [o.onAudit] the change log changed
   */
  constructor(o) {
    Object.assign(this, o);
    this.session = null;
    this.job = null;
    this.timer = null;
    this.minimums = null;
    $("suggest-open").addEventListener("click", () => this.openForm());
    $("suggest-close").addEventListener("click", () => { $("suggest-form").hidden = true; });
    $("suggest-mode").addEventListener("change", () => this.showMinimum());
    $("suggest-form").addEventListener("submit", (ev) => { ev.preventDefault(); this.start(false); });
    $("suggest-cancel").addEventListener("click", () => this.cancel());
    $("suggest-apply").addEventListener("click", () => {
      if (this.job && this.job.result && this.job.result.proposal) this.onReview(this.job.result.proposal, this.job.id, this.job.mode);
    });
  }

  /** The session to tune for: #suggest=N (from the sessions page), else the newest open session. */
  async init() {
    const m = /suggest=(\d+)/.exec(location.hash);
    const sessions = (await api("GET", "/api/sessions")).data;
    this.session = (m && sessions.find((s) => s.id === Number(m[1]))) || sessions.find((s) => s.closed_at === null) || null;
    if (this.session) {
      const subject = (await api("GET", `/api/subjects/${this.session.subject_id}`)).data;
      $("suggest-for").textContent = T.suggestFor(subject.code, this.session.id);
    } else {
      $("suggest-for").textContent = T.suggestNoSession;
    }
    this.enable();
    this.minimums = (await api("GET", "/api/tuning/minimums")).data;
    const jobs = (await api("GET", "/api/tuning/jobs")).data;
    const running = jobs.find((j) => j.state === "running");
    const mine = this.session && jobs.find((j) => j.session_id === this.session.id);
    const show = running || mine;
    if (show) await this.follow(show.id);
  }

  enable() {
    const running = this.job && this.job.state === "running";
    $("suggest-open").disabled = !this.canTune || !this.session || this.session.closed_at !== null || running;
  }

  openForm() {
    const sel = $("suggest-mode");
    const current = this.runningMode();
    sel.replaceChildren(...MODES.map((m) => el("option", { value: m, text: modeName(m) })));
    sel.value = MODES.includes(current) ? current : "neurimp";
    this.showMinimum();
    $("suggest-form").hidden = false;
    sel.focus();
  }

  /** The form's minimum for the chosen mode: fewer evaluations cannot move the search from its start. */
  showMinimum() {
    const m = this.minimums;
    const n = m && m.evaluations[$("suggest-mode").value];
    $("suggest-evaluations").min = String(n || 2);
    $("suggest-minimum").textContent = n ? T.suggestMinimum(n, m.generations) : "";
  }

  async start(confirmed) {
    const body = { session_id: this.session.id, mode: $("suggest-mode").value,
                   evaluations: Number($("suggest-evaluations").value) };
    if (confirmed) body.confirm_during_trial = true;
    try {
      const { data } = await api("POST", "/api/tuning/jobs", body);
      $("suggest-form").hidden = true;
      if (this.onAudit) this.onAudit();
      await this.follow(data.id, data);
    } catch (err) {
      if (err.status === 409 && err.detail && err.detail.confirm) {
        const { ok } = await confirmDialog({ title: T.suggestTitle, warn: err.detail.message,
                                             checks: [T.suggestConfirmTrial], ok: T.suggestStart });
        if (ok) await this.start(true);
        return;
      }
      this.onFailed(err);
    }
  }

  async cancel() {
    if (!this.job) return;
    try {
      this.show((await api("POST", `/api/tuning/jobs/${this.job.id}/cancel`)).data);
      if (this.onAudit) this.onAudit();
    } catch (err) { this.onFailed(err); }
  }

  /** Show job `id` and poll it until it ends. */
  async follow(id, first = null) {
    clearTimeout(this.timer);
    let job = first || (await api("GET", `/api/tuning/jobs/${id}`)).data;
    this.show(job);
    while (job.state === "running") {
      await new Promise((r) => { this.timer = setTimeout(r, POLL_MS); });
      try { job = (await api("GET", `/api/tuning/jobs/${id}`)).data; } catch (err) { this.onFailed(err); return; }
      this.show(job);
    }
  }

  show(job) {
    this.job = job;
    this.enable();
    const running = job.state === "running";
    const other = this.session && job.session_id !== this.session.id;
    $("suggest-progress").hidden = !running;
    $("suggest-cancel").disabled = !this.canTune || job.phase === "cancelling";
    $("suggest-result").hidden = true;
    const what = $("suggest-what");
    if (running) {
      // indeterminate until the first batch is scored: an empty bar would read as "stuck"
      if (job.total && job.done) $("suggest-bar").value = job.done / job.total;
      else $("suggest-bar").removeAttribute("value");
      const line = job.phase === "cancelling" ? T.suggestCancelling(job.id)
        : job.phase === "held-out" ? T.suggestHeldout(job.id)
        : job.total ? T.suggestSearching(job.id, job.done, job.total, job.best_cost === null ? null : num(job.best_cost, 2))
        : T.suggestStarting(job.id);
      what.textContent = (other ? `${T.suggestOther(job.id, job.session_id)} ${line}` : line) + eta(job);
      return;
    }
    if (job.state === "done") {
      what.textContent = T.suggestDone(job.id, modeName(job.mode), clock(job.ended_at));
      if (!other) this.result(job);
    } else if (job.state === "cancelled") what.textContent = T.suggestCancelled(job.id);
    else what.textContent = T.suggestFailed(job.id, job.error);
  }

  result(job) {
    const r = job.result;
    if (!r) return;
    const p = r.predicted || {};
    const ms = (x, d, unit) => (x && x.mean !== null && x.mean !== undefined
      ? `${num(x.mean, d, true)} ± ${num(x.sd || 0, d, true)}${unit}` : "–");
    const rows = [
      [T.suggestRmse, (q) => ms(q.stance_rmse_deg, 2, "°")],
      [T.suggestCycles, (q) => (q.full_cycle_fraction ? `${num(100 * q.full_cycle_fraction.mean, 0)} %` : "–")],
      [T.suggestFalls, (q) => (q.falls ? T.suggestFallsValue(q.falls.total, q.walks) : "–")],
      [T.suggestHip, (q) => ms(q.hip_effort_nm_kg, 2, " Nm/kg")],
    ];
    $("suggest-metrics-head").replaceChildren(el("tr", {}, el("th", { text: "" }),
      el("th", { scope: "col", text: T.suggestStartCol(r.start ? r.start.version : "?") }),
      el("th", { scope: "col", text: T.suggestProposalCol })));
    $("suggest-metrics").replaceChildren(...rows.map(([label, f]) => el("tr", {},
      el("th", { scope: "row", text: label }), el("td", { text: p.start ? f(p.start) : "–" }),
      el("td", { text: p.proposal ? f(p.proposal) : "–" }))));
    const changes = r.changes || [];
    const rank = (d) => changes.findIndex((c) => c.state === d.state && c.name === d.field);
    const diffs = this.diff(r.proposal || {}).sort((a, b) => rank(a) - rank(b));   // the one worth most first
    const effect = (d) => {
      const c = changes[rank(d)];
      if (!c) return "";
      return ` — ${c.effect_cost === null ? T.suggestEffectUnknown : T.suggestEffect(num(c.effect_cost, 2, true))}`;
    };
    $("suggest-diff").replaceChildren(...diffs.map((d) => el("li", { text: describeDiff(d) + effect(d) })));
    const notes = (job.uses || []).map((u) => T.suggestApplied(u.user_name, clock(u.at), u.schedule_version));
    const left = changes.filter((c) => !c.in_proposal).map((c) => describeDiff({ state: c.state, field: c.name,
      from: c.from, to: c.to, unit: this.unit(c.name) }));
    if (left.length) notes.push(T.suggestLeftOut(left.join("; ")));
    const none = r.no_proposal;
    if (none) {
      notes.push(T.suggestNoProposal(none.candidates, none.generations, none.popsize, none.minimum_evaluations,
                                     job.total < none.minimum_evaluations));
    } else if (!diffs.length && !notes.length) notes.push(T.suggestNoChange);   // once applied, nothing differs
    if (r.improved === false) notes.push(T.suggestNotImproved);
    const impedance = job.mode.split("+")[0];
    if (this.table.impedance && impedance !== this.table.impedance) {
      notes.push(T.suggestOtherMode(modeName(job.mode), modeName(this.runningMode())));
    }
    $("suggest-note").textContent = notes.join(" ");
    $("suggest-note").hidden = !notes.length;
    $("suggest-apply").hidden = !diffs.length;
    $("suggest-apply").disabled = !this.canTune;
    $("suggest-result").hidden = false;
  }

  /** The unit of a gains field for the diff's text ("" for a dimensionless one). */
  unit(field) {
    const f = this.table.fieldMeta ? this.table.fieldMeta[field] : null;
    return f && f.unit && f.unit !== "-" ? f.unit : "";
  }

  /** The proposal against what runs now: [{state, field, from, to, unit}] of the values that differ. */
  diff(proposal) {
    const out = [];
    const running = this.table.running || {};
    for (const [state, fields] of Object.entries(proposal)) {
      for (const [field, to] of Object.entries(fields || {})) {
        const from = running[state] ? running[state][field] : null;
        if (from === to) continue;
        out.push({ state, field, from, to, unit: this.unit(field) });
      }
    }
    return out;
  }
}
