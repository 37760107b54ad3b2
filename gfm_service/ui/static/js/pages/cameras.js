// Cameras: the fleet at a glance, and one camera in full (intrinsics, mounting, production
// version, stream buffer, last frame under its gamma, recent jobs). Admins register
// cameras and upload clips here.
import { get, blob, postForm, put, unlessForbidden } from "../api.js";
import { decodeMap } from "../npy.js";
import { SCALES, colourBar, paint } from "../colour.js";
import { checkbox, facts, field, fill, fmt, h, numbers } from "../dom.js";
import { cameraLink, heading, jobsTable, metres, versionLink } from "../views.js";

const show = (ctx, ...children) => !ctx.signal.aborted && fill(ctx.main, ...children);

export async function list(ctx) {
  const { data } = await get("/v1/cameras", { signal: ctx.signal });
  const rows = data.map((c) => h("tr", null,
    h("td", null, cameraLink(c.id)), h("td", null, `${c.intrinsics.width}×${c.intrinsics.height}`),
    h("td", null, fmt(c.intrinsics.fx, 1)), h("td", null, metres(c.camera_height)),
    h("td", null, versionLink(c.production_version)),
    h("td", null, c.online.every ? `every ${c.online.effective_every} frames` : "off")));
  show(ctx, heading("Cameras"),
    data.length ? h("div.scroll", null, h("table", null,
      h("thead", null, h("tr", null, ["camera", "size", "fx (px)", "height", "production", "online"].map((t) => h("th", { scope: "col" }, t)))),
      h("tbody", null, rows)))
      : h("p.empty", null, "No cameras registered yet."),
    ctx.isAdmin ? registerForm(ctx) : null);
}

function registerForm(ctx) {
  const num = (label, name, extra = {}) => field(label, { name, type: "number", step: "any", required: true, ...extra });
  const form = h("form.card", { "aria-labelledby": "register-title" },
    h("h2#register-title", null, "Register a camera"),
    h("div.grid", null,
      field("Camera id", { name: "id", required: true, pattern: "[A-Za-z0-9][A-Za-z0-9_.\\-]{0,63}" }),
      num("Image width (px)", "width", { step: 1, min: 1 }), num("Image height (px)", "height", { step: 1, min: 1 }),
      num("fx (px)", "fx"), num("fy (px)", "fy"), num("cx (px)", "cx"), num("cy (px)", "cy"),
      num("Camera height (m)", "camera_height", { min: 0.05 }),
      field("Pitch (deg, > 0 looks down)", { name: "pitch_deg", type: "number", step: "any" }),
      field("Roll (deg)", { name: "roll_deg", type: "number", step: "any" })),
    h("button.primary", { type: "submit" }, "Register camera"));
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    const n = numbers(form, ["width", "height", "fx", "fy", "cx", "cy", "camera_height", "pitch_deg", "roll_deg"]);
    const body = {
      intrinsics: { fx: n.fx, fy: n.fy, cx: n.cx, cy: n.cy, width: n.width, height: n.height },
      camera_height: n.camera_height,
      mounting: { pitch_deg: n.pitch_deg ?? null, roll_deg: n.roll_deg ?? null },
    };
    const id = form.elements.id.value.trim();
    try {
      await put(`/v1/cameras/${encodeURIComponent(id)}`, body);
      location.hash = `#/cameras/${encodeURIComponent(id)}`;
    } catch (err) {
      ctx.showError(err);
    }
  });
  return form;
}

