// The modes panel: the preset (and "sc, modified" with what changed), each setting's
// field with its bounds from the controllers' declaration, refused in place when wrong.
import { reason } from "./api.js";
import { buttonName, mapping, setMapping } from "./input.js";
import { $, state } from "./state.js";

export async function loadPresets() {
  state.presets = await (await fetch("/api/presets")).json();
  $("preset").innerHTML = Object.keys(state.presets).map((p) => `<option>${p}</option>`).join("")
    + `<option value="">(custom)</option>`;
}

function get(obj, key) { return key.split(".").reduce((o, k) => (o ? o[k] : undefined), obj); }

export function showModes(modes) {
  state.modes = modes;
  setMapping(modes.config.input);
  $("deadman").querySelector(".small").textContent = `${buttonName(mapping.deadman)} / hold Space`;
  $("preset").value = modes.preset ?? "";
  // (modified from a preset: which settings, from what, so "custom" never hides it)
  const changes = Object.entries(modes.modified || {}).map(([k, [a, b]]) => `${k} ${a} → ${b}`);
  $("preset-help").textContent = modes.preset ? state.presets[modes.preset] ?? ""
    : modes.based_on ? `${modes.based_on}, modified: ${changes.join(", ")}` : "custom settings";
  const custom = $("preset").querySelector('option[value=""]');
  if (custom) custom.textContent = !modes.preset && modes.based_on ? `${modes.based_on}, modified` : "(custom)";
  for (const el of document.querySelectorAll("[data-key]")) {
    const v = get(modes.config, el.dataset.key);
    el.value = v === null ? "" : String(v);  // null: derived from the model ("auto")
    if (el.dataset.type === "number") setBounds(el, fieldSchema(el.dataset.key));
  }
}

// A setting's bounds come from the controllers' own declaration (GET /api/modes/schema),
// never copied into the page.
function fieldSchema(key) {
  let node = state.schema;
  for (const part of key.split(".")) {
    if (!node) return null;
    if (node.$ref) node = state.schema.$defs[node.$ref.split("/").pop()];
    node = node.properties?.[part];
  }
  return node?.$ref ? state.schema.$defs[node.$ref.split("/").pop()] : node;
}

function setBounds(el, f) {
  if (!f) return;
  if (f.anyOf) {  // `number | null`: null is the model's own value
    el.placeholder = "auto";
    f = f.anyOf.find((x) => x.type === "number") ?? f;
  }
  const lo = f.minimum ?? f.exclusiveMinimum, hi = f.maximum ?? f.exclusiveMaximum;
  if (lo !== undefined) el.min = String(lo); else el.removeAttribute("min");
  if (hi !== undefined) el.max = String(hi); else el.removeAttribute("max");
}

async function putModes(body) {
  const r = await fetch("/api/modes", { method: "PUT", headers: { "content-type": "application/json" }, body: JSON.stringify(body) });
  const data = await r.json();
  if (r.ok) { $("modes-error").textContent = ""; showModes(data); }
  else {  // (the modes in force shown again, and the reason with them: one update)
    const inForce = await (await fetch("/api/modes")).json();
    showModes(inForce);
    $("modes-error").textContent = reason(r, data);
  }
}

$("preset").addEventListener("change", () => { if ($("preset").value) putModes({ preset: $("preset").value }); });
// A number field holding what is not a number ("1e", "--2") reads as "", which is not
// the operator clearing it: refused in place, the value in force shown again.  (An
// empty field left holding such text fires no change: its blur is caught too.)
function notANumber(el) {
  const v = el.value;
  if (!el.validity.badInput && (v.trim() === "" || Number.isFinite(Number(v)))) return false;
  $("modes-error").textContent = `${el.dataset.key}: ${v ? `"${v}" ` : ""}is not a number; the value in force is kept`;
  showModes(state.modes);
  return true;
}

for (const el of document.querySelectorAll("[data-key]")) {
  el.addEventListener("change", () => {
    let v = el.value;
    if (el.dataset.type === "bool") v = v === "true";
    if (el.dataset.type === "number") {
      if (notANumber(el)) return;
      v = v.trim() === "" ? null : Number(v);  // "": back to the model's own value, if any
    }
    putModes({ set: { [el.dataset.key]: v } });
  });
  if (el.dataset.type === "number") el.addEventListener("blur", () => notANumber(el));
}
