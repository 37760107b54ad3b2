// Pieces several pages show: job and version rows, a page heading, an action button that
// reports API errors and re-renders.
import { badge, fmt, h, when } from "./dom.js";

export function heading(title, ...extra) {
  return h("div.heading", null, h("h1", null, title), ...extra);
}

export const jobLink = (id) => h("a", { href: `#/jobs/${id}` }, `job ${id}`);
export const versionLink = (id) => (id ? h("a", { href: `#/versions/${id}` }, `v${id}`) : "–");
export const cameraLink = (id) => (id ? h("a", { href: `#/cameras/${encodeURIComponent(id)}` }, id) : "–");

/** A table of jobs, newest first. */
export function jobsTable(jobs) {
  if (!jobs.length) return h("p.empty", null, "No adaptation jobs yet.");
  const rows = [...jobs].sort((a, b) => b.id - a.id).map((j) => h("tr", null,
    h("td", null, jobLink(j.id)), h("td", null, cameraLink(j.camera_id)), h("td", null, badge(j.state)),
    h("td", null, `${j.step} / ${j.total}`), h("td", null, versionLink(j.version_id)),
    h("td.wrap", null, j.error || (j.gate ? (j.gate.passed ? "gate passed" : "gate failed") : "")),
    h("td", null, when(j.created))));
  return h("div.scroll", null, h("table", null,
    h("thead", null, h("tr", null, ["job", "camera", "state", "step", "version", "outcome", "created"].map((c) => h("th", { scope: "col" }, c)))),
    h("tbody", null, rows)));
}

/** A button running `action` (async); API errors shown, then `after` (e.g. re-render). */
export function actionButton(ctx, label, action, { kind = "", after } = {}) {
  const button = h(`button${kind ? "." + kind : ""}`, { type: "button" }, label);
  button.addEventListener("click", async () => {
    button.disabled = true;
    try {
      const done = await action();
      if (done !== false && after) await after();
    } catch (err) {
      ctx.showError(err);
    } finally {
      button.disabled = false;
    }
  });
  return button;
}

export const metres = (v) => `${fmt(v, 3)} m`;
