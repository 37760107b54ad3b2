// Jobs: every adaptation job, and one job live over its server-sent events (step, loss
// terms, a loss curve that grows, ETA), with cancel and retry for admins.
import { events, get, post } from "../api.js";
import { LossChart } from "../chart.js";
import { badge, facts, fill, fmt, h, when } from "../dom.js";
import { actionButton, cameraLink, heading, jobsTable, versionLink } from "../views.js";

const TERMINAL = new Set(["succeeded", "rejected", "failed", "cancelled", "interrupted"]);
const RETRYABLE = new Set(["failed", "cancelled", "interrupted"]);

export async function list(ctx) {
  const { data } = await get("/v1/adaptations", { signal: ctx.signal });
  if (!ctx.signal.aborted) fill(ctx.main, heading("Jobs"), jobsTable(data));
}

function eta(seconds) {
  if (seconds === null || seconds === undefined) return "–";
  return seconds < 90 ? `${Math.round(seconds)} s` : `${Math.round(seconds / 60)} min`;
}

export async function detail(ctx, id) {
  let job = await get(`/v1/adaptations/${id}`, { signal: ctx.signal });
  const chart = new LossChart();
  chart.add(job.step, job.terms);
  const live = h("div", { "aria-live": "polite" });
  const outcome = h("div");
  const actions = h("div.actions");

  const update = () => {
    fill(live, facts([
      ["State", h("span#job-state", { dataset: { state: job.state } }, badge(job.state))],
      ["Step", h("span", null, h("progress", { max: job.total, value: job.step, "aria-label": "steps done" }), ` ${job.step} / ${job.total}`)],
      ["ETA", TERMINAL.has(job.state) ? "–" : eta(job.eta_s)],
      ["Version", versionLink(job.version_id)],
      ["Finished", when(job.finished)],
    ]), termsTable(job.terms));
    fill(outcome, job.error ? h("p.error-text", null, job.error) : null,
      job.gate && job.gate.checks ? h("p", null, job.gate.passed ? "The gate accepted the candidate: " : "The gate rejected the candidate: ",
        versionLink(job.version_id), job.version_id ? " (gate table and pictures on the version page)" : "") : null);
    fill(actions, ...(ctx.isAdmin ? adminActions(ctx, job) : []));
  };

  fill(ctx.main, heading(`Job ${job.id}`),
    h("div.cols", null,
      h("section.card", { "aria-labelledby": "job-facts" }, h("h2#job-facts", null, "Progress"), live, outcome, actions),
      h("section.card", { "aria-labelledby": "job-spec" }, h("h2#job-spec", null, "Spec"), facts([
        ["Camera", cameraLink(job.camera_id)],
        ["Source", job.spec.source === "clips" ? `clips ${job.spec.clip_ids.join(", ")}` : "stream"],
        ["Parent version", versionLink(job.spec.base_version)],
        ["Poses", job.spec.pose_mode], ["Learning rate", fmt(job.spec.learning_rate)], ["Seed", job.spec.seed],
        ["Promote if accepted", job.spec.promote ? "yes" : "no"], ["Retry of", job.retry_of ? h("a", { href: `#/jobs/${job.retry_of}` }, `job ${job.retry_of}`) : "–"],
        ["Created", when(job.created)],
      ]))),
    h("section.card", { "aria-labelledby": "job-curve" }, h("h2#job-curve", null, "Loss curve"), chart.element));
  update();
  if (TERMINAL.has(job.state)) return;
  await events(`/v1/adaptations/${id}/events`, (kind, ev) => {
    Object.assign(job, ev);
    chart.add(ev.step, ev.terms);
    update();
  }, ctx.signal);
  if (!ctx.signal.aborted) {
    job = await get(`/v1/adaptations/${id}`, { signal: ctx.signal });
    update();
  }
}

function termsTable(terms) {
  if (!terms) return h("p.empty", null, "No loss terms yet.");
  return h("table.terms", null, h("caption", null, "Loss terms at the last reported step"),
    h("tbody", null, Object.entries(terms).map(([k, v]) => h("tr", null, h("th", { scope: "row" }, k), h("td", null, fmt(v))))));
}

function adminActions(ctx, job) {
  const out = [];
  if (!TERMINAL.has(job.state)) {
    out.push(actionButton(ctx, "Cancel job", async () => {
      if (!(await ctx.confirm(`Cancel job ${job.id}?`, "The job stops before its next step; no version is made.", "Cancel job"))) return false;
      await post(`/v1/adaptations/${job.id}/cancel`);
    }, { kind: "danger" }));
  }
  if (RETRYABLE.has(job.state)) {
    out.push(actionButton(ctx, "Retry job", async () => {
      const again = await post(`/v1/adaptations/${job.id}/retry`);
      location.hash = `#/jobs/${again.id}`;
    }));
  }
  return out;
}
