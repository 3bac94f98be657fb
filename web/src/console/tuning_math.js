/**
 * The tuning card's arithmetic, apart from the page (web/test/tuning.test.mjs).
 *
 * A proposal is `teletherm autotune`'s JSON (docs/bringup.md part 2: format
 * "teletherm-gains-proposal/1"). Its predicted step of a loop is the linear closed loop's
 * response to a setpoint step at its worst load; the console's measured test steps the
 * neutral setpoint, which the station ramps at 1 C/s (docs/api.md, PUT /api/control/neutral),
 * so the prediction shown beside it is the same linear loop's response to that ramp.
 */

export const PROPOSAL_FORMAT = "teletherm-gains-proposal/1";

/**
 * A proposal from a file's text, checked enough to be shown and applied; throws an Error whose
 * message says what is wrong (shown to the experimenter).
 */
export function parseProposal(text) {
  let p;
  try {
    p = JSON.parse(text);
  } catch (err) {
    throw new Error(`not JSON: ${err.message}`);
  }
  if (!p || typeof p !== "object" || p.format !== PROPOSAL_FORMAT) {
    throw new Error(`not a gains proposal (format must be "${PROPOSAL_FORMAT}": teletherm autotune --out)`);
  }
  const schemes = p.schemes && typeof p.schemes === "object" ? Object.keys(p.schemes) : [];
  if (!schemes.length) throw new Error("the proposal has no schemes");
  for (const name of schemes) {
    const e = p.schemes[name];
    const body = e?.apply?.body;
    if (!body || body.coupling !== name || typeof body.gains !== "object") {
      throw new Error(`scheme ${name}: no apply body for PUT /api/control/coupling`);
    }
    for (const [loop, g] of Object.entries(body.gains)) {
      for (const k of ["kp", "ki"]) {
        if (!Number.isFinite(g?.[k])) throw new Error(`scheme ${name}: ${loop}.${k} is not a number`);
      }
    }
  }
  return p;
}

/**
 * The response to a ramp of the setpoint to 1 (reached after `rampS` s) from the response
 * `y` to a unit step sampled at uniform times `t` (t[0] = 0): by superposition,
 * y_ramp(t) = (1/T) * integral over tau in [0, min(t, T)] of y_step(t - tau) dtau,
 * evaluated with the trapezoid rule on the step's own grid. rampS <= 0 returns the step.
 */
export function rampResponse(t, y, rampS) {
  const n = t.length;
  if (!(rampS > 0) || n < 2) return Array.from(y);
  const dt = t[1] - t[0];
  // cumulative integral of the step response, Y(t) = int_0^t y
  const cum = new Float64Array(n);
  for (let i = 1; i < n; i++) cum[i] = cum[i - 1] + 0.5 * (y[i] + y[i - 1]) * dt;
  const at = (s) => {
    // Y at time s (linear in between; s clipped to the grid)
    if (s <= 0) return 0;
    const x = s / dt;
    const i = Math.min(Math.floor(x), n - 1);
    if (i >= n - 1) return cum[n - 1] + y[n - 1] * (s - t[n - 1]);
    const f = x - i;
    return cum[i] + f * dt * (y[i] + 0.5 * f * (y[i + 1] - y[i]));
  };
  // int_0^min(t,T) y(t - tau) dtau = Y(t) - Y(t - min(t, T))
  return Array.from(t, (ti) => (at(ti) - at(ti - Math.min(ti, rampS))) / rampS);
}

/**
 * Figures of a normalised response (0 -> 1): overshoot (fraction above 1), rise time 10-90 %,
 * and settling time into +-band for good, in s (null where never reached).
 */
export function responseFigures(t, y, band = 0.1) {
  const n = Math.min(t.length, y.length);
  let peak = -Infinity;
  let t10 = null;
  let t90 = null;
  let settled = null;
  for (let i = 0; i < n; i++) {
    peak = Math.max(peak, y[i]);
    if (t10 === null && y[i] >= 0.1) t10 = t[i];
    if (t90 === null && y[i] >= 0.9) t90 = t[i];
    if (Math.abs(y[i] - 1) > band) settled = null;
    else if (settled === null) settled = t[i];
  }
  return {
    overshoot: n ? Math.max(0, peak - 1) : null,
    rise_s: t10 !== null && t90 !== null ? t90 - t10 : null,
    settling_s: settled,
  };
}

/** Root-mean-square difference of two responses on the first one's times (b interpolated). */
export function rmsDifference(ta, ya, tb, yb) {
  let sum = 0;
  let count = 0;
  let j = 0;
  for (let i = 0; i < ta.length; i++) {
    const s = ta[i];
    if (s < tb[0] || s > tb[tb.length - 1]) continue;
    while (j < tb.length - 2 && tb[j + 1] < s) j++;
    const f = tb[j + 1] > tb[j] ? (s - tb[j]) / (tb[j + 1] - tb[j]) : 0;
    const b = yb[j] + f * (yb[j + 1] - yb[j]);
    sum += (ya[i] - b) ** 2;
    count++;
  }
  return count ? Math.sqrt(sum / count) : null;
}
