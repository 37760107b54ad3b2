// Versions: the lineage as a tree (base -> adapted -> adapted), and one version in full:
// the gate report as a table, held-out frames through parent and candidate side by side,
// weights download, and (admins) promote / roll back with a confirmation.
import { ApiError, blob, get, put } from "../api.js";
import { decodeMap } from "../npy.js";
import { SCALES, colourBar, paint } from "../colour.js";
import { badge, download, facts, fill, fmt, h, when } from "../dom.js";
import { actionButton, cameraLink, heading, jobLink, versionLink } from "../views.js";

const MAPS = ["gamma", "depth", "height"];

async function productionByVersion(signal) {
  const { data } = await get("/v1/cameras", { signal });
  const out = new Map();
  for (const c of data) if (c.production_version) out.set(c.production_version, [...(out.get(c.production_version) || []), c.id]);
  return out;
}

export async function list(ctx) {
  const [{ data }, production] = await Promise.all([get("/v1/models", { signal: ctx.signal }), productionByVersion(ctx.signal)]);
  const ids = new Set(data.map((v) => v.id));
  const children = new Map();
  for (const v of data) {
    const parent = ids.has(v.parent_id) ? v.parent_id : null;
    children.set(parent, [...(children.get(parent) || []), v]);
  }
  const branch = (parent) => h("ul", { role: parent === null ? "tree" : "group", "aria-label": parent === null ? "version lineage" : null },
    (children.get(parent) || []).map((v) => h("li", { role: "treeitem", "aria-expanded": children.has(v.id) ? "true" : null },
      h("span.node", null, versionLink(v.id), " ", badge(v.status), " ", h("span.muted", null, v.source),
        v.camera_id ? [" · ", cameraLink(v.camera_id)] : null,
        (production.get(v.id) || []).map((c) => h("span.badge.b-production", null, `production: ${c}`))),
      children.has(v.id) ? branch(v.id) : null)));
  if (!ctx.signal.aborted) fill(ctx.main, heading("Versions"), h("section.card.tree", null, branch(null)));
}

export async function detail(ctx, id) {
  const v = await get(`/v1/models/${id}`, { signal: ctx.signal });
  const camera = v.camera_id ? await get(`/v1/cameras/${encodeURIComponent(v.camera_id)}`, { signal: ctx.signal }) : null;
  const pictures = h("div.pictures", null, v.source === "adaptation" ? h("p.loading", null, "Rendering held-out frames…")
    : h("p.empty", null, "Only adapted versions have held-out frames."));
  const weights = actionButton(ctx, "Download weights", async () =>
    download(await blob(`/v1/models/${v.id}/weights`), `gfm-v${v.id}.safetensors`));
  if (ctx.signal.aborted) return;
  fill(ctx.main, heading(`Version ${v.id}`, badge(v.status)),
    h("div", null,
      h("section.card", { "aria-labelledby": "v-facts" }, h("h2#v-facts", null, "Version"), facts([
        ["Source", v.source], ["Parent", versionLink(v.parent_id)], ["Camera", cameraLink(v.camera_id)],
        ["Job", v.job_id ? jobLink(v.job_id) : "–"],
        // the ids of the clips it was adapted on ("clip 2"), not a count
        ["Adapted on", v.clip_ids.length ? v.clip_ids.map((id) => `clip ${id}`).join(", ") : "–"],
        ["Poses", v.provenance.pose_mode || "–"], ["Steps applied", v.provenance.applied_steps ?? "–"],
        ["SHA-256", h("code.hash", null, v.sha256)], ["Size", `${(v.size / 1e6).toFixed(2)} MB`],
        ["Created", when(v.created)],
        ["Camera's production", camera ? versionLink(camera.production_version) : "–"],
      ]), h("div.actions", null, weights, ctx.isAdmin && camera ? productionActions(ctx, v, camera) : null))),
    h("section.card", { "aria-labelledby": "v-gate" }, h("h2#v-gate", null, "Gate report"), gateTable(v.gate)),
    h("section.card", { "aria-labelledby": "v-pics" }, h("h2#v-pics", null, "Held-out frames: parent and candidate"), pictures));
  if (v.source === "adaptation") await heldout(ctx, v, pictures);
}

function gateTable(gate) {
  if (!gate || !gate.checks) return h("p.empty", null, "No gate report (not an adapted version).");
  return h("div.scroll", null, h("table.gate", null,
    h("caption", null, gate.passed ? "Every check passed." : `Rejected: ${gate.reasons.join("; ")}`),
    h("thead", null, h("tr", null, ["check", "value", "threshold", "result", "detail"].map((c) => h("th", { scope: "col" }, c)))),
    h("tbody", null, gate.checks.map((c) => h("tr", { dataset: { check: c.name } },
      h("th", { scope: "row" }, c.name), h("td", null, fmt(c.value)), h("td", null, fmt(c.threshold)),
      h("td", null, c.passed ? badge("pass") : badge("fail")), h("td.wrap", null, c.detail))))));
}

function productionActions(ctx, v, camera) {
  const cam = encodeURIComponent(camera.id);
  const promote = actionButton(ctx, `Promote to ${camera.id}`, async () => {
    if (!(await ctx.confirm(`Promote v${v.id}?`, `Camera ${camera.id} will serve v${v.id} instead of v${camera.production_version ?? "(base)"}.`, "Promote"))) return false;
    await put(`/v1/cameras/${cam}/production`, { version: v.id });
  }, { kind: "primary", after: ctx.refresh });
  const rollback = actionButton(ctx, `Roll back ${camera.id}`, async () => {
    if (!(await ctx.confirm(`Roll back ${camera.id}?`, `Camera ${camera.id} goes back to the version it served before v${camera.production_version}.`, "Roll back"))) return false;
    await put(`/v1/cameras/${cam}/production`, { rollback: true });
  }, { kind: "danger", after: ctx.refresh });
  return [camera.production_version === v.id ? null : promote, camera.production_version ? rollback : null];
}

async function heldout(ctx, v, into) {
  let out;
  try {
    out = await get(`/v1/models/${v.id}/heldout`, { signal: ctx.signal });
  } catch (err) {
    if (!(err instanceof ApiError)) throw err;
    return fill(into, h("p.error-text", { dataset: { code: err.code } }, `${err.code}: ${err.message}`));
  }
  const image = (b64, label) => h("img.map", { src: `data:image/png;base64,${b64}`, alt: label });
  fill(into, h("p.note", null, `${out.frames.length} held-out frames of the job's clips (never trained on), at the model's ` +
    `${out.width}×${out.height}; parent v${out.parent_id} on the left, candidate v${out.version_id} on the right.`),
  out.frames.map((f) => h("figure.heldout", null,
    h("figcaption", null, `clip ${f.clip_id}, frame ${f.frame}`),
    h("div.compare", null,
      h("div.row", null, h("span.label", null, "input"), image(f.image_png_b64, `clip ${f.clip_id} frame ${f.frame}`), h("span")),
      h("div.row.head", null, h("span"), h("span", null, `parent v${out.parent_id}`), h("span", null, `candidate v${out.version_id}`)),
      MAPS.map((name) => [
        h("div.row", null, h("span.label", null, name),
          ...["parent", "candidate"].map((who) => paint(h("canvas.map", { role: "img", "aria-label": `${name} of ${who}` }),
            decodeMap(f[who][name]), SCALES[name], { valid: name === "gamma" ? null : decodeMap(f[who].valid) }))),
        h("div.row.barrow", null, h("span"), colourBar(SCALES[name])),
      ])))));
}
