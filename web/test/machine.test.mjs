// Unit tests for console/machine.js: how the identifier's material names become a protocol's
// answer labels in the machine confusion matrix (own items, then the catalogue group, else
// "other"; "unknown" and "no decision" kept apart). Cases worked out by hand.
import assert from "node:assert/strict";
import { test } from "node:test";
import { machineConfusion, NO_DECISION } from "../src/console/machine.js";

const GROUP = { copper: "metal", aluminum: "metal", cork: "foam", oak: "wood", pine: "wood", glass: "stone_glass" };
const groupOf = (m) => GROUP[m];
const trial = (id, material, answer, extra = {}) => ({
  id, state: "complete", practice: false, correct_answer: answer,
  stimulus: { kind: "intervals", intervals: [{ type: "virtual", material }] }, ...extra,
});
const ev = (trial_id, best, group) => ({ name: "identification", trial_id, data: { best, group } });

test("own material, then group, then other", () => {
  const trials = [trial(1, "copper", "metal"), trial(2, "oak", "wood"), trial(3, "cork", "cork"), trial(4, "oak", "wood")];
  const events = [ev(1, "aluminum", "metal"), ev(2, "oak", "wood"), ev(3, "glass", "stone_glass"), ev(4, "pine", "wood")];
  const m = machineConfusion(trials, events, groupOf, ["metal", "wood", "cork"]);
  assert.deepEqual(m.labels, ["metal", "wood", "cork", "other"]);
  assert.deepEqual(m.matrix, [
    [1, 0, 0, 0],
    [0, 2, 0, 0],
    [0, 0, 0, 1],
    [0, 0, 0, 0],
  ]);
  assert.equal(m.nCorrect, 3);
  assert.equal(m.n, 4);
});

test("first event of a trial counts; unknown and no decision are columns of their own", () => {
  const trials = [trial(1, "copper", "copper"), trial(2, "cork", "cork"), trial(3, "cork", "cork")];
  const events = [ev(1, "unknown", "unknown"), ev(1, "copper", "metal"), ev(2, "cork", "foam")];
  const m = machineConfusion(trials, events, groupOf);
  assert.deepEqual(m.labels, ["copper", "unknown", "cork", NO_DECISION]);
  assert.deepEqual(m.matrix[0], [0, 1, 0, 0]);
  assert.deepEqual(m.matrix[2], [0, 0, 1, 1]);
  assert.equal(m.decided, 2);
});

test("a group shared by two answers is not guessed; practice and unfinished trials are not scored", () => {
  const trials = [
    trial(1, "copper", "copper"), trial(2, "aluminum", "aluminum"),
    trial(3, "copper", "copper", { practice: true }), trial(4, "copper", "copper", { state: "aborted" }),
  ];
  const events = [ev(1, "copper", "metal"), ev(2, "stainless_steel", "metal"), ev(3, "copper", "metal")];
  const m = machineConfusion(trials, events, groupOf);
  assert.equal(m.n, 2);
  assert.deepEqual(m.labels, ["copper", "aluminum", "other"]);
  assert.deepEqual(m.matrix[1], [0, 0, 1]);
});
