// Try it: one image through the API (POST /v1/infer) with a registered camera or typed
// intrinsics; gamma, depth and height drawn with colour bars, the road normal, downloads.
import { get, postForm } from "../api.js";
import { decodeMap } from "../npy.js";
import { SCALES, colourBar, paint } from "../colour.js";
import { download, facts, field, fill, fmt, h } from "../dom.js";
import { heading, versionLink } from "../views.js";

const MAPS = ["gamma", "depth", "height"];
const INLINE = "";

export async function page(ctx) {
  const { data: cameras } = await get("/v1/cameras", { signal: ctx.signal });
  const file = h("input#try-file", { type: "file", name: "image", accept: "image/png,image/jpeg", required: true });
  const size = h("p.note", null, "PNG or JPEG.");
  const drop = h("div.drop", { tabindex: "-1" }, h("label", { for: "try-file" }, "Drop an image here, or choose a file"), file, size);
  const inline = h("fieldset.grid", null, h("legend", null, "Intrinsics (pixels of this image)"),
    ["fx", "fy", "cx", "cy"].map((n) => field(`${n} (px)`, { name: n, type: "number", step: "any" })),
    field("Camera height (m)", { name: "camera_height", type: "number", step: "any", min: 0.05 }));
  const camera = field("Camera", { name: "camera_id", options: [
    h("option", { value: INLINE }, "Type intrinsics…"),
    ...cameras.map((c) => h("option", { value: c.id }, `${c.id} (${c.intrinsics.width}×${c.intrinsics.height})`)),
  ] });
  const result = h("div.result", { "aria-live": "polite" });
  const form = h("form.card", null, h("div.cols", null, drop, h("div", null, camera, inline)),
    h("button.primary", { type: "submit" }, "Run"));
  const select = camera.querySelector("select");
  const syncInline = () => { inline.hidden = select.value !== INLINE; };
  select.addEventListener("change", syncInline);
  if (cameras.length) select.value = cameras[0].id;
  syncInline();

  let dims = null;
  const chosen = async (f) => {
    const bitmap = await createImageBitmap(f);
    dims = [bitmap.width, bitmap.height];
    size.textContent = `${f.name}: ${dims[0]}×${dims[1]} px`;
  };
  file.addEventListener("change", () => file.files[0] && chosen(file.files[0]).catch(ctx.showError));
  drop.addEventListener("dragover", (e) => { e.preventDefault(); drop.classList.add("over"); });
  drop.addEventListener("dragleave", () => drop.classList.remove("over"));
  drop.addEventListener("drop", (e) => {
    e.preventDefault();
    drop.classList.remove("over");
    file.files = e.dataTransfer.files;
    file.dispatchEvent(new Event("change"));
  });
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    const body = new FormData();
    body.append("image", file.files[0]);
    if (select.value !== INLINE) body.append("camera_id", select.value);
    else {
      for (const n of ["fx", "fy", "cx", "cy", "camera_height"]) body.append(n, form.elements[n].value);
      if (dims) { body.append("width", dims[0]); body.append("height", dims[1]); }
    }
    fill(result, h("p.loading", null, "Running…"));
    try {
      show(result, await postForm("/v1/infer", body));
    } catch (err) {
      fill(result);
      ctx.showError(err);
    }
  });
  fill(ctx.main, heading("Try it"), form, result);
}

function show(into, out) {
  const maps = Object.fromEntries([...MAPS, "valid"].map((n) => [n, decodeMap(out.maps[n])]));
  fill(into, h("section.card", { "aria-labelledby": "try-out" }, h("h2#try-out", null, "Result"),
    facts([
      ["Model version", versionLink(out.model_version)],
      ["Road normal", h("span#try-normal", null, `[${out.normal.map((v) => fmt(v, 4)).join(", ")}]`)],
      ["Camera height", `${fmt(out.camera_height, 3)} m`],
      ["Output size", `${out.width} × ${out.height} px`],
      ["Time", `${fmt(out.timings.total_ms, 1)} ms`],
    ]),
    h("div.maps", null, MAPS.map((name) => {
      const canvas = paint(h("canvas.map", { role: "img", "aria-label": `${name} map` }), maps[name], SCALES[name],
        { valid: name === "gamma" ? null : maps.valid });
      return h("figure", null, h("figcaption", null, name), canvas, colourBar(SCALES[name]),
        h("div.actions", null,
          h("button", { type: "button", onclick: () => download(new Blob([maps[name].bytes]), `${name}.npy`) }, `${name}.npy`),
          h("button", { type: "button", onclick: () => canvas.toBlob((b) => download(b, `${name}.png`)) }, `${name}.png`)));
    })),
    h("div.actions", null, h("button", { type: "button", onclick: () => download(new Blob([maps.valid.bytes]), "valid.npy") }, "valid.npy"))));
}
