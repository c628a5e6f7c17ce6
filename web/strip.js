// The safety strip at the top of every page: the e-stop (any logged-in role), the latched
// banner with its reset (therapists), controller, timing and recorder health in plain words,
// "recording trial N", a low-disk warning, and what to do when the server does not answer.
import { T, bytes, clock, num } from "./messages.js";
import { api } from "./api.js";
import { confirmDialog } from "./dialog.js";
import { el } from "./dom.js";

// A loop within TIMING_OK_HZ of 1 kHz with a p99 period error below TIMING_OK_US is "steady".
const TIMING_OK_HZ = 10;
const TIMING_OK_US = 250;
const POLL_MS = 1000;

export class SafetyStrip {
  /**
   * @param {HTMLElement} host where the strip goes (its content is replaced)
   * @param {object} me the logged-in user ({name, role})
   * @param {object} [h] callbacks: onStatus(status), onEstop(latched), onFailed(err)
   */
  constructor(host, me, h = {}) {
    this.me = me;
    this.h = h;
    this.status = null;
    this.latched = false;
    this.serverUp = true;
    const therapist = me.role === "therapist" || me.role === "admin";
    this.ctl = el("span", { id: "chip-controller", class: "chip", text: "–" });
    this.loop = el("span", { id: "chip-loop", class: "chip muted", text: T.timingUnknown });
    this.rec = el("span", { id: "chip-recorder", class: "chip muted", text: "–" });
    this.trial = el("span", { id: "chip-trial", class: "chip rec", hidden: "" });
    this.patient = el("span", { id: "chip-patient", class: "chip muted", title: T.patientTitle, hidden: "" });
    this.humrac = el("span", { id: "chip-humrac", class: "chip muted", title: T.humracTitle, hidden: "" });
    this.button = el("button", { id: "estop", class: "estop", type: "button", title: T.estopTitle, text: T.estop });
    this.reset = el("button", { id: "estop-reset", type: "button", text: T.estopReset });
    this.reset.hidden = !therapist;
    this.by = el("span", { id: "estop-by", class: "small" });
    this.banner = el("div", { id: "estop-banner", class: "banner danger", role: "alert", hidden: "" },
      el("strong", { text: T.estopLatched }), " ", this.by, " ",
      therapist ? this.reset : el("span", { class: "small", text: T.estopResetByTherapist }));
    this.dead = el("div", { id: "server-banner", class: "banner danger", role: "alert", hidden: "" });
    this.disk = el("div", { id: "disk-banner", class: "banner warn", role: "alert", hidden: "" });
    host.replaceChildren(el("div", { class: "strip-bar" }, this.ctl, this.loop, this.rec, this.trial, this.patient,
                                this.humrac, el("span", { class: "spacer" }), this.button), this.banner, this.dead, this.disk);
    host.classList.add("safety-strip");
    this.button.addEventListener("click", () => this.latch());
    this.reset.addEventListener("click", () => this.clear());
    this.poll();
    this.timer = setInterval(() => this.poll(), POLL_MS);
  }

  async latch() {
    this.show(true);
    try {
      const { data } = await api("POST", "/api/estop");
      this.by.textContent = T.estopLatchedBy(data.by, clock(Date.now() / 1000));
      if (this.h.onEstop) this.h.onEstop(true);
    } catch (err) {
      if (this.h.onFailed) this.h.onFailed(err);
      this.poll();
    }
  }

  async clear() {
    const { ok } = await confirmDialog({ title: T.estopReset, hint: T.estopResetConfirm, ok: T.estopReset });
    if (!ok) return;
    try {
      await api("POST", "/api/estop/reset");
      this.show(false);
      if (this.h.onEstop) this.h.onEstop(false);
    } catch (err) { if (this.h.onFailed) this.h.onFailed(err); }
  }

  /** Show the latch (from the status poll or the telemetry stream). */
  show(on) {
    if (on && !this.latched) this.whoLatched();
    this.latched = on;
    this.banner.hidden = !on;
    document.body.classList.toggle("estop-latched", on);
  }

