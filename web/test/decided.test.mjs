// Unit tests for console/decided.js: the panel says when the server's deadline made an answer.
import assert from "node:assert/strict";
import { test } from "node:test";
import { decidedText } from "../src/console/decided.js";

test("an answer in time says how much contact it rests on", () => {
  assert.equal(decidedText({ after_s: 0.9504, decided_at_deadline: false }), "decided 0.95 s after contact");
});

test("an answer the deadline made says so", () => {
  assert.equal(decidedText({ after_s: 0.4, decided_at_deadline: true }), "decided 0.40 s after contact, at the deadline");
});

test("an event from before the flag existed reads as in time", () => {
  assert.equal(decidedText({ after_s: 0.95 }), "decided 0.95 s after contact");
  assert.equal(decidedText({ after_s: null }), "decided at contact end");
});
