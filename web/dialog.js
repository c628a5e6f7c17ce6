// One confirmation dialog for every page: a title, a hint, a list, boxes to tick, a reason.
// "OK" stays disabled until every box is ticked and, if asked, a reason is given.
import { T } from "./messages.js";
import { el } from "./dom.js";

function build() {
  const dlg = el("dialog", { id: "confirm", class: "dialog" });
  const form = el("form", { method: "dialog" },
    el("h2", { id: "confirm-title" }),
    el("p", { id: "confirm-hint", class: "muted small" }),
    el("p", { id: "confirm-warn", class: "warn-text" }),
    el("ul", { id: "confirm-list", class: "diff-list" }),
    el("div", { id: "confirm-checks", class: "checks" }),
    el("label", { id: "confirm-reason-label" }, el("span", { id: "confirm-reason-text" }),
       el("input", { id: "confirm-reason", maxlength: "500", autocomplete: "off" })),
    el("p", { id: "confirm-reason-needed", class: "muted small" }),
    el("div", { class: "dialog-actions", id: "confirm-actions" }));
  dlg.append(form);
  document.body.append(dlg);
  return dlg;
}

/**
 * Ask for a confirmation; resolves to {ok, value, reason}.
 * @param {object} o
 * @param {string} o.title
 * @param {string} [o.hint]
 * @param {string} [o.warn] a warning line in red
 * @param {string[]} [o.items]
 * @param {string[]} [o.checks] each must be ticked before OK
 * @param {boolean} [o.reason] ask a reason (required)
 * @param {string} [o.reasonValue] the reason filled in
 * @param {string} [o.ok] the OK button's text
 * @param {{value: string, text: string, primary?: boolean}[]} [o.buttons] instead of one OK button
 */
export function confirmDialog({ title, hint = "", warn = "", items = [], checks = [], reason = false,
                                reasonValue = "", ok = T.applyNow, buttons = null }) {
  const dlg = document.getElementById("confirm") || build();
  const $ = (id) => dlg.querySelector(`#${id}`);
  $("confirm-title").textContent = title;
  $("confirm-hint").textContent = hint;
  $("confirm-hint").hidden = !hint;
  $("confirm-warn").textContent = warn;
  $("confirm-warn").hidden = !warn;
  $("confirm-list").replaceChildren(...items.map((t) => el("li", { text: t })));
  $("confirm-checks").replaceChildren(...checks.map((t) => el("label", { class: "inline check" },
    el("input", { type: "checkbox", class: "confirm-check" }), el("span", { text: t }))));
  $("confirm-reason-label").hidden = !reason;
  $("confirm-reason-text").textContent = T.reason;
  $("confirm-reason").value = reasonValue;
  $("confirm-reason-needed").textContent = T.reasonRequired;
  const actions = [{ value: "cancel", text: T.cancel }, ...(buttons || [{ value: "ok", text: ok, primary: true }])];
  $("confirm-actions").replaceChildren(...actions.map((b, i) => el("button",
    { value: b.value, class: b.primary ? "primary" : "", id: i === actions.length - 1 ? "confirm-ok" : `confirm-${b.value}` },
    b.text)));
  const update = () => {
    const ticked = [...dlg.querySelectorAll(".confirm-check")].every((c) => c.checked);
    const given = !reason || $("confirm-reason").value.trim() !== "";
    $("confirm-reason-needed").hidden = given;
    for (const b of $("confirm-actions").querySelectorAll("button")) {
      if (b.value !== "cancel") b.disabled = !(ticked && given);
    }
  };
  dlg.oninput = update;
  update();
  dlg.returnValue = "";
  dlg.showModal();
  return new Promise((resolve) => {
    dlg.addEventListener("close", () => {
      const value = dlg.returnValue;
      resolve({ ok: value !== "" && value !== "cancel", value, reason: $("confirm-reason").value.trim() });
    }, { once: true });
  });
}
