// Tiny DOM builder: h("tag#id.class", {attrs}, ...children). Text is always set as text,
// never parsed as HTML, so API strings (error messages, ids) cannot inject markup.

/** @param {string} spec tag with optional #id and .class parts  @param {object|null} attrs */
export function h(spec, attrs, ...children) {
  const [head, ...classes] = spec.split(".");
  const [tag, id] = head.split("#");
  const el = document.createElement(tag || "div");
  if (id) el.id = id;
  if (classes.length) el.className = classes.join(" ");
  for (const [key, value] of Object.entries(attrs || {})) {
    if (value === undefined || value === null || value === false) continue;
    if (key.startsWith("on")) el.addEventListener(key.slice(2), value);
    else if (key === "dataset") Object.assign(el.dataset, value);
    else el.setAttribute(key, value === true ? "" : String(value));
  }
  append(el, children);
  return el;
}

function append(el, children) {
  for (const child of children.flat(Infinity)) {
    if (child === null || child === undefined || child === false) continue;
    el.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
}

/** Replace the content of `el`. */
export function fill(el, ...children) {
  el.replaceChildren();
  append(el, children);
  return el;
}

/** A definition list from [term, value] pairs. */
export function facts(pairs) {
  return h("dl.facts", null, pairs.map(([k, v]) => [h("dt", null, k), h("dd", null, v)]));
}

export function fmt(x, digits = 4) {
  if (x === null || x === undefined) return "–";
  if (typeof x !== "number") return String(x);
  if (!Number.isFinite(x)) return String(x);
  if (Number.isInteger(x)) return String(x);
  return Math.abs(x) >= 1e4 || (Math.abs(x) < 1e-3 && x !== 0) ? x.toExponential(2) : x.toFixed(digits);
}

export function when(seconds) {
  return seconds ? new Date(seconds * 1000).toLocaleString() : "–";
}

export function badge(text, kind = text) {
  return h(`span.badge.b-${kind}`, null, text);
}

/** Offer `blob` as a file download named `name`. */
export function download(blob, name) {
  const url = URL.createObjectURL(blob);
  const a = h("a", { href: url, download: name });
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
}

let fieldIds = 0;

/** A labelled input, or a <select> when attrs has `options` (a list of <option>s). */
export function field(label, attrs, hint) {
  const { options, ...rest } = attrs;
  const id = rest.id || `f-${rest.name}-${++fieldIds}`;
  const input = options ? h("select", { ...rest, id }, options) : h("input", { type: "text", ...rest, id });
  return h("div.field", null, h("label", { for: id }, label), input, hint ? h("small", null, hint) : null);
}

/** A checkbox with its label after it. */
export function checkbox(label, attrs) {
  const id = attrs.id || `f-${attrs.name}-${++fieldIds}`;
  return h("div.field.check", null, h("input", { type: "checkbox", ...attrs, id }), h("label", { for: id }, label));
}

/** Number fields of a form as numbers (empty fields left out). */
export function numbers(form, names) {
  const out = {};
  for (const name of names) {
    const v = form.elements[name].value.trim();
    if (v !== "") out[name] = Number(v);
  }
  return out;
}
