// The loss curve of a job, as inline SVG redrawn from the points received so far.
import { fmt, h } from "./dom.js";

const SVG = "http://www.w3.org/2000/svg";
const COLOURS = ["#1f6feb", "#d1242f", "#1a7f37", "#9a6700", "#8250df", "#bf3989"];
const W = 600, H = 220, PAD = { l: 56, r: 12, t: 12, b: 28 };

function svg(tag, attrs) {
  const el = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, String(v));
  return el;
}

/** A chart that grows: add({step, terms}) appends a point and redraws. */
export class LossChart {
  constructor(terms = ["total", "photo_depth", "homography", "plane"]) {
    this.terms = terms;
    this.points = [];
    this.root = svg("svg", { viewBox: `0 0 ${W} ${H}`, class: "chart", role: "img", "aria-label": "loss curve" });
    this.legend = h("ul.legend", null, terms.map((t, i) => {
      const swatch = h("span.swatch");
      swatch.style.background = COLOURS[i]; // CSSOM, not a style attribute: the CSP allows no inline styles
      return h("li", null, swatch, t);
    }));
    this.element = h("figure.lossfig", null, this.root, this.legend, h("figcaption", null, "loss by step (log scale)"));
    this.draw();
  }

  add(step, terms) {
    if (!terms || this.points.some((p) => p.step === step)) return;
    this.points.push({ step, terms });
    this.draw();
  }

  draw() {
    this.root.replaceChildren();
    const values = this.points.flatMap((p) => this.terms.map((t) => p.terms[t])).filter((v) => v > 0);
    const steps = this.points.map((p) => p.step);
    const [x0, x1] = [Math.min(0, ...steps), Math.max(1, ...steps)];
    const [y0, y1] = values.length ? [Math.log10(Math.min(...values)), Math.log10(Math.max(...values))] : [-3, 0];
    const span = Math.max(y1 - y0, 0.1);
    const X = (s) => PAD.l + ((s - x0) / (x1 - x0)) * (W - PAD.l - PAD.r);
    const Y = (v) => PAD.t + (1 - (Math.log10(v) - y0 + span * 0.05) / (span * 1.1)) * (H - PAD.t - PAD.b);
    this.root.append(svg("rect", { x: PAD.l, y: PAD.t, width: W - PAD.l - PAD.r, height: H - PAD.t - PAD.b, class: "plot" }));
    const text = (x, y, s, anchor) => {
      const el = svg("text", { x, y, "text-anchor": anchor, class: "axis" });
      el.textContent = s;
      this.root.append(el);
    };
    text(PAD.l - 4, PAD.t + 10, fmt(10 ** y1, 3), "end");
    text(PAD.l - 4, H - PAD.b, fmt(10 ** y0, 3), "end");
    text(PAD.l, H - 8, String(x0), "start");
    text(W - PAD.r, H - 8, `step ${x1}`, "end");
    if (!values.length) {
      text(W / 2, H / 2, "waiting for the first step…", "middle");
      return;
    }
    this.terms.forEach((t, i) => {
      const pts = this.points.filter((p) => p.terms[t] > 0).map((p) => `${X(p.step)},${Y(p.terms[t])}`);
      if (!pts.length) return;
      this.root.append(svg("polyline", { points: pts.join(" "), fill: "none", stroke: COLOURS[i], "stroke-width": 2 }));
      const [lx, ly] = pts[pts.length - 1].split(",");
      this.root.append(svg("circle", { cx: lx, cy: ly, r: 3, fill: COLOURS[i] }));
    });
  }
}
