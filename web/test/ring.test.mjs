// Unit tests of the console's ring buffer (node's test runner; run from tests/web via pytest).
import assert from "node:assert/strict";
import test from "node:test";
import { ColumnRing } from "../src/lib/ring.js";

const seq = (a, b) => Array.from({ length: b - a }, (_, i) => a + i);

test("window returns the newest samples in order, across the wrap", () => {
  const r = new ColumnRing(["t", "x"], 5);
  r.push({ t: seq(0, 3), x: seq(100, 103) });
  r.push({ t: seq(3, 8), x: seq(103, 108) }); // wraps: keeps 3..7
  assert.equal(r.length, 5);
  assert.equal(r.total, 8);
  assert.deepEqual([...r.window(5).t], [3, 4, 5, 6, 7]);
  assert.deepEqual([...r.window(3).x], [105, 106, 107]);
  assert.deepEqual([...r.window(2, 1).t], [5, 6]);
  assert.equal(r.last("t"), 7);
});

test("a batch longer than the capacity keeps its newest samples", () => {
  const r = new ColumnRing(["t"], 4);
  r.push({ t: seq(0, 10) });
  assert.deepEqual([...r.window(4).t], [6, 7, 8, 9]);
  assert.equal(r.total, 10);
});

test("memory is fixed: the storage arrays are never replaced", () => {
  const r = new ColumnRing(["t"], 1000);
  const store = r.data.t;
  for (let k = 0; k < 100; k++) r.push({ t: seq(k * 37, k * 37 + 37) });
  assert.equal(r.data.t, store);
  assert.equal(store.length, 2000);
  const w = r.window(1000).t;
  for (let i = 1; i < w.length; i++) assert.equal(w[i] - w[i - 1], 1);
  assert.equal(w[w.length - 1], 100 * 37 - 1);
});

test("booleans become 0/1, missing columns NaN and are not 'seen'", () => {
  const r = new ColumnRing(["t", "contact", "absent"], 3);
  r.push({ t: [1, 2], contact: [true, false] });
  assert.deepEqual([...r.window(2).contact], [1, 0]);
  assert.ok(Number.isNaN(r.window(1).absent[0]));
  assert.ok(r.seen.has("contact") && !r.seen.has("absent"));
});

test("lowerBound finds the first index at or after a time", () => {
  const t = Float64Array.from([0, 0.5, 1, 1.5, 2]);
  assert.equal(ColumnRing.lowerBound(t, 1), 2);
  assert.equal(ColumnRing.lowerBound(t, 1.2), 3);
  assert.equal(ColumnRing.lowerBound(t, -1), 0);
  assert.equal(ColumnRing.lowerBound(t, 9), 5);
});
