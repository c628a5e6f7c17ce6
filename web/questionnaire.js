// The questionnaire form: large, touch-friendly items built from an instrument (Likert, VAS, choice, text).
// The server fills in the mode names (or "the first/second mode" when blinded) and validates;
// a 422 names the items to fix (field "answers.<id>"), shown beside each item in plain words, and
// the count of answers still to fix goes down as they are answered.
import { T, language } from "./messages.js";
import { api, ApiError } from "./api.js";
import { el } from "./dom.js";

function likert(item, state) {
  const row = el("div", { class: "q-scale", role: "radiogroup", "aria-label": item.text });
  const lo = Number(item.min), hi = Number(item.max);
  for (let v = lo; v <= hi; v++) {
    const anchor = item.anchors[String(v)] || "";
    const b = el("button", { type: "button", class: "q-opt", role: "radio", "data-value": String(v) },
      el("span", { class: "q-num", text: String(v) }), el("span", { class: "q-anchor", text: anchor }));
    b.addEventListener("click", () => state.set(item.id, v, row, b));
    row.append(b);
  }
  return row;
}

function choice(item, state) {
  const row = el("div", { class: "q-scale", role: "radiogroup", "aria-label": item.text });
  for (const c of item.choices) {
    const b = el("button", { type: "button", class: "q-opt wide", role: "radio", "data-value": c.value },
      el("span", { class: "q-num", text: c.label }));
    b.addEventListener("click", () => state.set(item.id, c.value, row, b));
    row.append(b);
  }
  return row;
}

function vas(item, state) {
  const lo = item.min ?? 0, hi = item.max ?? 100;
  const wrap = el("div", { class: "q-vas" });
  const input = el("input", { type: "range", min: String(lo), max: String(hi), step: "1", value: String((lo + hi) / 2),
                              "aria-label": item.text });
  const out = el("output", { text: T.notAnswered });
  input.addEventListener("input", () => { out.textContent = input.value; state.set(item.id, Number(input.value)); });
  wrap.append(el("span", { class: "muted small", text: item.anchors[String(lo)] || String(lo) }), input,
              el("span", { class: "muted small", text: item.anchors[String(hi)] || String(hi) }), out);
  return wrap;
}

function text(item, state) {
  const t = el("textarea", { rows: "3", maxlength: String(item.max_length || 2000), "aria-label": item.text });
  t.addEventListener("input", () => state.set(item.id, t.value));
  return t;
}

/**
 * Open the form of one questionnaire step; resolves true when answers were stored.
 * @param {number} sessionId
 * @param {number} stepIndex
 */
export async function openQuestionnaire(sessionId, stepIndex) {
  const { data: form } = await api("GET", `/api/sessions/${sessionId}/questionnaire/${stepIndex}?lang=${language()}`);
  const overlay = document.getElementById("q-overlay");
  const items = document.getElementById("q-items");
  const errorBox = overlay.querySelector(".form-error");
  document.getElementById("q-title").textContent = `${form.instrument.title}`;
  document.getElementById("q-sub").textContent =
    T.qCondition(form.condition, form.first, form.second) + (form.blinded ? T.qBlinded : "") +
    ` · ${form.instrument.id} v${form.instrument.version}` + (form.answered ? T.qAnsweredBefore : "");
  items.replaceChildren();
  errorBox.hidden = true;
  const answers = {};
  const blocks = {};
  const toFix = () => {
    const n = items.querySelectorAll(".q-item.bad").length;
    errorBox.textContent = T.qToFix(n);
    errorBox.hidden = n === 0;
  };
  const state = {
    set(id, value, row, button) {
      answers[id] = value;
      if (row) for (const b of row.querySelectorAll("button")) b.setAttribute("aria-checked", b === button ? "true" : "false");
      const wasBad = blocks[id].classList.contains("bad");
      blocks[id].classList.remove("bad");
      blocks[id].querySelector(".q-problem").textContent = "";
      if (wasBad) toFix();
    },
  };
  const byId = Object.fromEntries(form.items.map((i) => [i.id, i]));
  for (const item of form.items) {
    const block = el("fieldset", { class: "q-item", "data-item": item.id },
      el("legend", { text: `${item.id}. ${item.text}` + (item.required ? "" : T.qOptional) }));
    const widget = { likert, choice, vas, text }[item.type](item, state);
    block.append(widget);
    if (item.allow_na) {
      const na = el("button", { type: "button", class: "q-na", text: T.na });
      na.addEventListener("click", () => {
        state.set(item.id, null, widget.matches(".q-scale") ? widget : null, null);
        na.setAttribute("aria-pressed", "true");
      });
      block.append(na);
    }
    block.append(el("p", { class: "q-problem", role: "alert" }));
    blocks[item.id] = block;
    items.append(block);
  }
  overlay.hidden = false;
  return new Promise((resolve) => {
    const f = document.getElementById("q-form");
    const done = (ok) => { overlay.hidden = true; f.onsubmit = null; resolve(ok); };
    document.getElementById("q-cancel").onclick = () => done(false);
    f.onsubmit = async (ev) => {
      ev.preventDefault();
      errorBox.hidden = true;
      try {
        await api("POST", `/api/sessions/${sessionId}/responses`, { step_index: stepIndex, answers });
        done(true);
      } catch (err) {
        if (err instanceof ApiError && err.problems.length) {
          for (const p of err.problems) {
            const id = String(p.field).replace(/^answers\./, "");
            const b = blocks[id];
            const item = byId[id];
            const text = item && !(id in answers) ? T.qRequired(id, item.allow_na) : p.message;
            if (b) { b.classList.add("bad"); b.querySelector(".q-problem").textContent = text; }
          }
          const first = items.querySelector(".q-item.bad");
          if (first) first.scrollIntoView({ behavior: "smooth", block: "center" });
          toFix();
          return;
        }
        errorBox.textContent = err.message;
        errorBox.hidden = false;
      }
    };
  });
}
