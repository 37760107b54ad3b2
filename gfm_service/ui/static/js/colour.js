// Colour scales of the console's maps, one definition for every page: gamma and height
// on a diverging scale centred on the road (0), depth on a log scale, near = bright. The
// ranges are fixed (those of `gfm predict`'s PNGs), so two pictures side by side, or two
// versions, are coloured alike.
import { h } from "./dom.js";

const RDBU_R = ["#053061", "#2166ac", "#4393c3", "#92c5de", "#d1e5f0", "#f7f7f7",
                "#fddbc7", "#f4a582", "#d6604d", "#b2182b", "#67001f"];
const MAGMA_R = ["#fcfdbf", "#fec287", "#fb8761", "#e55064", "#b5367a", "#812581",
                 "#4f127b", "#1c1044", "#000004"];
const INVALID = [128, 128, 128];

export const SCALES = {
  gamma: { name: "gamma", lo: -0.05, hi: 0.05, stops: RDBU_R, unit: "", note: "0 = road, red above, blue below" },
  depth: { name: "depth", lo: 1, hi: 80, log: true, stops: MAGMA_R, unit: "m", note: "log scale, near = bright" },
  height: { name: "height", lo: -0.2, hi: 0.2, stops: RDBU_R, unit: "m", note: "above the road > 0" },
};

const rgb = (hex) => [1, 3, 5].map((i) => parseInt(hex.slice(i, i + 2), 16));
const lut = new Map();

/** 256 RGB entries interpolated through a scale's stops. */
function table(scale) {
  if (!lut.has(scale)) {
    const stops = scale.stops.map(rgb);
    const out = new Uint8ClampedArray(256 * 3);
    for (let i = 0; i < 256; i++) {
      const x = (i / 255) * (stops.length - 1);
      const k = Math.min(Math.floor(x), stops.length - 2);
      const f = x - k;
      for (let c = 0; c < 3; c++) out[i * 3 + c] = stops[k][c] * (1 - f) + stops[k + 1][c] * f;
    }
    lut.set(scale, out);
  }
  return lut.get(scale);
}

/** Position in [0, 1] of value v on the scale (clipped). */
function position(scale, v) {
  const [lo, hi, x] = scale.log ? [Math.log(scale.lo), Math.log(scale.hi), Math.log(v)] : [scale.lo, scale.hi, v];
  return Math.min(1, Math.max(0, (x - lo) / (hi - lo)));
}

/**
 * Paint a decoded map onto `canvas` (resized to the map). `valid` (optional decoded bool
 * map) greys out invalid pixels. With `under` (an image drawn first) the map is blended
 * over it with `alpha`.
 */
export function paint(canvas, map, scale, { valid, under, alpha = 1 } = {}) {
  canvas.width = map.width;
  canvas.height = map.height;
  const ctx = canvas.getContext("2d");
  let base = null;
  if (under) {
    ctx.drawImage(under, 0, 0, map.width, map.height);
    base = ctx.getImageData(0, 0, map.width, map.height).data;
  }
  const img = ctx.createImageData(map.width, map.height);
  const colours = table(scale);
  for (let i = 0; i < map.data.length; i++) {
    const v = map.data[i];
    const ok = Number.isFinite(v) && (!valid || valid.data[i]) && !(scale.log && v <= 0);
    const col = ok ? colours.subarray(Math.round(position(scale, v) * 255) * 3) : INVALID;
    for (let c = 0; c < 3; c++) {
      img.data[i * 4 + c] = base ? base[i * 4 + c] * (1 - alpha) + col[c] * alpha : col[c];
    }
    img.data[i * 4 + 3] = 255;
  }
  ctx.putImageData(img, 0, 0);
  return canvas;
}

/** A labelled colour bar for `scale`, drawn on a canvas. */
export function colourBar(scale) {
  const canvas = h("canvas.bar", { width: 256, height: 12, "aria-hidden": "true" });
  const ctx = canvas.getContext("2d");
  const colours = table(scale);
  for (let x = 0; x < 256; x++) {
    ctx.fillStyle = `rgb(${colours[x * 3]},${colours[x * 3 + 1]},${colours[x * 3 + 2]})`;
    ctx.fillRect(x, 0, 1, 12);
  }
  const mid = scale.log ? Math.sqrt(scale.lo * scale.hi) : (scale.lo + scale.hi) / 2;
  const unit = scale.unit ? ` ${scale.unit}` : "";
  const label = (v) => `${+v.toPrecision(2)}${unit}`;
  return h("figure.colourbar", { "aria-label": `${scale.name} colour scale from ${label(scale.lo)} to ${label(scale.hi)}` },
    canvas,
    h("div.ticks", null, h("span", null, label(scale.lo)), h("span", null, label(mid)), h("span", null, label(scale.hi))),
    h("figcaption", null, `${scale.name}: ${scale.note}`));
}
