// Storage (admins): what the data takes per kind and per camera, what awaits the sweep, the
// retention policy in force, and a sweep now with a confirmation.
import { get, post } from "../api.js";
import { facts, fill, fmt, h } from "../dom.js";
import { actionButton, cameraLink, heading } from "../views.js";

const KINDS = [["frames", "Buffered frames"], ["clips", "Clips"], ["versions", "Versions"]];

function bytes(n) {
  const units = ["B", "KB", "MB", "GB", "TB"];
  let i = 0;
  for (; n >= 1000 && i < units.length - 1; i++) n /= 1000;
  return `${i ? n.toFixed(n < 10 ? 2 : 1) : n} ${units[i]}`;
}

/** `part` of `whole` as a <meter> (no inline styles: the console's CSP forbids them). */
function bar(part, whole, label) {
  const pct = whole ? (100 * part) / whole : 0;
  return h("meter.share", { min: 0, max: 100, value: pct.toFixed(2), "aria-label": `${label}: ${pct.toFixed(1)} %`,
    title: `${pct.toFixed(1)} %` });
}

function kindsTable(use) {
  const total = use.total.bytes;
  return h("table", null,
    h("thead", null, h("tr", null, ["kind", "rows", "blobs", "bytes", "share"].map((c) => h("th", { scope: "col" }, c)))),
    h("tbody", null,
      KINDS.map(([key, label]) => h("tr", { dataset: { kind: key } }, h("th", { scope: "row" }, label),
        h("td", null, use[key].rows), h("td", null, use[key].blobs), h("td", null, bytes(use[key].bytes)),
        h("td", null, bar(use[key].bytes, total, label)))),
      h("tr", { dataset: { kind: "unreferenced" } }, h("th", { scope: "row" }, "Awaiting the sweep"), h("td", null, "–"),
        h("td", null, use.unreferenced.blobs), h("td", null, bytes(use.unreferenced.bytes)),
        h("td", null, bar(use.unreferenced.bytes, total, "awaiting the sweep")))));
}

function camerasTable(use) {
  const total = use.total.bytes;
  const rows = [...use.cameras].sort((a, b) => b.total.bytes - a.total.bytes).map((c) => h("tr", null,
    h("th", { scope: "row" }, c.camera_id ? cameraLink(c.camera_id) : h("span.muted", null, "base, imports")),
    KINDS.map(([key]) => h("td", null, `${c[key].rows} · ${bytes(c[key].bytes)}`)),
    h("td", null, bytes(c.total.bytes)), h("td", null, bar(c.total.bytes, total, c.camera_id || "base"))));
  return h("div.scroll", null, h("table#storage-cameras", null,
    h("thead", null, h("tr", null, ["camera", "frames", "clips", "versions", "bytes", "share"].map((c) => h("th", { scope: "col" }, c)))),
    h("tbody", null, rows)));
}

function days(d) {
  return d === null ? "kept forever" : `${fmt(d, 1)} days`;
}

export async function page(ctx) {
  const use = await get("/v1/storage", { signal: ctx.signal });
  const r = use.retention;
  const sweep = actionButton(ctx, "Sweep now", async () => {
    const ok = await ctx.confirm("Sweep now?", "Apply the retention policy and delete blobs unused for the grace " +
      `period (${fmt(r.blob_grace_s, 0)} s). Nothing a production pointer or its history needs is deleted.`, "Sweep");
    if (!ok) return false;
    await post("/v1/storage/sweep");
    return true;
  }, { after: ctx.refresh });
  if (ctx.signal.aborted) return;
  fill(ctx.main, heading("Storage", h("span.muted", null, `${bytes(use.total.bytes)} in ${use.total.blobs} blobs`)),
    h("div", null,
      h("section.card", { "aria-labelledby": "s-kinds" }, h("h2#s-kinds", null, "By kind"), kindsTable(use),
        use.unsized_blobs ? h("p.muted", null, `${use.unsized_blobs} blobs stored before sizes were recorded are counted ` +
          "but not in bytes until the next sweep.") : null),
      h("section.card", { "aria-labelledby": "s-policy" }, h("h2#s-policy", null, "Retention"), facts([
        ["Unpromoted versions kept per camera", r.candidates ?? "all"],
        ["Rejected versions", days(r.rejected_days)], ["Clips", days(r.clips_days)],
        ["Blob grace period", `${fmt(r.blob_grace_s, 0)} s`],
        ["Sweep interval", r.sweep_interval_s ? `${fmt(r.sweep_interval_s, 0)} s` : "off"],
      ]), h("div.actions", null, ctx.isAdmin ? sweep : null))),
    h("section.card", { "aria-labelledby": "s-cameras" }, h("h2#s-cameras", null, "By camera"), camerasTable(use)));
}
