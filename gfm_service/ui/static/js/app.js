// The console's shell: who is signed in, hash routing to the pages, API errors shown as
// the API words them, a confirmation dialog. Pages get a context and render into <main>.
import { ApiError, get, token } from "./api.js";
import { fill, h } from "./dom.js";
import * as cameras from "./pages/cameras.js";
import * as jobs from "./pages/jobs.js";
import * as storage from "./pages/storage.js";
import * as versions from "./pages/versions.js";
import * as tryit from "./pages/tryit.js";

const ROUTES = [
  [/^#\/cameras\/([^/]+)$/, cameras.detail, "cameras"],
  [/^#\/cameras$/, cameras.list, "cameras"],
  [/^#\/jobs\/(\d+)$/, jobs.detail, "jobs"],
  [/^#\/jobs$/, jobs.list, "jobs"],
  [/^#\/versions\/(\d+)$/, versions.detail, "versions"],
  [/^#\/versions$/, versions.list, "versions"],
  [/^#\/try$/, tryit.page, "try"],
  [/^#\/storage$/, storage.page, "storage"],
];

const main = document.getElementById("main");
const errors = document.getElementById("errors");
let who = null; // {scope, auth_enabled} once signed in
let current = null; // AbortController of the page on screen

/** Show an error: an ApiError as "code: message" exactly as the API sent them. */
export function showError(err) {
  if (err && err.name === "AbortError") return;
  const text = err instanceof ApiError ? err.message : String(err && err.message ? err.message : err);
  const code = err instanceof ApiError ? err.code : "console_error";
  errors.append(h("div.error", { dataset: { code } },
    h("strong", null, err instanceof ApiError && err.status ? `${err.status} ${code}` : code), " ", h("span.msg", null, text),
    h("button.close", { type: "button", "aria-label": "Dismiss error", onclick: (e) => e.target.closest(".error").remove() }, "×")));
}

/** Ask before an admin action; resolves true when confirmed. */
function confirmAction(title, text, okLabel = "Confirm") {
  const dialog = document.getElementById("confirm");
  document.getElementById("confirm-title").textContent = title;
  document.getElementById("confirm-text").textContent = text;
  document.getElementById("confirm-ok").textContent = okLabel;
  return new Promise((resolve) => {
    dialog.addEventListener("close", () => resolve(dialog.returnValue === "ok"), { once: true });
    dialog.returnValue = "cancel";
    dialog.showModal();
  });
}

function renderWho() {
  const el = document.getElementById("who");
  if (!who) return fill(el);
  const label = who.auth_enabled ? `${who.scope} token` : "no auth (admin)";
  fill(el, h("span.badge.b-scope", { "data-scope": who.scope }, label),
    who.auth_enabled ? h("button", { type: "button", onclick: signOut }, "Sign out") : null);
}

function signOut() {
  token.clear();
  who = null;
  renderWho();
  route();
}

function loginView() {
  const input = h("input#token", { type: "password", name: "token", autocomplete: "off", required: true, spellcheck: "false" });
  const form = h("form.card.login", {
    onsubmit: async (e) => {
      e.preventDefault();
      fill(errors);
      token.set(input.value.trim());
      try {
        who = await get("/v1/whoami");
        renderWho();
        if (!location.hash || location.hash === "#/login") location.hash = "#/cameras";
        else route();
      } catch (err) {
        token.clear();
        showError(err);
        input.focus();
      }
    },
  },
  h("h1", null, "Sign in"),
  h("p", null, "The token is kept for this browser tab only (sessionStorage) and sent as a bearer token. " +
    "Read tokens see every page read-only, infer and camera tokens the cameras and accepted versions; admin tokens may also write."),
  h("label", { for: "token" }, "API token"), input,
  h("button.primary", { type: "submit" }, "Sign in"));
  fill(main, form);
  input.focus();
}

async function route() {
  if (current) current.abort();
  current = new AbortController();
  if (!who) {
    try {
      who = await get("/v1/whoami"); // works without a token when auth is off
      renderWho();
    } catch (err) {
      if (!(err instanceof ApiError && err.status === 401)) showError(err);
      return loginView();
    }
  }
  const hash = location.hash || "#/cameras";
  const match = ROUTES.map(([re, page, nav]) => [re.exec(hash), page, nav]).find(([m]) => m);
  if (!match) {
    location.hash = "#/cameras";
    return;
  }
  const [m, page, nav] = match;
  for (const a of document.querySelectorAll("nav a")) {
    if (a.dataset.page === nav) a.setAttribute("aria-current", "page");
    else a.removeAttribute("aria-current");
  }
  const ctx = { main, signal: current.signal, isAdmin: who.scope === "admin", showError, confirm: confirmAction,
    refresh: route };
  fill(main, h("p.loading", null, "Loading…"));
  try {
    await page(ctx, ...m.slice(1).map(decodeURIComponent));
  } catch (err) {
    showError(err);
  }
}

window.addEventListener("hashchange", () => {
  fill(errors);
  route();
});
route();