export async function detail(ctx, id) {
  const path = `/v1/cameras/${encodeURIComponent(id)}`;
  // raw frames and jobs need the read scope (or, for frames, this camera's own token)
  const [cam, frames, jobs] = await Promise.all([get(path, { signal: ctx.signal }),
    unlessForbidden(get(`${path}/frames`, { signal: ctx.signal })),
    unlessForbidden(get(`/v1/adaptations?camera_id=${encodeURIComponent(id)}`, { signal: ctx.signal }))]);
  const hidden = h("p.empty", null, "This token may not read them (the read scope).");
  const k = cam.intrinsics;
  const m = cam.mounting;
  const mounting = m.normal ? `normal [${m.normal.map((v) => fmt(v, 3)).join(", ")}]`
    : `pitch ${(m.pitch_deg ?? 0).toFixed(2)}°, roll ${(m.roll_deg ?? 0).toFixed(2)}°`;
  const picture = h("div.frame", null, !frames ? hidden.cloneNode(true)
    : frames.count ? h("p.loading", null, "Loading the last frame…") : h("p.empty", null, "No stream frames buffered."));
  show(ctx, heading(`Camera ${cam.id}`),
    h("div.cols", null,
      h("section.card", { "aria-labelledby": "cam-facts" }, h("h2#cam-facts", null, "Camera"), facts([
        ["Image", `${k.width} × ${k.height} px`],
        ["Intrinsics", `fx ${fmt(k.fx, 2)}, fy ${fmt(k.fy, 2)}, cx ${fmt(k.cx, 2)}, cy ${fmt(k.cy, 2)} px`],
        ["Camera height", metres(cam.camera_height)],
        ["Mounting", mounting],
        ["Road normal (reference)", `[${cam.normal_ref.map((v) => fmt(v, 3)).join(", ")}]`],
        ["Static mask", staticMask(cam.static_mask)],
        ["Production version", versionLink(cam.production_version) ],
        ["Online adaptation", cam.online.every ? `every ${cam.online.effective_every} frames` +
          (cam.online.backed_off ? ` (backed off after ${cam.online.consecutive_rejections} rejections)` : "") : "off"],
        ["Stream buffer", frames ? h("span", null, h("meter", { min: 0, max: frames.capacity, value: frames.count,
          "aria-label": "stream buffer fill" }), ` ${frames.count} / ${frames.capacity} frames`) : "–"],
      ])),
      h("section.card", { "aria-labelledby": "cam-frame" }, h("h2#cam-frame", null, "Last frame, gamma overlay"), picture)),
    h("section", { "aria-labelledby": "cam-jobs" }, h("h2#cam-jobs", null, "Recent jobs"), jobs ? jobsTable(jobs.data.slice(-10)) : hidden),
    ctx.isAdmin ? uploadForm(ctx, cam.id) : null);
  if (frames && frames.count) await lastFrame(ctx, cam.id, frames.data[frames.count - 1], picture);
}

// the polygons where the camera sees no scene (bonnet, logos): no pose, loss, gate or depth there
const staticMask = (polygons) => !polygons ? "none"
  : `${polygons.length} polygon${polygons.length > 1 ? "s" : ""} (no pose, loss, gate check or depth there)`;

async function lastFrame(ctx, cameraId, frame, into) {
  const image = await blob(`/v1/cameras/${encodeURIComponent(cameraId)}/frames/${frame.id}/image`, { signal: ctx.signal });
  const form = new FormData();
  form.append("image", image, "frame");
  form.append("camera_id", cameraId);
  form.append("outputs", "gamma");
  const [bitmap, out] = await Promise.all([createImageBitmap(image), postForm("/v1/infer", form)]);
  const canvas = paint(h("canvas.map", { role: "img", "aria-label": `frame ${frame.id} with its gamma` }),
    decodeMap(out.maps.gamma), SCALES.gamma, { under: bitmap, alpha: 0.55 });
  fill(into, canvas, colourBar(SCALES.gamma),
    h("p.note", null, `frame ${frame.id}, model v${out.model_version}, road normal [${out.normal.map((v) => fmt(v, 3)).join(", ")}]`));
}

function uploadForm(ctx, cameraId) {
  const form = h("form.card", { "aria-labelledby": "upload-title" },
    h("h2#upload-title", null, "Upload a clip"),
    h("div.grid", null,
      field("Clip (zip/tar of images, optional poses.json; or mp4/avi)", { name: "file", type: "file", required: true }),
      field("Steps", { name: "steps", type: "number", min: 1, step: 1 }, "empty: the server's default"),
      checkbox("Adapt on this clip", { name: "adapt", checked: true }),
      checkbox("Promote if the gate accepts", { name: "promote" })),
    h("button.primary", { type: "submit" }, "Upload"));
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    const data = new FormData();
    data.append("camera_id", cameraId);
    data.append("file", form.elements.file.files[0]);
    data.append("adapt", form.elements.adapt.checked);
    data.append("promote", form.elements.promote.checked);
    if (form.elements.steps.value) data.append("steps", form.elements.steps.value);
    try {
      const out = await postForm("/v1/clips", data);
      location.hash = out.job_id ? `#/jobs/${out.job_id}` : `#/cameras/${encodeURIComponent(cameraId)}`;
    } catch (err) {
      ctx.showError(err);
    }
  });
  return form;
}
