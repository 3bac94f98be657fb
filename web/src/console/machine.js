/**
 * The machine's confusion matrix for an identification protocol, beside the subject's
 * (issue 9: "the report can show machine and human confusion matrices side by side").
 *
 * Source: the identification events the server stored with each trial (GET
 * /api/sessions/{id}/events?kind=info, `name: "identification"`, `data` = the telemetry frame,
 * docs/interfaces.md). The first one of a trial is the machine's answer to its stimulus.
 *
 * The identifier names a catalogue material; the protocol's answers may be anything ("metal",
 * "wood", "copper"...). The machine's material becomes an answer label by, in order:
 *   1. the protocol's own items: a label whose stimuli are that material;
 *   2. its group (drivers/sim/materials.py, from GET /api/sim/materials or the event's `group`):
 *      the one label whose stimuli all share that group, when exactly one does;
 *   3. otherwise "other" ("unknown" stays "unknown"; a trial with no event is "no decision").
 * Rows: the presented answer (trial.correct_answer); columns: the machine's label. Scored trials
 * only (not practice, state complete), as the server scores the subject's.
 */
export const NO_DECISION = "no decision";

function materialOf(trial) {
  const first = trial?.stimulus?.intervals?.[0];
  return first?.material ?? null;
}

/**
 * @param {any[]} trials GET /api/sessions/{id}/trials items
 * @param {any[]} events GET /api/sessions/{id}/events?kind=info
 * @param {(material: string) => string | undefined} groupOf the catalogue's group of a material
 * @param {string[]} [baseLabels] the subject matrix's labels, to keep the same order
 */
export function machineConfusion(trials, events, groupOf, baseLabels = []) {
  const scored = trials.filter((t) => !t.practice && t.state === "complete" && t.correct_answer != null);
  const byMaterial = new Map();
  const byGroup = new Map();
  for (const t of scored) {
    const m = materialOf(t);
    if (!m) continue;
    if (!byMaterial.has(m)) byMaterial.set(m, new Set());
    byMaterial.get(m).add(String(t.correct_answer));
    const g = groupOf(m);
    if (g) {
      if (!byGroup.has(g)) byGroup.set(g, new Set());
      byGroup.get(g).add(String(t.correct_answer));
    }
  }
  const first = new Map();
  for (const e of events) {
    if (e.name !== "identification" || e.trial_id == null || first.has(e.trial_id)) continue;
    first.set(e.trial_id, e.data || {});
  }
  const labelOf = (ev) => {
    if (!ev) return NO_DECISION;
    const best = ev.best;
    if (!best || best === "unknown") return "unknown";
    const own = byMaterial.get(best);
    if (own && own.size === 1) return [...own][0];
    const grouped = byGroup.get(ev.group ?? groupOf(best));
    if (grouped && grouped.size === 1) return [...grouped][0];
    return "other";
  };
  const pairs = scored.map((t) => [String(t.correct_answer), labelOf(first.get(t.id)), first.get(t.id)?.best]);
  const labels = [...baseLabels.map(String)];
  for (const [truth, given] of pairs) {
    for (const l of [truth, given]) if (!labels.includes(l)) labels.push(l);
  }
  const matrix = labels.map(() => labels.map(() => 0));
  for (const [truth, given] of pairs) matrix[labels.indexOf(truth)][labels.indexOf(given)] += 1;
  const nCorrect = pairs.filter(([truth, given]) => truth === given).length;
  return { labels, matrix, n: pairs.length, nCorrect, decided: pairs.filter((p) => p[1] !== NO_DECISION).length };
}
