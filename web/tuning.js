// The tuning table: 4 gait states x parameters, units and ranges, the diff against what runs.
// A cell takes either decimal separator; what cannot be read, or lies outside its bounds, is
// marked and named in the therapist's words, and the table reports itself invalid (no apply).
import { T, num, parseNumber } from "./messages.js";

const STATES = ["state1", "state2", "state3", "state4"];
const GROUPS = [
  { key: "viscimp", model: "viscimp", fields: ["K", "B"] },
  { key: "neurimp", model: "neurimp", fields: ["k_i", "b_i", "k_MS", "b_MS", "k_GTO"] },
  { key: "thresholds", model: null, fields: ["theta_set_deg", "exit_theta_deg", "exit_dtheta_deg_s"] },
];
/** The impedance model a field belongs to ("viscimp", "neurimp"), or null for the thresholds both use. */
export function modelOf(field) {
  const g = GROUPS.find((x) => x.fields.includes(field));
  return g ? g.model : null;
}
export const SYMBOLS = { K: "K", B: "B", k_i: "kᵢ", b_i: "bᵢ", k_MS: "k_MS", b_MS: "b_MS", k_GTO: "k_GTO",
                         theta_set_deg: "θ_set", exit_theta_deg: "exit θ", exit_dtheta_deg_s: "exit θ̇" };
const unitOf = (f) => (f.unit && f.unit !== "-" ? f.unit : "");

export class GainsTable {
  constructor(table, onChange) {
    this.table = table;
    this.onChange = onChange;
    this.meta = null;
    this.running = null;
    this.version = null;
    this.impedance = null;
    this.edits = {};       // state -> field -> number, or {raw, error} for what cannot be read
    this.inputs = {};      // "state1.K" -> input
    this.readOnly = false;
  }

  setMeta(meta) {
    this.meta = meta;
    this.fieldMeta = Object.fromEntries(meta.fields.map((f) => [f.name, f]));
    const head = `<tr><th>${T.parameter}</th>${STATES.map((s) => `<th>${T.states[s.slice(-1)]}</th>`).join("")}</tr>`;
    this.table.tHead.innerHTML = head;
    const rows = [];
    for (const g of GROUPS) {
      rows.push(`<tr class="group" data-model="${g.model ?? ""}"><th colspan="5">${T.groups[g.key]}</th></tr>`);
      for (const name of g.fields) {
        const f = this.fieldMeta[name];
        const label = T.fieldLabels[name] || f.label;
        const cells = STATES.map((s) => `<td data-key="${s}.${name}"><input type="text" inputmode="decimal" autocomplete="off" spellcheck="false" aria-label="${label}, ${T.states[s.slice(-1)]}" data-state="${s}" data-field="${name}"></td>`).join("");
        rows.push(`<tr data-model="${g.model ?? ""}"><th class="param" title="${f.description}">${SYMBOLS[name] || name} <span class="unit">${unitOf(f)}</span><small>${label}</small><small class="range">${T.allowed(num(f.min), num(f.max))}</small></th>${cells}</tr>`);
      }
    }
    this.table.tBodies[0].innerHTML = rows.join("");
    this.inputs = {};
    for (const input of this.table.querySelectorAll("input")) {
      this.inputs[`${input.dataset.state}.${input.dataset.field}`] = input;
      input.addEventListener("input", () => this._edited(input));
    }
  }

  setRunning(schedule, version) {
    this.running = schedule;
    this.version = version;
    this.impedance = schedule.impedance;
    for (const s of STATES) {
      for (const [field, value] of Object.entries(this.edits[s] || {})) {
        if (value === schedule[s][field]) delete this.edits[s][field];
      }
    }
    this.render();
  }

  setReadOnly(ro) { this.readOnly = ro; this.render(); }

  _edited(input) {
    const { state, field } = input.dataset;
    const parsed = parseNumber(input.value);
    this.edits[state] = this.edits[state] || {};
    if (parsed.value !== undefined && parsed.value === this.running[state][field]) delete this.edits[state][field];
    else if (parsed.empty && this.running[state][field] === null) delete this.edits[state][field];
    else this.edits[state][field] = parsed.value !== undefined ? parsed.value
      : { raw: input.value.trim(), error: parsed.error || T.emptyCell(this.describe(`${state}.${field}`).what) };
    this._mark(state, field);
    this.onChange();
  }

  /** "kᵢ in state 3" and the unit of a field "state3.k_i" (null if it is not a schedule cell). */
  describe(key) {
    const [state, field] = String(key).split(".");
    const f = this.fieldMeta && this.fieldMeta[field];
    if (!f || !STATES.includes(state)) return null;
    return { what: T.cellName(SYMBOLS[field] || field, state.slice(-1)), unit: unitOf(f) };
  }

