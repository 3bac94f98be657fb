// The tuning card's arithmetic: a step response turned into the response to the neutral ramp,
// response figures, and the proposal file's checks.
import assert from "node:assert/strict";
import test from "node:test";
import { parseProposal, rampResponse, responseFigures, rmsDifference } from "../src/console/tuning_math.js";

const tau = 0.8;
const t = Array.from({ length: 1001 }, (_, i) => i * 0.01); // 0..10 s
const step = t.map((s) => 1 - Math.exp(-s / tau));

test("a first-order loop's ramp response matches the closed form", () => {
  const T = 1.0;
  const exact = t.map((s) =>
    s < T
      ? (s - tau * (1 - Math.exp(-s / tau))) / T
      : 1 - (tau / T) * (Math.exp(-(s - T) / tau) - Math.exp(-s / tau)),
  );
  const got = rampResponse(t, step, T);
  const worst = Math.max(...got.map((g, i) => Math.abs(g - exact[i])));
  assert.ok(worst < 1e-4, `worst error ${worst}`);
  // the ramp lags the step: later, never ahead
  assert.ok(got.every((g, i) => g <= step[i] + 1e-12));
});

test("no ramp is the step itself", () => {
  assert.deepEqual(rampResponse(t, step, 0), step);
});

test("figures of a known response", () => {
  const f = responseFigures(t, step, 0.1);
  assert.ok(Math.abs(f.settling_s - tau * Math.log(10)) < 0.011, f.settling_s); // 1 - e^-x = 0.9
  assert.ok(Math.abs(f.rise_s - tau * Math.log(9)) < 0.02, f.rise_s); // 10 % -> 90 %
  assert.equal(f.overshoot, 0);
  const over = t.map((s) => 1 - Math.exp(-s) * Math.cos(4 * s)); // peak ~1.45 near pi/4 s
  assert.ok(responseFigures(t, over).overshoot > 0.3);
  const never = t.map(() => 0.5);
  assert.deepEqual(responseFigures(t, never), { overshoot: 0, rise_s: null, settling_s: null });
});

test("rms difference on shared times, the second interpolated", () => {
  const coarse = t.filter((_, i) => i % 10 === 0);
  const coarseY = coarse.map((s) => 1 - Math.exp(-s / tau));
  assert.ok(rmsDifference(t, step, coarse, coarseY) < 5e-3);
  assert.ok(Math.abs(rmsDifference(t, step, t, step.map((v) => v + 0.2)) - 0.2) < 1e-9);
});

const good = {
  format: "teletherm-gains-proposal/1",
  schemes: {
    "temperature-flux": {
      gains: { master_temp: { kp: 1, ki: 1 } },
      apply: { method: "PUT", path: "/api/control/coupling", body: { coupling: "temperature-flux", gains: { master_temp: { kp: 1, ki: 1 } } } },
    },
  },
};

test("a proposal file is checked, and what is wrong is said", () => {
  assert.equal(parseProposal(JSON.stringify(good)).schemes["temperature-flux"].gains.master_temp.kp, 1);
  assert.throws(() => parseProposal("{"), /not JSON/);
  assert.throws(() => parseProposal(JSON.stringify({ format: "teletherm-station/1" })), /not a gains proposal/);
  assert.throws(() => parseProposal(JSON.stringify({ ...good, schemes: {} })), /no schemes/);
  const noBody = structuredClone(good);
  delete noBody.schemes["temperature-flux"].apply;
  assert.throws(() => parseProposal(JSON.stringify(noBody)), /no apply body/);
  const nan = structuredClone(good);
  nan.schemes["temperature-flux"].apply.body.gains.master_temp.ki = "fast";
  assert.throws(() => parseProposal(JSON.stringify(nan)), /master_temp.ki is not a number/);
});