  async whoLatched() {
    try {
      const { data } = await api("GET", "/api/audit?action=estop&limit=1");
      const e = data[0];
      if (e && e.new === true && e.applied) this.by.textContent = T.estopLatchedBy(e.user, clock(e.at));
    } catch { /* the banner stands without a name */ }
  }

  /** What HuMRAC does (`web/humrac.js` humracWords; the dashboard, which has the stream), or null to hide it. */
  showHumrac(words) {
    this.humrac.hidden = !words;
    if (!words) return;
    this.humrac.textContent = words.strip;
    this.humrac.className = `chip ${words.cls}`;
  }

  /** The running trial's id, or null. */
  get trialId() { return this.status && this.status.controller.trial_id ? this.status.controller.trial_id : null; }

  async poll() {
    let data;
    try {
      data = (await api("GET", "/api/status")).data;
    } catch (err) {
      if (err.status === 401) { if (this.h.onFailed) this.h.onFailed(err); return; }
      this.serverDown();
      return;
    }
    this.serverUp = true;
    this.status = data;
    const c = data.controller;
    const up = c.running;
    this.dead.hidden = up;
    if (!up) this.dead.textContent = c.stalled ? T.controllerStalledBanner : T.controllerDown;
    this.button.disabled = !up;
    this.button.textContent = up ? T.estop : T.estopUnavailable;
    const plant = T.plantNames[c.plant] || c.plant;
    this.ctl.textContent = up ? T.controllerRunning(plant)
      : c.stalled ? T.controllerStalled(num(c.heartbeat_age_s, 1))
      : (c.lifecycle === "absent" ? T.controllerAbsent : T.controllerStopped(T.lifecycles[c.lifecycle] || c.lifecycle));
    this.ctl.className = `chip ${up ? "ok" : "bad"}`;
    if (up && c.loop_hz !== null) {
      const steady = Math.abs(c.loop_hz - 1000) < TIMING_OK_HZ && c.period_err_p99_us < TIMING_OK_US;
      this.loop.textContent = typeof c.stall_max_ms === "number" ? T.timingStalled(num(c.stall_max_ms, 0))
        : steady ? T.timingOk : T.timingBad;
      this.loop.className = `chip ${typeof c.stall_max_ms === "number" ? "bad" : steady ? "muted" : "warn"}`;
      this.loop.title = T.timingTitle(num(c.loop_hz, 0), num(c.period_err_p99_us, 1));
    } else {
      this.loop.textContent = T.timingUnknown;
      this.loop.title = "";
    }
    const r = data.recorder;
    if (r) {
      this.rec.textContent = !r.known ? T.recorderNone : r.alive ? T.recorderReady : T.recorderSilent(num(r.age_s, 0));
      this.rec.className = `chip ${r.known && r.alive ? "muted" : "bad"}`;
    }
    this.trial.hidden = !c.trial_id;
    if (c.trial_id) this.trial.textContent = T.recording(c.trial_id);
    const p = data.patient;   // the simulated patient's falls; null on the hardware: no chip
    this.patient.hidden = !p;
    if (p) {
      this.patient.textContent = T.patient(p.falls, p.fallen);
      this.patient.className = `chip ${p.fallen ? "bad" : p.falls ? "warn" : "muted"}`;
    }
    const d = data.disk;
    this.disk.hidden = !(d && d.low);
    if (d && d.low) this.disk.textContent = T.diskLow(bytes(d.free_bytes), bytes(d.trial_min_bytes));
    if (data.safety && data.safety.estop !== null) this.show(data.safety.estop);
    if (this.h.onStatus) this.h.onStatus(data);
  }

  serverDown() {
    this.serverUp = false;
    this.status = null;
    this.button.disabled = true;
    this.button.textContent = T.estopUnavailable;
    this.ctl.textContent = T.errors.network;
    this.ctl.className = "chip bad";
    this.trial.hidden = true;
    this.dead.textContent = T.serverDead;
    this.dead.hidden = false;
    if (this.h.onStatus) this.h.onStatus(null);
  }
}