  /** Why a cell's value is refused, in the therapist's words, or null. */
  problem(state, field) {
    const v = this.edits[state] && this.edits[state][field];
    if (v === undefined) return null;
    if (typeof v === "object" && v !== null) return v.error;
    const f = this.fieldMeta[field];
    const { what, unit } = this.describe(`${state}.${field}`);
    if (f.min !== null && v < f.min) return T.outOfRange(what, T.mustBe[">="], num(f.min), unit, num(v));
    if (f.max !== null && v > f.max) return T.outOfRange(what, T.mustBe["<="], num(f.max), unit, num(v));
    return null;
  }

  /** Every refused cell: [{key, text}]. */
  problems() {
    const out = [];
    for (const s of STATES) {
      for (const field of Object.keys(this.edits[s] || {})) {
        const text = this.problem(s, field);
        if (text) out.push({ key: `${s}.${field}`, text });
      }
    }
    return out;
  }

  _mark(state, field) {
    const input = this.inputs[`${state}.${field}`];
    const td = input.parentElement;
    const edited = this.edits[state] && field in this.edits[state];
    const bad = edited && this.problem(state, field);
    td.classList.toggle("changed", !!edited);
    td.classList.toggle("invalid", !!bad);
    td.classList.remove("refused");
    input.setAttribute("aria-invalid", bad ? "true" : "false");
    const table1 = num(this.meta.defaults[state][field]);
    td.title = bad || (edited ? T.cellRuns(num(this.running[state][field]), table1) : T.cellTable1(table1));
  }

  render() {
    if (!this.meta || !this.running) return;
    for (const [key, input] of Object.entries(this.inputs)) {
      const [state, field] = key.split(".");
      const edited = this.edits[state] && field in this.edits[state];
      const value = edited ? this.edits[state][field] : this.running[state][field];
      const isNull = this.running[state][field] === null && !edited;
      if (document.activeElement !== input) {
        input.value = isNull ? "" : (typeof value === "object" && value !== null ? value.raw : num(value, 6));
      }
      input.placeholder = isNull ? "—" : "";
      input.disabled = this.readOnly || isNull;
      this._mark(state, field);
    }
    for (const tr of this.table.tBodies[0].rows) {
      const model = tr.dataset.model;
      tr.classList.toggle("inactive", !!model && model !== this.impedance);
    }
  }

  diff() {
    const out = [];
    for (const s of STATES) {
      for (const [field, value] of Object.entries(this.edits[s] || {})) {
        out.push({ state: s, field, from: this.running[s][field], to: value, unit: unitOf(this.fieldMeta[field]) });
      }
    }
    return out;
  }

  change() {
    const body = {};
    for (const d of this.diff()) (body[d.state] = body[d.state] || {})[d.field] = d.to;
    return body;
  }

  /** Edit the table toward `schedule` (defaults, or the one before the last change). */
  loadTarget(schedule) {
    this.edits = {};
    for (const s of STATES) {
      for (const field of Object.keys(this.fieldMeta)) {
        if (schedule[s][field] !== this.running[s][field]) (this.edits[s] = this.edits[s] || {})[field] = schedule[s][field];
      }
    }
    this.render();
    this.onChange();
  }

  discard() { this.edits = {}; this.render(); this.onChange(); }

  markProblems(problems) {
    for (const p of problems) {
      const input = this.inputs[p.field];
      if (input) input.parentElement.classList.add("invalid");
    }
  }

  /** The changes needing an explicit confirmation: by more than `factor` (or its inverse), from 0, to a bound. */
  bigChanges(factor) {
    const out = [];
    for (const d of this.diff()) {
      if (typeof d.to !== "number") continue;
      const f = this.fieldMeta[d.field];
      const what = T.cellName(SYMBOLS[d.field] || d.field, d.state.slice(-1));
      const a = d.from, b = d.to;
      if (a !== null && a !== 0 && b !== 0 && Math.sign(a) !== Math.sign(b)) out.push(T.signChange(what));
      else if (a !== null && a !== 0 && b / a > factor) out.push(T.bigUp(what, num(b / a, 1), num(factor)));
      else if (a !== null && a !== 0 && b !== 0 && a / b > factor) out.push(T.bigDown(what, num(a / b, 1), num(factor)));
      else if (a === 0 && b !== 0) out.push(T.fromZero(what));
      if (f.max !== null && b === f.max) out.push(T.toBound(what, T.boundNames.max));
      else if (f.min !== null && b === f.min && a !== f.min) out.push(T.toBound(what, T.boundNames.min));
    }
    return out;
  }
}

export function describeDiff(d) {
  const state = T.states[d.state.slice(-1)];
  const label = T.fieldLabels[d.field] || d.field;
  return `${state} · ${SYMBOLS[d.field] || d.field} (${label}): ${num(d.from)} → ${num(d.to)}${d.unit ? " " + d.unit : ""}`;
}
